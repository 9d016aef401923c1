"""Checks on the built book, as a reader's browser shows it.

The pages under ``_build/html`` are opened in headless Chromium, which runs MathJax; the DOM
after rendering is then inspected.  Checked, for every page listed in ``_toc.yml``:

* math in the page is typeset by MathJax (``<mjx-container>`` elements, no ``<mjx-merror>``),
  and MathJax is loaded from the book's own ``_static`` folder, not from a CDN;
* every ``<img>`` points at an image file that exists in the build and is not empty, and the
  browser has loaded and decoded it (``complete`` and ``naturalWidth > 0``, reported by a small
  script that the test adds to a temporary copy of the page);
* every captioned figure carries a number ("Fig. 1", "Fig. 2.3", ...);
* every glued number is rendered: no raw ``{glue`` role is left in the page's prose, and the page
  has a non-empty pasted value for every ``{glue:text}`` role in its source;
* every page whose source has exercises shows them, each solution as a closed toggle (a
  sphinx-exercise ``solution`` with ``:class: dropdown``, made a toggle by sphinx-togglebutton);
* every markdown table of the source reaches the page as a ``<table>``, and no paragraph shows a
  table's raw pipes;
* no image appears twice on a page, and every image has an alt text of its own;
* no display equation is wider than its box in a 1280-pixel window (it would be cut off or need a
  scroll bar), and no figure drawn by matplotlib is shrunk so far that its smallest lettering
  (``lpvff.studies.plotting.MIN_FONT_PT`` at 100 dpi) falls below 9 pt on the page;
* glued numbers are written for reading (no ``1.5e+04``), and no link text carries raw LaTeX.

Two static checks need no build: every code line of every notebook is at most 100 characters, and
no notebook displays a markdown table as a cell output (``display(Markdown(table))``), which reaches
the page as raw pipes.

Build the book first (``jupyter-book build . -W -n --keep-going``).  Without a build, or without
Chromium, these tests are skipped, except when the environment variable ``CI`` is set: then
they fail, so that CI can never pass without having looked at the pages.
"""
from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from urllib.parse import unquote, urlsplit

import pytest

bs4 = pytest.importorskip("bs4")
yaml = pytest.importorskip("yaml")

ROOT = Path(__file__).resolve().parents[1]
HTML = ROOT / "_build" / "html"
BUILD_HINT = "build the book first: jupyter-book build . -W -n --keep-going"

CHROMIUM_FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-dev-shm-usage",
    "--virtual-time-budget=10000",
]
FIG_NUMBER = re.compile(r"^Fig\.\s+\d+(\.\d+)*\s*$")


def _unavailable(reason: str):
    """Fail under CI, skip elsewhere."""
    if os.environ.get("CI"):
        pytest.fail(f"{reason} (CI is set, so this is an error)", pytrace=False)
    pytest.skip(reason)


def _toc_pages() -> list[str]:
    """Document names (e.g. 'book/intro') in the order of _toc.yml."""
    toc = yaml.safe_load((ROOT / "_toc.yml").read_text(encoding="utf-8"))
    names = [toc["root"]]

    def walk(node):
        if isinstance(node, dict):
            if "file" in node:
                names.append(node["file"])
            for key in ("parts", "chapters", "sections"):
                for child in node.get(key, []) or []:
                    walk(child)
        elif isinstance(node, list):
            for child in node:
                walk(child)

    walk(toc)
    return [re.sub(r"\.(md|ipynb|rst)$", "", n) for n in names]


PAGES = _toc_pages()


def _chromium() -> str | None:
    """The browser binary: $LPVFF_CHROMIUM if set, else Debian's chromium or a Chrome."""
    override = os.environ.get("LPVFF_CHROMIUM")
    # Debian's /usr/bin/chromium is a shell wrapper; the binary behind it starts the same way
    candidates = [override] if override else [
        "/usr/lib/chromium/chromium", "chromium", "chromium-browser", "google-chrome", "chrome"]
    for c in candidates:
        found = shutil.which(c)
        if found:
            return found
    return None


# Added to a temporary copy of each page: once everything has loaded, report what the browser
# made of every image in the page's content (a <base> element keeps the copy's links pointing
# into the build).
IMAGE_PROBE = """<script>
window.addEventListener("load", function () {
  var root = document.querySelector("article") || document.querySelector("main") || document;
  var out = Array.prototype.map.call(root.querySelectorAll("img"), function (img) {
    return {src: img.getAttribute("src"), complete: img.complete,
            width: img.naturalWidth, height: img.naturalHeight};
  });
  var pre = document.createElement("pre");
  pre.id = "lpvff-image-probe";
  pre.textContent = JSON.stringify(out);
  document.body.appendChild(pre);
});
</script>"""


def _probe_copy(page: Path, folder: Path) -> Path:
    html = page.read_text(encoding="utf-8")
    base = f'<base href="{page.parent.as_uri()}/">'
    html = re.sub(r"<head([^>]*)>", lambda m: f"<head{m.group(1)}>{base}", html, count=1)
    html = html.replace("</body>", IMAGE_PROBE + "</body>", 1)
    copy = folder / page.name
    copy.write_text(html, encoding="utf-8")
    return copy


def _dump_dom(browser: str, page: Path) -> str:
    with tempfile.TemporaryDirectory(prefix="lpvff-chromium-") as profile:
        copy = _probe_copy(page, Path(profile))
        cmd = [browser, *CHROMIUM_FLAGS, f"--user-data-dir={profile}/profile", "--dump-dom",
               copy.as_uri()]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120,
                              stdin=subprocess.DEVNULL)
    if proc.returncode != 0 or "<html" not in proc.stdout:
        raise RuntimeError(f"chromium failed on {page} (exit {proc.returncode}): "
                           f"{proc.stderr.strip().splitlines()[-3:]}")
    return proc.stdout


# The reader's window: the layout checks (clipped math, figure scale) are made at this width.
WINDOW_WIDTH = 1280

# Added to a temporary copy of each page for the layout checks: once MathJax has typeset the page,
# report, in the page's content, every display equation whose typeset width exceeds its box (the
# reader sees a scroll bar or a cut-off equation), every image with its natural and displayed size
# and its alt text, and every code block whose lines are wider than the block.
LAYOUT_PROBE = """<script>
window.addEventListener("load", function () {
  function report() {
    var root = document.querySelector("article") || document.querySelector("main") || document;
    var math = [];
    root.querySelectorAll("div.math, mjx-container[display='true']").forEach(function (el) {
      var box = el.closest("div.math") || el;
      var tex = (box.getAttribute("data-tex") || box.textContent || "").slice(0, 80);
      math.push({tag: el.tagName.toLowerCase(), scroll: el.scrollWidth, client: el.clientWidth,
                 box: box.getBoundingClientRect().width, text: tex});
    });
    var imgs = Array.prototype.map.call(root.querySelectorAll("img"), function (img) {
      return {src: img.getAttribute("src"), alt: img.getAttribute("alt") || "",
              natural: img.naturalWidth, shown: img.getBoundingClientRect().width};
    });
    var code = [];
    root.querySelectorAll("div.cell_input pre, div.highlight pre").forEach(function (el) {
      if (el.scrollWidth > el.clientWidth + 1) {
        code.push({scroll: el.scrollWidth, client: el.clientWidth,
                   text: el.textContent.split("\\n").sort(function (a, b) {
                     return b.length - a.length; })[0].slice(0, 120)});
      }
    });
    var pre = document.createElement("pre");
    pre.id = "lpvff-layout-probe";
    pre.textContent = JSON.stringify({width: window.innerWidth, math: math, images: imgs,
                                      code: code});
    document.body.appendChild(pre);
  }
  if (window.MathJax && MathJax.startup && MathJax.startup.promise) {
    MathJax.startup.promise.then(report, report);
  } else {
    report();
  }
});
</script>"""


def _layout(browser: str, page: Path) -> dict:
    """What the layout probe reports for ``page`` in a window WINDOW_WIDTH pixels wide."""
    with tempfile.TemporaryDirectory(prefix="lpvff-chromium-") as profile:
        html = page.read_text(encoding="utf-8")
        base = f'<base href="{page.parent.as_uri()}/">'
        html = re.sub(r"<head([^>]*)>", lambda m: f"<head{m.group(1)}>{base}", html, count=1)
        html = html.replace("</body>", LAYOUT_PROBE + "</body>", 1)
        copy = Path(profile) / page.name
        copy.write_text(html, encoding="utf-8")
        cmd = [browser, *CHROMIUM_FLAGS, f"--user-data-dir={profile}/profile",
               f"--window-size={WINDOW_WIDTH},1000", "--dump-dom", copy.as_uri()]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120,
                              stdin=subprocess.DEVNULL)
    found = _soup(proc.stdout).find(id="lpvff-layout-probe") if "<html" in proc.stdout else None
    if found is None:
        raise RuntimeError(f"the layout probe did not run on {page} (exit {proc.returncode})")
    return json.loads(found.get_text())


def _source_markdown(name: str) -> str:
    """The markdown a page is built from: a notebook's markdown cells, or the .md file."""
    nb = ROOT / f"{name}.ipynb"
    if nb.is_file():
        cells = json.loads(nb.read_text(encoding="utf-8"))["cells"]
        return "\n".join("".join(c["source"]) if isinstance(c["source"], list) else c["source"]
                         for c in cells if c["cell_type"] == "markdown")
    md = ROOT / f"{name}.md"
    return md.read_text(encoding="utf-8") if md.is_file() else ""


GLUE_TEXT = re.compile(r"\{glue:text\}`")
EXERCISE = re.compile(r"^[`:]{3,}\{exercise(?:-start)?\}", re.M)
SOLUTION = re.compile(r"^[`:]{3,}\{solution(?:-start)?\}", re.M)


@pytest.fixture(scope="module")
def layout(built) -> dict[str, dict]:
    """Map document name -> what the layout probe reports in a WINDOW_WIDTH-pixel window."""
    browser = _chromium()
    if browser is None:
        _unavailable("headless Chromium not found (Debian: apt-get install -y chromium)")
    with ThreadPoolExecutor(max_workers=min(4, os.cpu_count() or 1)) as pool:
        return dict(zip(PAGES, pool.map(lambda name: _layout(browser, built[name]), PAGES)))


@pytest.fixture(scope="module")
def built() -> dict[str, Path]:
    """Map document name -> built HTML file; unavailable if the book has not been built."""
    if not HTML.is_dir():
        _unavailable(f"no built book at {HTML}; {BUILD_HINT}")
    files = {name: HTML / f"{name}.html" for name in PAGES}
    missing = [str(p.relative_to(ROOT)) for p in files.values() if not p.is_file()]
    if missing:
        _unavailable(f"built book lacks {', '.join(missing)}; {BUILD_HINT}")
    return files


@pytest.fixture(scope="module")
def rendered(built) -> dict[str, str]:
    """Map document name -> DOM after Chromium has run the page's scripts (MathJax)."""
    browser = _chromium()
    if browser is None:
        _unavailable("headless Chromium not found (Debian: apt-get install -y chromium)")
    with ThreadPoolExecutor(max_workers=min(4, os.cpu_count() or 1)) as pool:
        doms = pool.map(lambda name: _dump_dom(browser, built[name]), PAGES)
        return dict(zip(PAGES, doms))


def _soup(text: str):
    return bs4.BeautifulSoup(text, "html.parser")


def _main(soup):
    """The page's own content, without navigation side bars."""
    return soup.find("article") or soup.find("main") or soup


def _static(built, name) -> "bs4.BeautifulSoup":
    return _soup(built[name].read_text(encoding="utf-8"))


@pytest.mark.parametrize("name", PAGES)
def test_mathjax_is_local(built, name):
    soup = _static(built, name)
    srcs = [s.get("src", "") for s in soup.find_all("script")]
    mathjax = [s for s in srcs if "mathjax" in s.lower()]
    if _main(soup).select(".math"):
        assert mathjax, f"{name}: page has math but loads no MathJax script"
    for src in mathjax:
        assert not urlsplit(src).scheme, f"{name}: MathJax loaded from a remote URL: {src}"
        local = (built[name].parent / unquote(urlsplit(src).path)).resolve()
        assert local.is_file(), f"{name}: MathJax script {src} missing from the build"
        assert local.is_relative_to(HTML / "_static"), f"{name}: MathJax not under _static"


@pytest.mark.parametrize("name", PAGES)
def test_math_is_rendered(built, rendered, name):
    n_math = len(_main(_static(built, name)).select(".math"))
    dom = _main(_soup(rendered[name]))
    n_rendered = len(dom.find_all("mjx-container"))
    if n_math == 0:
        return  # nothing to typeset on this page
    assert n_rendered >= n_math, (
        f"{name}: {n_math} math elements but only {n_rendered} typeset by MathJax")
    errors = dom.find_all("mjx-merror")
    assert not errors, f"{name}: MathJax reported errors: {[e.get_text() for e in errors][:3]}"


@pytest.mark.parametrize("name", PAGES)
def test_images_exist(built, rendered, name):
    dom = _main(_soup(rendered[name]))
    for img in dom.find_all("img"):
        src = img.get("src", "")
        assert src, f"{name}: <img> without src"
        if src.startswith("data:"):
            continue
        parts = urlsplit(src)
        assert not parts.scheme or parts.scheme == "file", f"{name}: remote image {src}"
        path = Path(unquote(parts.path)) if parts.scheme == "file" else \
            built[name].parent / unquote(parts.path)
        assert path.is_file(), f"{name}: image {src} not found in the build"
        assert path.stat().st_size > 0, f"{name}: image {src} is empty"


@pytest.mark.parametrize("name", PAGES)
def test_figures_are_numbered(rendered, name):
    dom = _main(_soup(rendered[name]))
    for fig in dom.find_all("figure"):
        caption = fig.find("figcaption")
        if caption is None or not caption.get_text(strip=True):
            continue
        number = caption.select_one(".caption-number")
        assert number is not None, f"{name}: unnumbered figure '{caption.get_text()[:60]}'"
        assert FIG_NUMBER.match(number.get_text()), (
            f"{name}: figure number '{number.get_text()}' is not of the form 'Fig. N'")
        assert fig.find("img") is not None, f"{name}: captioned figure without an image"


@pytest.mark.parametrize("name", PAGES)
def test_figures_are_visible(built, rendered, name):
    probe = _soup(rendered[name]).find(id="lpvff-image-probe")
    assert probe is not None, f"{name}: the image probe did not run (page never finished loading)"
    images = json.loads(probe.get_text())
    n_static = len(_main(_static(built, name)).find_all("img"))
    assert len(images) == n_static, f"{name}: {n_static} images in the page, {len(images)} probed"
    for img in images:
        assert img["complete"] and img["width"] > 0 and img["height"] > 0, (
            f"{name}: image {img['src']} was not loaded or not decoded by the browser: {img}")


def _prose(soup):
    """The page's content without code cells and code blocks."""
    main = _main(soup)
    for node in main.select("pre, div.highlight, div.cell_input"):
        node.decompose()
    return main


@pytest.mark.parametrize("name", PAGES)
def test_glued_numbers_are_rendered(built, name):
    prose = _prose(_static(built, name))
    text = prose.get_text(" ")
    assert "{glue" not in text, f"{name}: a raw glue role is left in the page: " + \
        text[max(text.find("{glue") - 60, 0):text.find("{glue") + 60]
    pasted = prose.select(".pasted-text")
    expected = len(GLUE_TEXT.findall(_source_markdown(name)))
    assert len(pasted) >= expected, (   # other glue roles ({glue}, {glue:}) may paste text too
        f"{name}: {expected} {{glue:text}} roles in the source, {len(pasted)} pasted values rendered")
    empty = [str(p)[:80] for p in pasted if not p.get_text(strip=True)]
    assert not empty, f"{name}: empty pasted values: {empty}"


@pytest.mark.parametrize("name", PAGES)
def test_exercise_solutions_are_closed_toggles(rendered, name):
    source = _source_markdown(name)
    n_ex, n_sol = len(EXERCISE.findall(source)), len(SOLUTION.findall(source))
    dom = _main(_soup(rendered[name]))
    exercises, solutions = dom.select("div.exercise"), dom.select("div.solution")
    assert (len(exercises), len(solutions)) == (n_ex, n_sol), (
        f"{name}: source has {n_ex} exercises and {n_sol} solutions, the page shows "
        f"{len(exercises)} and {len(solutions)}")
    for sol in solutions:
        classes = set(sol.get("class", []))
        title = sol.select_one(".admonition-title")
        label = title.get_text(" ", strip=True)[:60] if title else sol.get("id")
        assert {"dropdown", "toggle", "toggle-hidden"} <= classes, (
            f"{name}: solution '{label}' is not a closed toggle (classes {sorted(classes)})")
        button = sol.select_one("button.toggle-button")
        assert button is not None and button.get("aria-expanded") == "false", (
            f"{name}: solution '{label}' has no closed toggle button")


def test_chapters_one_and_two_have_exercises_glue_and_figures(built, rendered):
    """The checks above must not be vacuous on the chapters that have been converted."""
    for name in ("book/01_problem", "book/02_change_of_variables"):
        assert name in PAGES
        dom = _main(_soup(rendered[name]))
        assert len(dom.select("div.exercise")) >= 2, f"{name}: fewer than two exercises"
        assert len(_prose(_static(built, name)).select(".pasted-text")) >= 10, f"{name}: little glue"
        assert len(dom.select("figure img")) >= 2, f"{name}: fewer than two figures"


def test_intro_has_math_figure_and_citations(built, rendered):
    """The front page must exercise everything above, so the checks are never vacuous."""
    name = PAGES[0]
    dom = _main(_soup(rendered[name]))
    assert dom.find_all("mjx-container"), "intro: no typeset math"
    numbers = [n.get_text(strip=True) for n in dom.select("figure .caption-number")]
    assert numbers and numbers[0] == "Fig. 1", f"intro: first figure numbered {numbers}"
    refs = [a.get_text(strip=True) for a in dom.select("a.reference.internal")]
    assert "Fig. 1" in refs, "intro: no {numref} link to Fig. 1"
    cites = [c.get_text(" ", strip=True) for c in dom.select(".bibtex-citation")]
    cites += [a.get("title", "") for a in dom.select("a.reference.internal")]
    assert any("van Haren" in c for c in cites), "intro: citation of the paper not rendered"
    bib = _main(_soup(rendered[PAGES[-1]])).get_text(" ", strip=True).lower()
    assert "kernel-based identification approach to lpv feedforward" in bib, (
        f"{PAGES[-1]}: the bibliography does not list the reproduced paper")


# ------------------------------------------------------------------ what a reader trips over
TABLE_RULE = re.compile(r"^\s*\|?\s*:?-{3,}:?\s*(\|\s*:?-{3,}:?\s*)+\|?\s*$", re.M)
TABLE_DIRECTIVE = re.compile(r"^[`:]{3,}\{(?:list-table|table|csv-table)\}", re.M)
SCI_NUMBER = re.compile(r"^[-+−]?\d+(?:\.\d+)?[eE][-+]?\d+$")
HASHED_IMAGE = re.compile(r"/_images/[0-9a-f]{32,}\.(?:png|jpg|svg)$")


def _n_source_tables(source: str) -> int:
    """Markdown pipe tables (a header rule line) plus table directives, outside code fences."""
    prose = re.sub(r"^```(?!\{)[^\n]*\n.*?^```", "", source, flags=re.M | re.S)
    pipe = 0
    for block in re.split(r"\n\s*\n", prose):
        if TABLE_RULE.search(block):
            pipe += 1
    return pipe + len(TABLE_DIRECTIVE.findall(prose))


@pytest.mark.parametrize("name", PAGES)
def test_markdown_tables_reach_the_page_as_tables(built, name):
    main = _main(_static(built, name))
    expected = _n_source_tables(_source_markdown(name))
    tables = main.find_all("table")
    assert len(tables) >= expected, (
        f"{name}: the source has {expected} tables, the page shows {len(tables)} <table> elements")
    raw = [p.get_text(" ", strip=True)[:80] for p in main.find_all("p")
           if p.get_text(strip=True).startswith("|") and re.search(r"\|\s*:?-{3,}", p.get_text())]
    assert not raw, f"{name}: a table reaches the page as raw pipes: {raw}"


@pytest.mark.parametrize("name", PAGES)
def test_no_image_twice_on_a_page(built, name):
    srcs = [img.get("src", "") for img in _main(_static(built, name)).find_all("img")]
    twice = sorted({s for s in srcs if srcs.count(s) > 1})
    assert not twice, (f"{name}: images shown more than once (a glued figure whose cell also "
                       f"displays it?): {twice}")


@pytest.mark.parametrize("name", PAGES)
def test_every_image_has_its_own_alt_text(built, name):
    bad = [img.get("src", "") for img in _main(_static(built, name)).find_all("img")
           if not img.get("alt", "").strip() or img.get("alt", "").strip() == img.get("src", "")]
    assert not bad, f"{name}: images without alt text (a figure needs :alt:): {bad}"


@pytest.mark.parametrize("name", PAGES)
def test_display_equations_fit_the_window(layout, name):
    clipped = {m["text"][:60]: (m["scroll"], m["client"]) for m in layout[name]["math"]
               if m["scroll"] > m["client"] + 1}
    assert not clipped, (f"{name}: display equations wider than their box at {WINDOW_WIDTH} px "
                         f"(typeset width, box width): {clipped}")


def test_layout_probe_sees_the_page():
    """The probe runs at the intended width and finds math and figures (or the checks are void)."""
    if not HTML.is_dir() or _chromium() is None:
        _unavailable("needs the built book and Chromium")
    out = _layout(_chromium(), HTML / "book" / "01_problem.html")
    assert out["width"] == WINDOW_WIDTH
    assert len(out["math"]) >= 5 and len(out["images"]) >= 2


@pytest.mark.parametrize("name", PAGES)
def test_figures_keep_their_lettering_readable(layout, name):
    """A matplotlib figure (hash-named image) shown at s times its natural width has its smallest
    letters at MIN_FONT_PT * 100 / 96 * s points on the page; that must be at least 9 pt."""
    from lpvff.studies.plotting import MIN_FONT_PT
    least = 9.0 / (MIN_FONT_PT * 100 / 96)
    small = [(img["src"].rsplit("/", 1)[-1][:12], round(img["shown"] / img["natural"], 2))
             for img in layout[name]["images"]
             if HASHED_IMAGE.search(img["src"] or "") and img["natural"]
             and img["shown"] / img["natural"] < least]
    assert not small, (f"{name}: figures shown at less than {least:.2f} of their natural width at "
                       f"{WINDOW_WIDTH} px (draw them at lpvff.studies.plotting.TEXT_WIDTH_IN): {small}")


@pytest.mark.parametrize("name", PAGES)
def test_glued_numbers_are_written_for_reading(built, name):
    bad = [p.get_text() for p in _main(_static(built, name)).select(".pasted-text")
           if SCI_NUMBER.match(p.get_text().strip())]
    assert not bad, f"{name}: glued numbers in computer notation: {bad[:5]}"


@pytest.mark.parametrize("name", PAGES)
def test_link_text_has_no_raw_latex(built, name):
    bad = sorted({a.get_text(" ", strip=True)[:70] for a in _static(built, name).find_all("a")
                  if re.search(r"\\[a-zA-Z]+|\$", a.get_text())})
    assert not bad, f"{name}: links whose text is raw LaTeX (a title with math?): {bad}"


# ------------------------------------------------------------------ static: no build needed
NOTEBOOKS = sorted((ROOT / "book").glob("*.ipynb"))
MAX_CODE_LINE = 100


def _notebook_cells(path: Path) -> list[dict]:
    return json.loads(path.read_text(encoding="utf-8"))["cells"]


def long_code_lines(path: Path, limit: int = MAX_CODE_LINE) -> list[str]:
    """``cell N line M (L chars)`` for every code line longer than ``limit``."""
    out = []
    for i, cell in enumerate(_notebook_cells(path)):
        if cell["cell_type"] != "code":
            continue
        source = "".join(cell["source"]) if isinstance(cell["source"], list) else cell["source"]
        out += [f"cell {i} line {k + 1} ({len(line)} chars)"
                for k, line in enumerate(source.split("\n")) if len(line) > limit]
    return out


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_code_lines_fit(path):
    long = long_code_lines(path)
    assert not long, (f"{path.name}: {len(long)} code lines longer than {MAX_CODE_LINE} characters "
                      f"(the page scrolls them sideways): {long[:8]}")


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_no_markdown_table_as_cell_output(path):
    bad = []
    for i, cell in enumerate(_notebook_cells(path)):
        for out in cell.get("outputs", []):
            md = out.get("data", {}).get("text/markdown", "")
            md = "".join(md) if isinstance(md, list) else md
            if TABLE_RULE.search(md):
                bad.append(f"cell {i}")
    assert not bad, (f"{path.name}: markdown tables displayed as cell outputs ({bad}); write them "
                     "in a markdown cell with glued numbers")


def test_static_rules_catch_planted_defects(tmp_path):
    """The static rules are not vacuous: a long line, a displayed table and table counting."""
    nb = {"cells": [{"cell_type": "code", "source": "x = 1\n" + "y" * 101, "outputs": [
        {"output_type": "display_data", "data": {"text/markdown": "| a | b |\n|---|---|\n| 1 | 2 |"}}]}]}
    path = tmp_path / "planted.ipynb"
    path.write_text(json.dumps(nb), encoding="utf-8")
    assert long_code_lines(path) == ["cell 0 line 2 (101 chars)"]
    with pytest.raises(AssertionError, match="markdown tables displayed"):
        test_no_markdown_table_as_cell_output(path)
    assert _n_source_tables("text\n\n| a | b |\n| --- | --- |\n| 1 | 2 |\n\nmore") == 1
    assert _n_source_tables("```python\n| a |\n|---|---|\n```") == 0
    assert _n_source_tables("```{list-table} T\n* - a\n```") == 1
    assert SCI_NUMBER.match("1.5e+04") and not SCI_NUMBER.match("0.15")


FONTSIZE = re.compile(r"\b(?:fontsize|labelsize|titlesize)\s*=\s*(\d+(?:\.\d+)?)\b")


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_figures_use_the_book_style(path):
    """A notebook that draws with matplotlib sets the book's style (figure width, fonts) and sets
    no font smaller than lpvff.studies.plotting.MIN_FONT_PT: with the page check of the figures' scale this
    keeps every letter at 9 pt or more."""
    from lpvff.studies.plotting import MIN_FONT_PT
    code = "\n".join("".join(c["source"]) for c in _notebook_cells(path) if c["cell_type"] == "code")
    if "plt.subplots" not in code and "plt.figure" not in code:
        return
    assert "use_book_style()" in code, f"{path.name}: draws figures without use_book_style()"
    small = sorted({m.group(0) for m in FONTSIZE.finditer(code) if float(m.group(1)) < MIN_FONT_PT})
    assert not small, f"{path.name}: fonts below {MIN_FONT_PT} pt: {small}"
