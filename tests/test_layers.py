"""The house rules of the package's layout, read from the source (every import statement, also the
ones inside functions): the core never imports the simulator side, the simulator never imports the
core or the policies, and no module imports another module's private name."""

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "handover_sim"


def _imports(path: Path):
    """(line, imported module, names) of every import in the file; names is () for `import m`."""
    out = []
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name, ()) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.append((node.lineno, node.module, tuple(a.name for a in node.names)))
    return out


def _modules(sub: str):
    files = sorted((PKG / sub).rglob("*.py"))
    assert files, sub
    return files


def _top(module: str, depth: int) -> str:
    return ".".join(module.split(".")[:depth])


@pytest.mark.parametrize("sub, forbidden", [
    ("promp", {"mujoco", "dm_control", "mink", "handover_sim.sim", "handover_sim.policy",
               "handover_sim.experiments", "handover_sim.demos"}),
    ("sim", {"handover_sim.promp", "handover_sim.policy", "handover_sim.experiments"}),
])
def test_a_layer_never_imports_the_ones_it_must_not(sub, forbidden):
    bad = [f"{p.relative_to(PKG)}:{line} imports {m}" for p in _modules(sub) for line, m, _ in _imports(p)
           if _top(m, 1) in forbidden or _top(m, 2) in forbidden]
    assert not bad, bad


def test_no_module_imports_another_modules_private_name():
    bad = [f"{p.relative_to(PKG)}:{line} imports {n} from {m}" for p in _modules(".")
           for line, m, names in _imports(p) if m.startswith("handover_sim")
           for n in names if n.startswith("_")]
    assert not bad, bad
