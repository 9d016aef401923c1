"""Every package name the book's prose and the README mention (``lpvff.data.faults``,
``lpvff.identification.identify.NOISE_VARIANCE``) exists: a module moved or a class renamed
leaves a reader with a name to look up that is not there."""
import importlib
import re
from pathlib import Path

import nbformat
import pytest

ROOT = Path(__file__).resolve().parents[1]
NAME = re.compile(r"lpvff(?:\.[A-Za-z_][A-Za-z0-9_]*)+")


def prose(path: Path) -> str:
    if path.suffix == ".ipynb":
        return "\n".join(c.source for c in nbformat.read(path, as_version=4).cells if c.cell_type == "markdown")
    return path.read_text()


def resolves(dotted: str) -> bool:
    """The longest importable module prefix, then attributes (a trailing sentence dot excluded)."""
    parts = dotted.rstrip(".").split(".")
    for k in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:k]))
        except ImportError:
            continue
        for attr in parts[k:]:
            if not hasattr(obj, attr):
                return False
            obj = getattr(obj, attr)
        return True
    return False


SOURCES = sorted(ROOT.glob("book/*.ipynb")) + sorted(ROOT.glob("book/*.md")) + [ROOT / "README.md"]


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: p.name)
def test_every_package_name_in_the_prose_exists(path):
    missing = sorted({m for m in NAME.findall(prose(path)) if not resolves(m)})
    assert not missing, f"{path.name} names what the package does not have: {missing}"


def test_the_check_catches_a_moved_module():
    assert resolves("lpvff.data.faults.screen") and not resolves("lpvff.faults")
