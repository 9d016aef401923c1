# Two commands on a fresh machine (Python 3.10+ with the venv module):
#
#   make book   create .venv (unless a virtual environment is active), install environment.txt
#               into it (the pinned toolchain and this package, editable), build the book into
#               _build/html with every warning an error
#   make test   the same environment and build, then every test: `python -m pytest` as
#               configured in pyproject.toml (unit tests, nbval on every notebook, the built
#               HTML in headless Chromium, which is a system package: apt-get install chromium)
#
# Both are idempotent: the environment is installed again only when environment.txt or
# pyproject.toml changes (a stamp file in the environment, named after their hash), and the
# book is rebuilt, from scratch so that no warning hides in an incremental build, only when a
# file it is built from is newer than the last build.
#
# Other targets: `make env` (only the environment), `make clean` (remove _build; keeps .venv),
# `make distclean` (also .venv).  Variables: PYTHON (interpreter that creates .venv, default
# python3), VENV (default: the active $VIRTUAL_ENV, else .venv), PYTEST_ARGS (default empty: every
# test; e.g. PYTEST_ARGS="tests/test_prose.py book/01_problem.ipynb" runs a selection).

SHELL := /bin/bash
.SHELLFLAGS := -eu -o pipefail -c
.DEFAULT_GOAL := help

PYTHON ?= python3
ifdef VIRTUAL_ENV
VENV ?= $(VIRTUAL_ENV)
VENV_ORIGIN := the active virtual environment
else
VENV ?= .venv
VENV_ORIGIN := a virtual environment of this checkout
endif
PY := $(VENV)/bin/python
# pip as root outside a container warns; inside the environment the flag only silences that
PIP_INSTALL := $(PY) -m pip install --disable-pip-version-check --root-user-action=ignore

ENV_HASH := $(shell cat environment.txt pyproject.toml | sha256sum | cut -c1-16)
ENV_STAMP := $(VENV)/.lpvff-environment-$(ENV_HASH)

HTML_STAMP := _build/html/.lpvff-built
BOOK_SOURCES := _config.yml _toc.yml $(shell find book -type f \
	-not -path '*/.ipynb_checkpoints/*' -not -name '*.pyc' 2>/dev/null)

# Same set-up as CI: no display. BLAS threads are left as the reader has them (OPENBLAS_NUM_THREADS
# unset, as in a reader's own Jupyter): the package limits them itself where it matters (lpvff.gp.threads).
export MPLBACKEND ?= Agg
export PIP_DISABLE_PIP_VERSION_CHECK := 1

.PHONY: help env book test clean distclean

help:
	@echo "make book   set up $(VENV) from environment.txt (once) and build the book into _build/html"
	@echo "make test   the same, then run every test (python -m pytest, see pyproject.toml)"
	@echo "make env | clean | distclean"

$(PY):
	@echo "== creating $(VENV_ORIGIN): $(VENV) ($$($(PYTHON) --version 2>&1))"
	@$(PYTHON) -m venv $(VENV) || { rm -rf $(VENV); \
	  echo "error: '$(PYTHON) -m venv' failed; on Debian/Ubuntu install the venv module" \
	       "(apt-get install -y python3-venv) or pass PYTHON=<an interpreter that has it>" >&2; \
	  exit 1; }
	@echo '*' > $(VENV)/.gitignore   # git ignores the environment, as Python >= 3.13's venv does

$(ENV_STAMP): | $(PY)
	@echo "== installing environment.txt into $(VENV) (pinned versions; lpvff itself editable)"
	$(PIP_INSTALL) -q -r environment.txt
	@rm -f $(VENV)/.lpvff-environment-*
	@touch $@
	@echo "== environment ready: $$($(PY) --version), stamp $(notdir $@)"

env: $(ENV_STAMP)
	@echo "== environment $(VENV) is up to date with environment.txt"

$(HTML_STAMP): $(BOOK_SOURCES) $(ENV_STAMP)
	@echo "== building the book from scratch: jupyter-book build . -W -n --keep-going"
	rm -rf _build
	$(VENV)/bin/jupyter-book build . -W -n --keep-going
	@touch $@

book: $(HTML_STAMP)
	@echo "== book is up to date: _build/html/index.html"

test: $(HTML_STAMP)
	@echo "== running every test: python -m pytest $(PYTEST_ARGS) (options from pyproject.toml)"
	$(PY) -m pytest $(PYTEST_ARGS)

clean:
	rm -rf _build

distclean: clean
	rm -rf .venv
