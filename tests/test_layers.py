"""The package's layers import in one direction only (issue 10).

Every module of ``lpvff`` has a layer; a module may import (at module level) from its own layer
or below, never from above, the imports form no cycle, and no ``lpvff`` import hides inside a
function (the way a cycle is usually dodged) -- except in the command-line layer, which imports
what only one command needs inside that command (start-up time; the direction is still checked).
The layers, bottom up:

0 data and systems, 1 Gaussian processes, 2 the model and its identifiers, 3 diagnosis,
4 studies (and the book's plotting glue), 5 the command line and the package's public names.
"""
import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "lpvff"

LAYERS = {
    # 0: data and systems
    "errors": 0, "datasets": 0, "signals": 0, "progress": 0, "dataio": 0, "faults": 0, "robot": 0,
    "threads": 0,
    "plant": 0, "controller": 0, "trajectory": 0, "simulation": 0,
    # 1: kernels, bases, parameter functions, the estimator
    "kernels": 1, "basis": 1, "functions": 1, "estimator": 1, "distributed": 1,
    # 2: the feedforward model and its identifiers
    "model": 2, "feedforward": 2, "identification": 2, "iv": 2,
    # 3: closing the loop on measured data
    "diagnosis": 3,
    # 4: studies and the book's helpers
    "benchmark": 4, "noise_study": 4, "robustness": 4, "analysis": 4, "plotting": 4,
    # 5: the command line, the public names
    "cli": 5, "__main__": 5, "__init__": 5,
}
TOP = 5


def _imports(path: Path):
    """(module imported, line, at module level?) for every lpvff import in ``path``."""
    tree = ast.parse(path.read_text(), str(path))
    top = {id(n) for n in tree.body}
    out = []
    for node in ast.walk(tree):
        names = []
        if isinstance(node, ast.ImportFrom):
            if node.level == 1:
                names = [node.module] if node.module else [a.name for a in node.names]
            elif node.module and (node.module == "lpvff" or node.module.startswith("lpvff.")):
                rest = node.module.split(".")[1:]
                names = [rest[0]] if rest else [a.name for a in node.names]
        elif isinstance(node, ast.Import):
            names = [a.name.split(".")[1] for a in node.names if a.name.startswith("lpvff.")]
        for n in names:
            n = n.split(".")[0]
            if n == "__version__":
                continue
            out.append((n, node.lineno, id(node) in top))
    return out


def graph():
    g = {}
    for path in sorted(PACKAGE.glob("*.py")):
        g[path.stem] = _imports(path)
    return g


def test_every_module_has_a_layer():
    missing = sorted(set(graph()) - set(LAYERS))
    assert not missing, f"modules without a layer (add them to LAYERS): {missing}"


def test_imports_only_go_down_and_sit_at_module_level():
    bad = []
    for mod, imports in graph().items():
        for target, line, top_level in imports:
            if target not in LAYERS:
                bad.append(f"{mod}.py:{line} imports unknown lpvff.{target}")
            elif LAYERS[target] > LAYERS[mod]:
                bad.append(f"{mod}.py:{line} (layer {LAYERS[mod]}) imports {target} (layer {LAYERS[target]})")
            if not top_level and LAYERS.get(mod) != TOP:
                bad.append(f"{mod}.py:{line} imports lpvff.{target} inside a function")
    assert not bad, "\n".join(bad)


def test_no_import_cycle():
    g = {m: {t for t, _, _ in imps if t != m} for m, imps in graph().items()}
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


def test_the_checker_sees_a_wrong_import(tmp_path, monkeypatch):
    """The rule can fail: a diagnosis import in the estimator (layer 1 -> 3) and a local import are caught."""
    fake = tmp_path / "lpvff"
    fake.mkdir()
    for path in PACKAGE.glob("*.py"):
        (fake / path.name).write_text(path.read_text())
    (fake / "estimator.py").write_text((fake / "estimator.py").read_text()
                                       + "\nfrom .diagnosis import diagnose\n\ndef f():\n    from . import cli\n")
    monkeypatch.setattr(__import__(__name__), "PACKAGE", fake)
    with pytest.raises(AssertionError) as info:
        test_imports_only_go_down_and_sit_at_module_level()
    assert "estimator.py" in str(info.value) and "inside a function" in str(info.value)
