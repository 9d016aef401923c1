"""The package's layers import in one direction only, and the folders show them.

``lpvff`` is a handful of subpackages, each a layer; a module may import (at module level) from
its own layer or below, never from above, the packages' imports form no cycle, and no ``lpvff``
import hides inside a function (the way a cycle is usually dodged) -- except in the command-line
layer, which imports what only one command needs inside that command (start-up time; the
direction is still checked).  The layers, bottom up:

0 ``errors``, ``signals``, ``data`` (records, files, faults, data sets) and ``systems`` (the
  paper's plant, controller, trajectories, simulator);
1 ``gp`` (kernels, bases, parameter functions, the estimator);
2 ``model`` (terms, specs, model files, the feedforward) and ``identification``;
3 ``diagnosis``;
4 ``studies`` (benchmark, noise study, robustness, the book's analysis and plotting glue);
5 ``cli`` and the package's public names (``__init__``, ``__main__``).
"""
import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "lpvff"

LAYERS = {
    "errors": 0, "signals": 0, "data": 0, "systems": 0,
    "gp": 1,
    "model": 2, "identification": 2,
    "diagnosis": 3,
    "studies": 4,
    "cli": 5, "__main__": 5, "__init__": 5,
}
TOP = 5
MAX_ENTRIES = 12


def _unit(path: Path, root: Path) -> str:
    """The layer unit of a file: its subpackage, or the top-level module's name."""
    rel = path.relative_to(root)
    return rel.parts[0] if len(rel.parts) > 1 else rel.stem


def _imports(path: Path, root: Path):
    """(unit imported, line, at module level?) for every lpvff import in ``path``."""
    tree = ast.parse(path.read_text(), str(path))
    top = {id(n) for n in tree.body}
    here = path.relative_to(root).parts[:-1]
    out = []
    for node in ast.walk(tree):
        names = []
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = list(here[:len(here) - node.level + 1])
                parts = base + (node.module.split(".") if node.module else [])
                names = [parts[0]] if parts else [a.name for a in node.names]
            elif node.module and (node.module == "lpvff" or node.module.startswith("lpvff.")):
                rest = node.module.split(".")[1:]
                names = [rest[0]] if rest else [a.name for a in node.names]
        elif isinstance(node, ast.Import):
            names = [a.name.split(".")[1] for a in node.names if a.name.startswith("lpvff.")]
        for n in names:
            if n == "__version__":
                continue
            out.append((n, node.lineno, id(node) in top))
    return out


def graph(root: Path | None = None):
    root = root or PACKAGE
    g = {}
    for path in sorted(root.rglob("*.py")):
        g[str(path.relative_to(root))] = (_unit(path, root), _imports(path, root))
    return g


def test_the_top_level_is_a_dozen_entries_each_with_a_layer():
    entries = sorted(p.stem if p.suffix == ".py" else p.name for p in PACKAGE.iterdir()
                     if (p.suffix == ".py" or (p / "__init__.py").exists()))
    assert len(entries) <= MAX_ENTRIES, f"{len(entries)} entries at the top of lpvff/: {entries}"
    missing = sorted(set(entries) - set(LAYERS))
    assert not missing, f"top-level entries without a layer (add them to LAYERS): {missing}"
    stray = sorted(str(p.relative_to(PACKAGE)) for p in PACKAGE.rglob("*.py")
                   if p.parent != PACKAGE and not (p.parent / "__init__.py").exists())
    assert not stray, f"modules in folders that are not packages: {stray}"


def test_imports_only_go_down_and_sit_at_module_level(root=None):
    bad = []
    for mod, (unit, imports) in graph(root).items():
        for target, line, top_level in imports:
            if target not in LAYERS:
                bad.append(f"{mod}:{line} imports unknown lpvff.{target}")
            elif LAYERS[target] > LAYERS[unit]:
                bad.append(f"{mod}:{line} (layer {LAYERS[unit]}) imports {target} "
                           f"(layer {LAYERS[target]})")
            if not top_level and LAYERS.get(unit) != TOP:
                bad.append(f"{mod}:{line} imports lpvff.{target} inside a function")
    assert not bad, "\n".join(bad)


def test_no_import_cycle_between_packages():
    g = {}
    for unit, imports in graph().values():
        g.setdefault(unit, set()).update(t for t, _, _ in imports if t != unit)
    state = {}

    def visit(m, stack):
        state[m] = 1
        for t in g.get(m, ()):
            if state.get(t) == 1:
                raise AssertionError("import cycle: " + " -> ".join(stack + [m, t]))
            if state.get(t) is None:
                visit(t, stack + [m])
        state[m] = 2

    for m in g:
        if state.get(m) is None:
            visit(m, [])


def test_the_checker_sees_a_wrong_import(tmp_path):
    """The rule can fail: a diagnosis import in the estimator (layer 1 -> 3), a relative one
    upward (gp -> studies) and a local import are caught."""
    fake = tmp_path / "lpvff"
    for path in PACKAGE.rglob("*.py"):
        target = fake / path.relative_to(PACKAGE)
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_text(path.read_text())
    est = fake / "gp" / "estimator.py"
    est.write_text(est.read_text() + "\nfrom lpvff.diagnosis.search import diagnose\n"
                   "from ..studies import benchmark\n\ndef f():\n    from lpvff import cli\n")
    with pytest.raises(AssertionError) as info:
        test_imports_only_go_down_and_sit_at_module_level(fake)
    text = str(info.value)
    assert "gp/estimator.py" in text and "imports diagnosis" in text
    assert "imports studies" in text and "inside a function" in text
