# Jupyter Book 1.x configuration for the lpvff book.
# Build (from the repository root):  jupyter-book build . -W -n --keep-going
title: "LPV feedforward by kernel-based identification"
author: "The lpvff contributors"
copyright: "2025"
logo: ""

# The book's source directory is the repository root, so everything that is not part
# of the book is excluded explicitly (only files listed in _toc.yml are built anyway).
only_build_toc_files: true
exclude_patterns:
  - _build
  - .venv
  - README.md
  - .ci
  - tests
  - lpvff
  - lpvff.egg-info
  - "**.ipynb_checkpoints"
  - .pytest_cache
  - .git
  - node_modules
  - book/_ext

# Notebooks store their outputs (checked by nbval); the build never executes them.
execute:
  execute_notebooks: "off"

parse:
  myst_enable_extensions:
    - amsmath
    - colon_fence
    - dollarmath
    - substitution

bibtex_bibfiles:
  - book/references.bib

# The repository the launch buttons open (Binder, Colab). Jupyter Book only writes links from it;
# the build stays offline. Set it to the published repository when there is one.
repository:
  url: https://github.com/lpvff/lpvff
  path_to_book: ""
  branch: main

html:
  use_repository_button: false
  use_issues_button: false
  use_edit_page_button: false
  use_multitoc_numbering: true
  home_page_in_navbar: true

launch_buttons:
  notebook_interface: classic
  binderhub_url: "https://mybinder.org"
  colab_url: "https://colab.research.google.com"
  thebe: false

sphinx:
  # MathJax 3 is served from _build/html/_static/mathjax (no CDN): the extension
  # copies the MathJax files it ships into the output and points mathjax_path there.
  extra_extensions:
    - sphinx-mathjax-offline
    # {exercise} / {solution} directives (solutions as dropdowns, closed until clicked)
    - sphinx_exercise
  # glued numbers in e-notation written as 9.8 × 10⁻⁸ (book/_ext/lpvff_numbers.py)
  local_extensions:
    lpvff_numbers: book/_ext
  config:
    html_static_path: [book/_static]
    html_css_files: [lpvff.css]
    numfig: true
    numfig_format:
      figure: "Fig. %s"
      table: "Table %s"
      code-block: "Listing %s"
    math_numfig: true
    math_eqref_format: "({number})"
    bibtex_reference_style: author_year
    bibtex_default_style: plain
    nb_merge_streams: true
