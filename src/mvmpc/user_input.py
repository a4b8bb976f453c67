"""Validating the user's YAML files: what every loader (scenario, control configuration, sweep)
shares.

Each loader describes its file as pydantic models derived from :class:`StrictModel`, checks the
content with them and reports every problem as one error that names the file and the fields::

    try:
        spec = MySpec.model_validate(data)
    except ValidationError as exc:
        raise_problems(MyError, label, [pydantic_problem(e, strip=my_strip) for e in
                                        exc.errors()])

A problem is a ``(field, message)`` pair, the field a dotted path such as ``events[2].factor``.
pydantic writes the member of a union it tried into the error's location (``events.2.load_scale.
factor``); each loader knows its unions and passes a ``strip`` hook (usually
:func:`strip_union_tags`) that drops those tags again.

A base module: it imports no layer of :mod:`mvmpc`, every layer may use it.
"""

from __future__ import annotations

from collections.abc import Callable, Collection, Mapping, Sequence
from typing import Any, NoReturn, TypeVar

from pydantic import AfterValidator, BaseModel, ConfigDict, ValidationError, model_validator
from pydantic_core import PydanticCustomError

__all__ = [
    "InputFileError",
    "StrictModel",
    "field_path",
    "in_range",
    "name_list",
    "pydantic_problem",
    "raise_problems",
    "short",
    "strip_union_tags",
    "unique_names",
    "validate_mapping",
]

#: A problem of a user file: (dotted field path, message).
Problem = tuple[str, str]

#: Turns a pydantic error location into the path the user wrote (union tags dropped).
StripHook = Callable[[Sequence[Any]], list[Any]]

_M = TypeVar("_M", bound=BaseModel)


class InputFileError(ValueError):
    """A user file cannot be used; the message names the file, the field and what is allowed.

    Each loader derives its own error type (``ScenarioError``, ``ConfigError``...) so callers can
    tell the files apart.

    Parameters
    ----------
    message : str
        The error message.

    Attributes
    ----------
    path : str or None
        The file as given (or the label of an in-memory mapping).
    field : str or None
        Dotted path of the first offending field (``events[2].factor``), None for file-level
        problems (unreadable, malformed YAML).
    problems : list of (str, str)
        Every problem found, as (field, message) pairs; the message shows the first one.
    """

    def __init__(self, message: str, *, path: str | None = None, field: str | None = None,
                 problems: list[Problem] | None = None) -> None:
        super().__init__(message)
        self.path = path
        self.field = field
        self.problems = list(problems or ([] if field is None else [(field, message)]))

    @classmethod
    def for_file(cls, message: str, label: str) -> InputFileError:
        """``cls(message, path=label)``: the error factory :mod:`mvmpc.yaml_files` expects.

        Parameters
        ----------
        message : str
            The error message.
        label : str
            The input file.
        """
        return cls(message, path=label)


# ----------------------------------------------------------------------------- models
class StrictModel(BaseModel):
    """Base of every file model: strict types (no ``"1"`` for 1), unknown fields refused with the
    list of allowed ones, no NaN or infinity, immutable, defaults validated too."""

    model_config = ConfigDict(strict=True, extra="forbid", allow_inf_nan=False, frozen=True,
                              validate_default=True)

    @model_validator(mode="before")
    @classmethod
    def _no_unknown_fields(cls, data: Any) -> Any:
        # before pydantic's own extra="forbid", so the message can list what is allowed here
        if isinstance(data, Mapping):
            unknown = [k for k in data if k not in cls.model_fields]
            if unknown:
                raise PydanticCustomError(
                    "unknown_field", "unknown field {name}; allowed here: {allowed}",
                    {"name": repr(unknown[0]), "allowed": ", ".join(cls.model_fields),
                     "field": str(unknown[0])})
        return data


# ----------------------------------------------------------------------------- value validators
def in_range(lo: float | None, hi: float | None, *, lo_open: bool = False, hi_open: bool = False,
             what: str = "") -> AfterValidator:
    """A validator that refuses values outside an interval and names it in interval notation.

    Parameters
    ----------
    lo, hi : float or None
        The bounds (None: unbounded on that side).
    lo_open, hi_open : bool
        Whether the bound itself is excluded.
    what : str
        Unit or meaning appended to the interval (``"s"``, ``"p.u."``).

    Returns
    -------
    pydantic.AfterValidator
        Raises the custom error ``out_of_range``, message ``must be in (0, inf) s, got -1``.
    """

    def check(v: float) -> float:
        bad = ((lo is not None and (v <= lo if lo_open else v < lo))
               or (hi is not None and (v >= hi if hi_open else v > hi)))
        if bad:
            left = "(" if lo_open or lo is None else "["
            right = ")" if hi_open or hi is None else "]"
            a = "-inf" if lo is None else f"{lo:g}"
            b = "inf" if hi is None else f"{hi:g}"
            raise PydanticCustomError(
                "out_of_range", "must be in {interval}{extra}, got {value}",
                {"interval": f"{left}{a}, {b}{right}", "extra": f" {what}" if what else "",
                 "value": v})
        return v

    return AfterValidator(check)


def unique_names(*, allow_empty: bool = False,
                 empty_message: str = "must name at least one element") -> AfterValidator:
    """A validator for a list of names: no name twice (error ``duplicate``) and, unless
    ``allow_empty``, at least one (error ``empty_list`` with ``empty_message``).

    Parameters
    ----------
    allow_empty : bool, default False
        Accept an empty list.
    empty_message : str
        The message of the ``empty_list`` error.
    """

    def check(v: list[str]) -> list[str]:
        if not v and not allow_empty:
            raise PydanticCustomError("empty_list", empty_message)
        seen: set[str] = set()
        for x in v:
            if x in seen:
                raise PydanticCustomError("duplicate", "{name} is listed twice",
                                          {"name": repr(x)})
            seen.add(x)
        return v

    return AfterValidator(check)


# ----------------------------------------------------------------------------- messages
def short(v: Any, n: int = 60) -> str:
    """``repr(v)``, cut to ``n`` characters (a user's value quoted in a message).

    Parameters
    ----------
    v : object
        The value.
    n : int, default 60
        Maximum length (characters).
    """
    r = repr(v)
    return r if len(r) <= n else r[: n - 3] + "..."


def name_list(names: Sequence[str], n: int = 40) -> str:
    """The first ``n`` names, comma-separated, with the count when there are more.

    Parameters
    ----------
    names : sequence of str
        The names.
    n : int, default 40
        At most this many are listed.
    """
    return ", ".join(names[:n]) + (f", ... ({len(names)} in all)" if len(names) > n else "")


def field_path(parts: Sequence[Any]) -> str:
    """The dotted path of an error location: ``("events", 2, "factor")`` -> ``events[2].factor``
    (a dict key's own error, pydantic's ``[key]``, reads `` (key)``).

    Parameters
    ----------
    parts : sequence
        The location's parts (names and list indices).
    """
    s = ""
    for c in parts:
        if isinstance(c, int):
            s += f"[{c}]"
        elif c == "[key]":
            s += " (key)"
        else:
            s += ("." if s else "") + str(c)
    return s or "(top level)"


def strip_union_tags(loc: Sequence[Any], tags: Collection[str],
                     at: Sequence[Sequence[Any]]) -> list[Any]:
    """Drop the union-member tags pydantic inserts into an error location.

    Parameters
    ----------
    loc : sequence
        The location of a pydantic error.
    tags : collection of str
        The tags of the file's unions (``"load_scale"``, ``"uniform"``...).
    at : sequence of patterns
        Where the unions are: the location (tags already dropped) just before a tag, ``int``
        standing for any list index (``("events", int)``).

    Returns
    -------
    list
        The location as the user wrote it. At most one tag is dropped per position, so a field
        named like its union member (``{uniform: [a, b]}`` under the tag ``uniform``) stays.
    """
    out: list[Any] = []
    stripped_at = -1
    for comp in loc:
        if (isinstance(comp, str) and comp in tags and stripped_at != len(out)
                and _matches_any(out, at)):
            stripped_at = len(out)
            continue
        out.append(comp)
    return out


def _matches_any(prefix: Sequence[Any], patterns: Sequence[Sequence[Any]]) -> bool:
    return any(len(pat) == len(prefix) and all(
        (p is int and isinstance(c, int)) or p == c for p, c in zip(pat, prefix, strict=True))
        for pat in patterns)


#: pydantic error types that say "this should be a mapping".
_MAPPING_TYPES = ("model_type", "model_attributes_type", "dict_type")
#: The custom errors of this module's validators (their messages are written for the user).
_OWN_ERRORS = ("out_of_range", "empty_list", "duplicate")


def pydantic_problem(err: Mapping[str, Any], *, strip: StripHook = list,
                     passthrough: Collection[str] = ()) -> Problem:
    """(field, message) of one pydantic error (an item of ``ValidationError.errors()``).

    Parameters
    ----------
    err : mapping
        The error (``loc``, ``type``, ``msg``, ``ctx``, ``input``).
    strip : callable
        Turns ``loc`` into the user's path (drops the loader's union tags).
    passthrough : collection of str
        The loader's custom error types (``PydanticCustomError`` of its own validators): their
        message is kept as it is, as that of :func:`in_range` and :func:`unique_names`.

    Returns
    -------
    (str, str)
        The dotted field and a message: unknown fields list the allowed ones, pydantic's
        "Input should be" reads "must be", the offending value is quoted (cut to 60 characters)
        and a quoted number gets a hint.
    """
    parts = strip(tuple(err["loc"]))
    typ, ctx, inp = err["type"], err.get("ctx") or {}, err.get("input")
    if typ == "unknown_field":
        return field_path([*parts, ctx["field"]]), f"unknown field; allowed here: {ctx['allowed']}"
    if typ == "missing":
        return field_path(parts), "required field is missing"
    if typ in _MAPPING_TYPES:
        return field_path(parts), f"must be a mapping (key: value), got {short(inp)}"
    if typ in _OWN_ERRORS or typ in passthrough:
        return field_path(parts), err["msg"]
    msg = err["msg"]
    if msg.startswith("Input should be"):
        msg = "must be" + msg[len("Input should be"):]
    hint = (" (write numbers without quotes)"
            if typ in ("float_type", "int_type") and isinstance(inp, str) else "")
    return field_path(parts), f"{msg}, got {short(inp)}{hint}"


def raise_problems(error: type[InputFileError], label: str,
                   problems: Sequence[Problem]) -> NoReturn:
    """Raise one ``error`` for every problem of a file.

    The message names the file, the first field and its problem, then how many more fields
    have problems and the next three of them:
    ``sweep.yaml: seed: must be in [0, inf), got -1 (and 2 more: n_samples, plant)``.

    Parameters
    ----------
    error : type
        The loader's error class (an :class:`InputFileError`).
    label : str
        How the message names the file.
    problems : sequence of (str, str)
        At least one (field, message) pair.
    """
    problems = list(problems)
    fld, msg = problems[0]
    text = f"{label}: {fld}: {msg}"
    if len(problems) > 1:
        others = ", ".join(f for f, _ in problems[1:4]) + (", ..." if len(problems) > 4 else "")
        text += f" (and {len(problems) - 1} more: {others})"
    raise error(text, path=label, field=fld, problems=problems)


def validate_mapping(model: type[_M], data: Any, *, error: type[InputFileError], label: str,
                     what: str,
                     problems: Callable[[list[Any]], Sequence[Problem]]) -> _M:
    """Validate a file's parsed content against its model, or raise one ``error``.

    Parameters
    ----------
    model : type
        The file's pydantic model.
    data : Any
        The parsed content (an empty file, None, is the caller's to handle before).
    error : type
        The loader's error class.
    label : str
        How messages name the file.
    what : str
        What the content is (``"scenario"``), for a content that is not a mapping.
    problems : callable
        ``ValidationError.errors()`` -> (field, message) pairs (the loader's formatting, usually
        :func:`pydantic_problem` on each).
    """
    if not isinstance(data, Mapping):
        raise error(f"{label}: the {what} must be a mapping (key: value) at the top level, got a "
                    f"{type(data).__name__}", path=label)
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise_problems(error, label, problems(exc.errors()))
