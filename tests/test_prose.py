"""Prose that cannot drift: computed numbers in the book's markdown must be glued.

nbval checks that a notebook's stored *outputs* are what the code produces, but nothing checks the
numbers typed into its markdown cells; they drift when the code changes.  The remedy is myst-nb's
``glue``: the cell computes a number and glues it, the prose pastes it with a format,
``{glue:text}`name:.3g```, so the page always shows what the cell computed.  This test reads the
markdown cells of every notebook in ``book/`` and fails when one holds a number that *looks
computed* and is not glued.

The rule
--------
First, what is not prose is removed: fenced code blocks (a MyST directive's body, e.g. a figure
caption or an exercise, *is* prose and is kept; its option lines are dropped except ``:alt:``,
whose text is kept), inline code, glue roles and directives (``{glue:text}``, ``{glue:}``,
``{glue:figure}`` ...), other roles' targets (``{eq}``, ``{numref}``, ``{doc}``, ``{cite:p}`` ...),
equation and section labels, link targets and HTML comments.  Math spans (``$...$``, ``$$...$$``)
are *kept* and read like text after a light normalisation (``\\cdot``/``\\times`` -> ``×``,
``\\%`` -> ``%``, ``^\\circ`` -> ``°``, ``\\mathrm{..}``/``\\text{..}`` -> their content), so a
result typed into math is caught as well.

Then every number that does not belong to an identifier (``x_1``, ``r0``, an exponent ``s^2``) is
a *computed-looking number* if it is

* in scientific notation: ``2.5e-8``, ``2.5 × 10^{-8}``, or a bare power of ten ``10^{n}`` with
  ``|n| >= 2`` (an order of magnitude is a result as much as its mantissa);
* a percentage: ``0.31 %``;
* followed by a unit in which this book reports results or settings: Hz, kHz, dB, °, rad/s,
  N, mN, N/m, N s², N s³/m, kg, kg s², m, mm, m/s, s, ms;
* or written with three or more significant digits (``27.01``, ``0.596``, ``1810``).

Numbers with one or two significant digits and no unit (``eq. (24)``, ``Section 5.1``,
"the two masses", exponents and coefficients in equations) are not flagged.

The allow-list
--------------
Numbers quoted from the paper, or fixed by the setup and never computed (the paper's parameter
values, the stroke 0.2-0.8 m, the numbers an exercise states), may stay literal.  Each is listed
below per notebook, as the exact token the rule reports, with the reason it may stay.  An entry
that no longer occurs is an error too, so that the list cannot rot.

Notebooks not yet converted
---------------------------
Chapters 3-6, the robot chapter draft and the appendices are being rewritten (issue 14) and still
carry literal numbers in their prose.  They are listed in ``NOT_YET_CONVERTED`` (an entry may name
a notebook that a branch not yet merged adds); every other notebook in ``book/`` is checked, so a
new chapter must either pass or be listed here with a reason. their check is an expected failure
(``xfail(strict=True)``), so a notebook that has become clean fails the run until it is taken off
that list and its own allow-list is written.  Chapters 1 and 2 are converted and are checked.
"""
from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BOOK = ROOT / "book"

# ------------------------------------------------------------------ configuration
NOT_YET_CONVERTED: dict[str, str] = {}

PAPER_STROKE = "paper Section 5.1: the reference and rho move from 0.2 m to 0.8 m"
PAPER_RHO_BAR = "paper Section 5.2: LTI feedforward takes the true parameters at rho = 0.5 m"

ALLOWED: dict[str, dict[str, str]] = {
    "01_problem": {
        "0.2 m": PAPER_STROKE,
        "0.8 m": PAPER_STROKE,
        "0.5 m": PAPER_RHO_BAR,
    },
    "07_robot": {
        "0.1 s": "setting: the rest kept on either side of the motion of axis 1 in the chapter's data files",
        "0.8 ms": "the robot controller's cycle, from the data's README (folder names '08ms')",
        "10 Hz": "setting: the stated zero-phase low-pass of the validation errors",
        "2 %": "setting: identify's stick_fraction default (lpvff.identification.identify.STICK_FRACTION)",
        "80 Hz": "setting: the gate on the ripple frequency of the torque-domain ripple fit",
        "90 %": "the percentile the chapter chooses to describe C's distance from the estimation poses",
    },
    "02_change_of_variables": {
        "0.2 m": PAPER_STROKE,
        "5 mN": "exercise 1 states the Coulomb force it asks about",
        "1 mN": "exercise 2 states the force noise it asks about",
    },
    "03_kernel_estimator": {
        "0.2 m": PAPER_STROKE,
        "0.8 m": PAPER_STROKE,
        "10^{-12}": "setup: the estimator's lower bound on the noise variance (lpvff.gp.estimator), not a result",
    },
    "04_benchmark": {
        "0.2 m": PAPER_STROKE,
        "0.8 m": PAPER_STROKE,
        "0.5 m": PAPER_RHO_BAR + "; the margins and the modulus-margin scan are reported there",
        "5 Hz": "setup: the book's lead-controller bandwidth (BenchmarkSettings), an input of the scan",
        "8 Hz": "setup: a bandwidth the calibration cell evaluates (an input of the scan)",
        "10.3 Hz": "setup: a bandwidth the calibration cell evaluates (from lpvff.studies.benchmark's docstring)",
        "10.9 Hz": "setup: a bandwidth the calibration cell evaluates (from lpvff.studies.benchmark's docstring)",
        "2 m/s": "setup: a snap bound d = 2 m/s^4 the calibration cell evaluates (an input)",
        "3 m/s": "setup: a snap bound d = 3 m/s^4 the calibration cell evaluates (an input)",
        "2 %": "setup: the calibration tolerance the cell asserts (LTI within 2 % of the paper)",
        "1 m/s": "paper Fig. 6: u_dyn is drawn for r'' = 1 m/s^2",
        "20 m/s": "paper Fig. 6: u_dyn is drawn for r''' = 20 m/s^3",
        "6 Hz": "exercise 1 states the stiffer bandwidth it asks about",
    },
    "a2_reproducibility": {
        "3.10": "setup: the oldest Python the package supports (pyproject.toml)",
        "10^{-5}": "a bound that tests/test_simulation.py asserts (step halving), not a measured value",
        "10^{-12}": "setup: the estimator's lower bound on the noise variance (lpvff.gp.estimator)",
        "10^{-20}": "setup: the noisy identifiers' lower bound on the noise variance (lpvff.identification.identify)",
    },
    "05_measured_data": {
        "1 kHz": "the EMPS data's sampling rate (Janot et al. 2019), at which the recipe differentiates",
        "24.8 s": "the EMPS records' length (24841 samples at 1 kHz), from the data",
        "4.08 %": "the EMPS publication: the inverse model's relative error on the estimation record",
        "5.98 %": "the EMPS publication: the inverse model's relative error on the validation record",
        "3.11 %": "the EMPS publication: the asymmetric-friction model's relative error (estimation)",
        "166.7": "the EMPS publication: F_v^+ = 166.7 N s/m (lpvff.diagnosis.search.PUBLISHED_EMPS)",
        "240.4 N": "the EMPS publication: F_v^- = 240.4 N s/m (lpvff.diagnosis.search.PUBLISHED_EMPS)",
        "3.16 N": "the EMPS publication: the offset -3.1648 N (lpvff.diagnosis.search.PUBLISHED_EMPS)",
        "10^{-8}": "setting: the simulated position noise of the chapter's own records, 1e-8 m",
        "5 %": "a tolerance tests/test_diagnosis.py asserts for theta_snap (disturbance case)",
        "0.2 m": "setting: a waypoint of the sweep's references (0.2 -> 0.8 -> 0.3 m), " + PAPER_STROKE,
        "0.8 m": "setting: a waypoint of the sweep's references (0.2 -> 0.8 -> 0.3 m), " + PAPER_STROKE,
        "0.3 m": "setting: a waypoint of the sweep's references (0.2 -> 0.8 -> 0.3 m)",
    },
    "06_noise": {
        "0.8 m": PAPER_STROKE,
        "1810": "paper Section 5.1: the identification record has 1810 samples",
        "10^{-8}": "a noise level the study sets (sigma = 1e-8, 1e-7, 1e-6 m)",
        "10^{-7}": "a noise level the study sets (sigma = 1e-8, 1e-7, 1e-6 m)",
        "10^{-6}": "a noise level the study sets (sigma = 1e-8, 1e-7, 1e-6 m)",
        "5 × 10^{-8}": "exercise 2 states the noise level it asks about",
        "95 %": "the nominal level of the reported band, a definition",
        "3 %": "issue 6's target for theta_3 at 1e-7 m, drawn in the figure",
        "10 %": "issue 6's target for theta_3 at 1e-6 m, drawn in the figure",
        "3 Hz": "the fixed low-pass of lpvff.identification.iv's instruments, a setting",
        "0.15 m": "the identification experiment's step, a setting (IdentificationExperiment.waypoints)",
        "1 mN": "a DAC step the coarse-DAC section sets (0.1, 1 and 10 mN)",
        "10 mN": "a DAC step the coarse-DAC section sets (0.1, 1 and 10 mN)",
    },
    "08_your_axis": {
        "50 ms": "setting: the window (the first 50 samples at 1 ms) over which the cell looks for motion",
    },
    "a1_scaling": {
        "8N": "a definition: a float64 takes 8 bytes, so the N x N matrix G takes 8N^2 bytes",
        "1810": "paper Section 5.1: the identification record has 1810 samples",
        "20 kHz": "the sample rates of real motion stages the appendix speaks of (10 to 20 kHz), an illustration",
        "10^3": "setup: the smallest record size of the sweep (benchmarks/scaling.py, 10^3 ... 10^7)",
        "10^4": "a definition: one second at 10 kHz is 10^4 samples",
        "2 × 10^4": "a definition: one second at 20 kHz is 2 x 10^4 samples",
        "10^5": "setup: a record size of the sweep (20 s at 5 kHz)",
        "10^6": "setup: a record size of the sweep (20 s at 50 kHz) and of the simulated closed-loop record; issue 11's 2 s target is set at 10^6",
        "10^7": "setup: the largest record size of the sweep; issue 11's 15 s target is set at 10^7",
        "10^8": "setup: the record size of benchmarks/big_record.py's run (--n 1e8)",
        "1e8": "setup: the --n argument of the benchmarks/big_record.py command shown",
        "20 s": "setup: every constructed record spans 20 s of moves (benchmarks/scaling.py)",
        "0.2 s": "setup: the rests between the constructed moves (benchmarks/scaling.py)",
        "10^{-7}": "setup: the force-noise density 1e-7 N/sqrt(Hz) (benchmarks/scaling.FORCE_NOISE); "
                   "also the agreement of a development run, measured once and not recomputed by the book",
        "5 kHz": "setup: the sample rate of the 10^5-sample record (20 s)",
        "50 kHz": "setup: the sample rate of the 10^6-sample record (20 s)",
        "0.1 %": "the tolerance tests/test_scalable.py asserts (scalable vs exact, 0.1 % of max)",
        "10^{-6}": "a bound tests/test_scalable.py asserts (the relative error as the basis grows), not a result here",
        "10^{-12}": "setup: the estimator's lower bound on the noise variance (lpvff.gp.estimator)",
        "10^{12}": "the reciprocal of the 1e-12 noise-variance floor (normalised G), an order of magnitude, not measured",
        "5 s": "setting: a reference line plot_scaling draws (axhline 5.0)",
        "10^{-3}": "setting: lpvff.identification.identify.RAW_NOISE_LIMIT = 1e-3, the noise-robust default's threshold",
        "2 s": "issue 11's target: CPU time for 10^6 samples",
        "15 s": "issue 11's target: CPU time for 10^7 samples",
        "4096": "setting: the blocked QR's block of 4096 rows (lpvff.gp.estimator)",
        "1 kHz": "setup: the sample rate of the simulated closed-loop record (and of big_record.py's tile)",
        "5 × 10^{-5}": "measured once on a simulated closed-loop record (benchmarks/big_record.py's tile), not recomputed by the book",
        "39.6 s": "measured once by benchmarks/big_record.py (run shown), not recomputed by the book",
        "27.6 s": "measured once by benchmarks/big_record.py (run shown), not recomputed by the book",
        "265": "measured once by benchmarks/big_record.py (run shown), not recomputed by the book",
        "7.5 × 10^{-4}": "measured once by benchmarks/big_record.py (run shown), not recomputed by the book",
        "10 s": "an illustration: a typical identification experiment of 5 to 10 s",
    },
}

# ------------------------------------------------------------------ the rule
UNITS = (r"kHz|Hz|dB|°|rad/s|N\s?s³/m|N\s?s\^3/m|N\s?s²|N\s?s\^2|N/m|mN|N(?![\w/])|kg\s?s²|kg\s?s\^2"
         r"|kg(?!\w)|m/s|mm(?!\w)|ms(?!\w)|m(?![\w/])|s(?!\w)")
NUMBER = re.compile(
    r"(?<![\w.^{\\])"                                   # not inside an identifier or an exponent
    r"(?P<num>\d+(?:\.\d+)?)"
    r"(?:(?P<sci>\s*×\s*10\^\{?[-−]?\d+\}?|[eE][-+−]?\d+)"
    r"|(?P<pow>\^\{?(?P<exp>[-−]?\d+)\}?)"
    r"|(?P<pct>\s*%)"
    rf"|(?P<unit>\s*(?:{UNITS})))?"
)

_FENCE = re.compile(r"^(?P<ticks>`{3,}|:{3,})(?P<info>.*)$")
_ROLE = re.compile(r"\{(?P<name>[\w:.-]+)\}`(?P<body>[^`]*)`")
_MATH_SUBS = [
    (re.compile(r"\\(?:cdot|times)"), " × "),
    (re.compile(r"\\%"), "%"),
    (re.compile(r"\^\{?\\circ\}?"), "°"),
    (re.compile(r"\\(?:mathrm|text|textrm|operatorname)\{([^{}]*)\}"), r"\1"),
    (re.compile(r"\\[,;:! ]|~"), " "),
    (re.compile(r"−"), "-"),
]


def prose_of(markdown: str) -> str:
    """The text of a markdown cell that a reader reads as prose (see the module docstring)."""
    out, fence = [], None
    for line in markdown.splitlines():
        m = _FENCE.match(line.strip())
        if fence is None and m:
            info = m.group("info").strip()
            directive = info.startswith("{")
            fence = (m.group("ticks"), directive)
            continue                                    # the header line: name and argument
        if fence is not None:
            if line.strip() == fence[0]:
                fence = None
                continue
            if not fence[1]:
                continue                                # a code block: not prose
            opt = re.match(r"^\s*:(\w[\w-]*):\s?(.*)$", line)
            if opt:
                if opt.group(1) == "alt":
                    out.append(opt.group(2))
                continue
        out.append(line)
    text = "\n".join(out)
    text = re.sub(r"<!--.*?-->", " ", text, flags=re.S)
    text = re.sub(r"^\s*\([\w:-]+\)=\s*$", " ", text, flags=re.M)          # (label)=
    text = re.sub(r"(\$\$)\s*\([\w:-]+\)", r"\1", text)                      # $$ (eq-label)
    text = re.sub(r"\]\([^)]*\)", "]", text)                                 # [text](target)

    def role(m):
        name = m.group("name")
        if name.startswith("glue"):
            return " "
        return " " + m.group("body") + " " if name == "math" else " "

    text = _ROLE.sub(role, text)
    text = re.sub(r"`[^`]*`", " ", text)                                      # inline code
    for pattern, repl in _MATH_SUBS:
        text = pattern.sub(repl, text)
    return text.replace("$", " ")


def significant_digits(num: str) -> int:
    digits = num.replace(".", "").lstrip("0")
    if "." not in num:
        digits = digits.rstrip("0")
    return len(digits)


def computed_looking(text: str) -> list[tuple[str, str]]:
    """``(token, kind)`` for every computed-looking number in ``text`` (already prose_of'ed)."""
    found = []
    for m in NUMBER.finditer(text):
        num = m.group("num")
        token = re.sub(r"\s+", " ", m.group(0).strip())
        if m.group("sci"):
            found.append((token, "scientific notation"))
        elif m.group("pow"):
            exp = int(m.group("exp").replace("−", "-"))
            if num == "10" and abs(exp) >= 2:
                found.append((token, "power of ten"))
            elif significant_digits(num) >= 3:
                found.append((num, "3+ significant digits"))
        elif m.group("pct"):
            found.append((token, "percentage"))
        elif m.group("unit"):
            found.append((token, "number with a unit"))
        elif significant_digits(num) >= 3:
            found.append((token, "3+ significant digits"))
    return found


# ------------------------------------------------------------------ notebooks
NOTEBOOKS = sorted(BOOK.glob("*.ipynb"))


def _cells(path: Path) -> list[dict]:
    return json.loads(path.read_text(encoding="utf-8"))["cells"]


def _source(cell) -> str:
    src = cell.get("source", "")
    return "".join(src) if isinstance(src, list) else src


def offending(path: Path) -> list[str]:
    """Messages for the computed-looking numbers of a notebook that are not on its allow-list."""
    allowed = ALLOWED.get(path.stem, {})
    bad = []
    for i, cell in enumerate(_cells(path)):
        if cell["cell_type"] != "markdown":
            continue
        for token, kind in computed_looking(prose_of(_source(cell))):
            if token not in allowed:
                bad.append(f"{path.name} cell {i}: '{token}' ({kind}) is not glued")
    return bad


def _param(path: Path):
    if path.stem in NOT_YET_CONVERTED:
        return pytest.param(path, id=path.stem, marks=pytest.mark.xfail(
            strict=True, reason=f"not yet converted: {NOT_YET_CONVERTED[path.stem]}"))
    return pytest.param(path, id=path.stem)


@pytest.mark.parametrize("path", [_param(p) for p in NOTEBOOKS])
def test_prose_numbers_are_glued(path):
    bad = offending(path)
    assert not bad, ("computed-looking numbers typed into the prose; glue them "
                     "({glue:text}`name:fmt`) or allow-list them with a reason in "
                     "tests/test_prose.py:\n  " + "\n  ".join(bad))


@pytest.mark.parametrize("stem", sorted(ALLOWED))
def test_allow_list_entries_still_occur(stem):
    path = BOOK / f"{stem}.ipynb"
    assert path.is_file(), f"allow-list for a notebook that does not exist: {stem}"
    tokens = {tok for cell in _cells(path) if cell["cell_type"] == "markdown"
              for tok, _ in computed_looking(prose_of(_source(cell)))}
    stale = sorted(set(ALLOWED[stem]) - tokens)
    assert not stale, f"{stem}: allow-list entries that no longer occur: {stale}"
    assert all(reason.strip() for reason in ALLOWED[stem].values())


def test_not_yet_converted_list_is_explicit():
    stems = {p.stem for p in NOTEBOOKS}
    assert all(re.fullmatch(r"(\d\d|a\d)_\w+", stem) and reason.strip()
               for stem, reason in NOT_YET_CONVERTED.items())
    # the chapters this test was written with must be checked, not excused
    assert not {"01_problem", "02_change_of_variables"} & set(NOT_YET_CONVERTED)
    assert {"01_problem", "02_change_of_variables"} <= stems


_GLUE_REF = re.compile(r"\{glue(?::\w+)?\}`(?:[\w./-]+::)?(?P<key>[\w-]+)(?::[^`]*)?`"
                       r"|```\{glue(?::\w+)?\}\s+(?P<fig>[\w-]+)")


@pytest.mark.parametrize("path", [p for p in NOTEBOOKS if p.stem not in NOT_YET_CONVERTED],
                         ids=lambda p: p.stem)
def test_every_pasted_key_is_glued_in_the_notebook(path):
    """A {glue:text} or {glue:figure} key must be glued by a stored output of the same notebook."""
    cells = _cells(path)
    glued = {o.get("metadata", {}).get("scrapbook", {}).get("name")
             for c in cells if c["cell_type"] == "code" for o in c.get("outputs", [])}
    used = {m.group("key") or m.group("fig") for c in cells if c["cell_type"] == "markdown"
            for m in _GLUE_REF.finditer(_source(c))}
    assert used, f"{path.name}: a converted chapter pastes no glued value"
    assert not used - glued, f"{path.name}: pasted but never glued: {sorted(used - glued)}"


# ------------------------------------------------------------------ the rule itself
@pytest.mark.parametrize("text, kind", [
    ("the floor is $2.5\\cdot 10^{-8}$ of max |w|", "scientific notation"),
    ("an error of 2.0e-6 m", "scientific notation"),
    ("roughly $10^4$ times smaller", "power of ten"),
    ("just above the 0.1 % limit", "percentage"),
    ("below $0.3\\,\\%$", "percentage"),
    ("the resonance moves to 33.8 Hz", "number with a unit"),
    ("a phase margin of 48°", "number with a unit"),
    ("a phase margin of $48^\\circ$", "number with a unit"),
    ("an offset of 10 mN", "number with a unit"),
    ("a modulus margin of 0.596", "3+ significant digits"),
    ("1810 samples", "3+ significant digits"),
    (":alt: a peak at 4.5 dB", "number with a unit"),
])
def test_rule_flags_computed_looking_numbers(text, kind):
    found = computed_looking(prose_of(text))
    assert [k for _, k in found] == [kind], found


@pytest.mark.parametrize("text", [
    "the margin is {glue:text}`pm_min:.3g`° and the floor {glue:text}`floor:.1e`",
    "see eq. (24), Section 5.1, Fig. 2 and {numref}`fig-01-bode`",
    "$\\theta_3$, $x_1$, $r^{(4)}$, $m_1 m_2 s^2$, $\\frac{1}{2} b t^2$",
    "```python\nx = 27.01  # Hz\n```",
    "```{glue:figure} fig_01_bode\n:name: fig-01-bode\n:width: 90%\n\nA caption.\n```",
    "two masses, 4 terms, the 2 ends",
    "$$\nw = c_2 \\int y\n$$ (eq-02-x)",
])
def test_rule_accepts_glued_references_and_symbols(text):
    assert computed_looking(prose_of(text)) == []


def test_rule_reads_directive_bodies():
    caption = "```{glue:figure} fig\n:name: fig-x\n\nThe error is 4.2e-9 m here.\n```"
    assert computed_looking(prose_of(caption)) == [("4.2e-9", "scientific notation")]
