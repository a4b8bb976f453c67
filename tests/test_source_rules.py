"""Rules of the source that no other test would catch.

* No ``assert`` in ``src/mvmpc``: Python drops them under ``-O``, so a check written as one is
  no check at all there. A check raises an exception that says what is wrong.
"""

from __future__ import annotations

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src" / "mvmpc"


def test_no_assert_in_the_package():
    found = []
    for path in sorted(SRC.rglob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        found += [f"{path.relative_to(SRC.parent)}:{n.lineno}" for n in ast.walk(tree)
                  if isinstance(n, ast.Assert)]
    assert len(list(SRC.rglob("*.py"))) > 100  # the package was found
    assert found == [], f"assert statements in the package: {found}"
