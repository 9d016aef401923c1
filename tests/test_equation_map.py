"""The paper <-> book equation map (book/equation_map.md) lists every numbered equation of the paper
once, in the paper's order, and points only at equations the book defines.

The paper's numbering is read from its text where the paper is reachable (``shared/paper/`` beside
the repository, or ``LPVFF_PAPER``); it is not part of the repository, so elsewhere the numbering
stated below (the published one: (1)-(24), with (8a), (8b), (23a), (23b)) is used.
"""
import os
import re
from pathlib import Path

import nbformat
import pytest

ROOT = Path(__file__).resolve().parents[1]
MAP = ROOT / "book" / "equation_map.md"
PUBLISHED = [str(k) for k in range(1, 8)] + ["8a", "8b"] + [str(k) for k in range(9, 23)] + ["23a", "23b", "24"]


def _paper_numbers():
    folder = Path(os.environ.get("LPVFF_PAPER", ROOT.parent / "shared" / "paper"))
    files = sorted(folder.glob("*.md")) if folder.is_dir() else []
    if not files:
        return None
    text = "\n".join(f.read_text() for f in files)
    # an equation's number closes its display: "... (12)$$" or "& (8a)" in a cases block
    found = re.findall(r"\((\d{1,2}[a-z]?)\)\s*(?:\$\$|\\\\|\\end)|&\s*\((\d{1,2}[a-z]?)\)", text)
    out = []
    for a, b in found:
        n = a or b
        if n not in out:
            out.append(n)
    return out


def map_rows(text):
    """The paper column of every row, expanded: '(11)-(13)' -> 11, 12, 13; '(8a), (8b)' -> 8a, 8b."""
    out = []
    for cell in re.findall(r"^\* - (\(.*\))\s*$", text, flags=re.M):
        for part in re.split(r",\s*", cell):
            m = re.fullmatch(r"\((\d+)\)-\((\d+)\)", part.strip())
            if m:
                out += [str(k) for k in range(int(m.group(1)), int(m.group(2)) + 1)]
            else:
                out.append(part.strip().strip("()"))
    return out


def _numbering():
    return _paper_numbers() or PUBLISHED


def test_the_published_numbering_is_the_papers():
    found = _paper_numbers()
    if found is None:
        pytest.skip("the paper's text is not reachable (shared/paper beside the repository)")
    assert found == PUBLISHED


def test_every_paper_equation_is_in_the_map_once_and_in_order():
    rows = map_rows(MAP.read_text())
    assert rows == _numbering(), (f"missing: {sorted(set(_numbering()) - set(rows))}, "
                                  f"unknown: {sorted(set(rows) - set(_numbering()))}")


def test_every_book_equation_the_map_names_is_defined_in_a_chapter():
    defined = set()
    for nb_path in (ROOT / "book").glob("*.ipynb"):
        for cell in nbformat.read(nb_path, as_version=4).cells:
            if cell.cell_type == "markdown":
                defined |= set(re.findall(r"\$\$\s*\(([\w-]+)\)", cell.source))
    named = set(re.findall(r"\{eq\}`([\w-]+)`", MAP.read_text()))
    assert named and named <= defined, f"not defined in any chapter: {sorted(named - defined)}"


def test_the_row_reader_catches_a_missing_row():
    text = MAP.read_text()
    planted = re.sub(r"^\* - \(16\)\s*$", "* - (16a)", text, flags=re.M)
    assert map_rows(planted) != _numbering()
