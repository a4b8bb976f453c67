"""The architecture's import rule, checked on the source: imports run one way,
``network ← plant ← identification, control ← scenarios ← report ← studies ← bench, cli``, and
``control`` never imports ``plant`` (a controller sees measurements only).

Every ``import`` of an ``mvmpc`` module counts, also those inside functions.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src" / "mvmpc"

#: Top-level modules every layer may use (plain data and conventions, no behaviour of a layer).
BASE = {"signals", "conventions", "yaml_files", "csv_files", "user_input", "atomic_files",
        "blas_threads"}

#: What each package may import besides itself and BASE.
ALLOWED: dict[str, set[str]] = {
    "network": set(),
    "plant": {"network"},
    "identification": {"network", "plant"},
    "control": {"network"},
    "scenarios": {"network", "plant", "identification", "control"},
    "report": {"network", "plant", "identification", "control", "scenarios"},
    "studies": {"network", "plant", "identification", "control", "scenarios", "report"},
    "bench": {"network", "plant", "identification", "control", "scenarios", "report", "studies"},
    "cli": {"network", "plant", "identification", "control", "scenarios", "report", "studies",
            "bench"},
    "__main__": {"cli"},  # python -m mvmpc
}


def _imports(path: Path) -> set[str]:
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        else:
            continue
        out |= {n.split(".")[1] for n in names if n.startswith("mvmpc.") and n.count(".") >= 1}
    return out


def _package(path: Path) -> str:
    rel = path.relative_to(SRC)
    return rel.parts[0] if len(rel.parts) > 1 else rel.stem


MODULES = sorted(p for p in SRC.rglob("*.py") if _package(p) not in BASE | {"__init__"})


def test_every_package_has_a_rule():
    assert {_package(p) for p in MODULES} <= set(ALLOWED)


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(SRC)))
def test_imports_run_one_way(path):
    pkg = _package(path)
    bad = _imports(path) - ALLOWED[pkg] - BASE - {pkg}
    assert not bad, f"{path.relative_to(SRC)} ({pkg}) imports {sorted(bad)}"


def test_base_modules_import_no_layer():
    for name in BASE:
        assert not (_imports(SRC / f"{name}.py") - BASE), name


def test_the_rule_catches_a_violation(tmp_path):
    """The checker itself: a function-level import of the plant from control is found."""
    f = tmp_path / "x.py"
    f.write_text("def f():\n    from mvmpc.plant.simulator import Plant\n    return Plant\n")
    assert _imports(f) == {"plant"}
    assert "plant" not in ALLOWED["control"]
