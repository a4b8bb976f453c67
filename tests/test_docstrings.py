"""Every parameter of the public API is documented (after python-control's docstring test).

For every module of ``mvmpc`` (found by walking ``mvmpc.__path__``; a module that fails to
import fails :func:`test_module_imports`) and every name of its ``__all__`` defined in that
module:

* a function's parameters must appear in its docstring's numpydoc ``Parameters`` (or
  ``Other Parameters``) section;
* a class's ``__init__`` parameters must appear in the class docstring's ``Parameters`` or
  ``Attributes`` section (a dataclass's fields are documented under ``Attributes``), or in the
  ``Parameters`` section of ``__init__``'s own docstring;
* each public method's (also static and class methods') parameters must appear in the method
  docstring's ``Parameters`` section.

``self``/``cls``, ``*args``/``**kwargs`` and names starting with ``_`` are exempt. The numpydoc
sections are parsed here (numpydoc is not a dependency): an entry is a line at the section's
indentation, ``name : type`` or ``name``, or a group ``a, b : float``.
"""

from __future__ import annotations

import importlib
import inspect
import pkgutil
import re
from collections.abc import Callable
from dataclasses import dataclass

import pytest

import mvmpc

#: Callables whose parameters are not all documented yet, as ``module:qualname``. This is debt
#: to shrink: document the parameters and remove the entry (the test fails for an entry that has
#: become documented, so the list cannot go stale).
KNOWN_UNDOCUMENTED: set[str] = set()

_SECTION_UNDERLINE = re.compile(r"^\s*-{3,}\s*$")
_ENTRY = re.compile(r"^\*{0,2}[A-Za-z_]\w*(\s*,\s*\*{0,2}[A-Za-z_]\w*)*\s*(:.*)?$")


def numpydoc_sections(doc: str | None) -> dict[str, list[str]]:
    """The names documented in each section of a numpydoc docstring.

    Parameters
    ----------
    doc : str or None
        The docstring (raw, as in ``__doc__``; it is dedented here).

    Returns
    -------
    dict of str to list of str
        Section title (``"Parameters"``, ``"Attributes"``, ...) to the names of its entries,
        groups such as ``a, b : float`` split, leading ``*`` stripped.
    """
    lines = inspect.cleandoc(doc or "").splitlines()
    headers = [
        i for i in range(len(lines) - 1)
        if lines[i].strip() and _SECTION_UNDERLINE.match(lines[i + 1])
    ]
    out: dict[str, list[str]] = {}
    for k, h in enumerate(headers):
        end = headers[k + 1] if k + 1 < len(headers) else len(lines)
        indent = len(lines[h]) - len(lines[h].lstrip())
        names = out.setdefault(lines[h].strip(), [])
        for line in lines[h + 2:end]:
            if not line.strip() or len(line) - len(line.lstrip()) != indent:
                continue
            text = line.strip()
            if _ENTRY.match(text):
                head = text.split(":", 1)[0]
                names += [n.strip().lstrip("*") for n in head.split(",")]
    return out


def _documented(doc: str | None, sections: tuple[str, ...]) -> set[str]:
    found = numpydoc_sections(doc)
    return {n for s in sections for n in found.get(s, [])}


def _parameters(fn: Callable) -> list[str]:
    sig = inspect.signature(fn)
    skip = (inspect.Parameter.VAR_POSITIONAL, inspect.Parameter.VAR_KEYWORD)
    return [
        name for name, p in sig.parameters.items()
        if name not in ("self", "cls") and not name.startswith("_") and p.kind not in skip
    ]


@dataclass(frozen=True)
class Target:
    """One callable to check.

    Attributes
    ----------
    id : str
        ``module:qualname``, the test's id and the key of :data:`KNOWN_UNDOCUMENTED`.
    fn : callable
        The function whose signature is checked.
    docs : tuple of str or None
        The docstrings in which the parameters may be documented.
    sections : tuple of str
        The sections of those docstrings that count.
    """

    id: str
    fn: Callable
    docs: tuple[str | None, ...]
    sections: tuple[str, ...]

    def missing(self) -> list[str]:
        """The parameters of :attr:`fn` documented in none of :attr:`docs`."""
        documented: set[str] = set()
        for doc in self.docs:
            documented |= _documented(doc, self.sections)
        return [p for p in _parameters(self.fn) if p not in documented]


_PARAMS = ("Parameters", "Other Parameters")


def _module_names() -> list[str]:
    return sorted(m.name for m in pkgutil.walk_packages(mvmpc.__path__, "mvmpc."))


def _targets_of(mod) -> list[Target]:
    out: list[Target] = []
    for name in getattr(mod, "__all__", ()):
        obj = getattr(mod, name, None)
        if getattr(obj, "__module__", None) != mod.__name__:
            continue
        key = f"{mod.__name__}:{name}"
        if inspect.isfunction(obj):
            out.append(Target(key, obj, (obj.__doc__,), _PARAMS))
        elif inspect.isclass(obj):
            init = obj.__dict__.get("__init__")
            if inspect.isfunction(init):
                out.append(Target(key, init, (obj.__doc__, init.__doc__),
                                  (*_PARAMS, "Attributes")))
            for mname, member in obj.__dict__.items():
                if mname.startswith("_"):
                    continue
                fn = member.__func__ if isinstance(member, staticmethod | classmethod) else member
                if inspect.isfunction(fn):
                    out.append(Target(f"{key}.{mname}", fn, (fn.__doc__,), _PARAMS))
    return out


def _all_targets() -> list[Target]:
    out: list[Target] = []
    for name in _module_names():
        try:
            mod = importlib.import_module(name)
        except Exception:  # reported by test_module_imports
            continue
        out += [t for t in _targets_of(mod) if _parameters(t.fn)]
    return out


TARGETS = _all_targets()


@pytest.mark.parametrize("name", _module_names())
def test_module_imports(name):
    importlib.import_module(name)


@pytest.mark.parametrize("target", TARGETS, ids=lambda t: t.id)
def test_parameters_documented(target):
    missing = target.missing()
    if target.id in KNOWN_UNDOCUMENTED:
        assert missing, f"{target.id} is documented now: remove it from KNOWN_UNDOCUMENTED"
    else:
        assert not missing, f"{target.id}: parameters missing from the docstring: {missing}"


def test_known_undocumented_exist():
    assert KNOWN_UNDOCUMENTED <= {t.id for t in TARGETS}


def test_parser_reads_groups_and_types():
    doc = """Summary.

    Parameters
    ----------
    a, b : float
        Two numbers, with a line ``c : int`` inside a description.
    *args
        Ignored.
    d
        No type.

    Returns
    -------
    e : int
    """
    found = numpydoc_sections(doc)
    assert found["Parameters"] == ["a", "b", "args", "d"]
    assert found["Returns"] == ["e"]
