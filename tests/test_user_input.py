"""The validation helpers every user-file loader shares (:mod:`mvmpc.user_input`).

The expected messages are written out by hand from the rules (interval notation, dotted paths);
the loaders' own messages are checked by the bad-input corpora.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

import pytest
from hypothesis import given
from hypothesis import strategies as st
from pydantic import Field, ValidationError

from mvmpc.network.user_config import ConfigError
from mvmpc.scenarios.scenario_file import ScenarioError
from mvmpc.studies.sweep_spec import SweepSpecError
from mvmpc.user_input import (
    InputFileError,
    StrictModel,
    field_path,
    in_range,
    name_list,
    pydantic_problem,
    raise_problems,
    strip_union_tags,
    unique_names,
    validate_mapping,
)
from mvmpc.yaml_files import read_yaml_file


class _A(StrictModel):
    type: Literal["a"]
    x: Annotated[float, in_range(0.0, 1.0, lo_open=True, what="s")]


class _B(StrictModel):
    type: Literal["b"]
    uniform: list[float]


class _File(StrictModel):
    t: Annotated[float, in_range(None, 0.0)] = 0.0
    n: Annotated[int, in_range(1, 10, hi_open=True)] = 1
    names: Annotated[list[str], unique_names()] = Field(default_factory=lambda: ["x"])
    maybe: Annotated[list[str], unique_names(allow_empty=True)] = Field(default_factory=list)
    events: list[Annotated[_A | _B, Field(discriminator="type")]] = Field(default_factory=list)


_UNIONS = (("events", int),)


class _MyError(InputFileError):
    pass


def problems(data: dict) -> list[tuple[str, str]]:
    with pytest.raises(ValidationError) as info:
        _File.model_validate(data)
    strip = lambda loc: strip_union_tags(loc, {"a", "b"}, _UNIONS)  # noqa: E731
    return [pydantic_problem(e, strip=strip) for e in info.value.errors()]


@pytest.mark.parametrize(("data", "expected"), [
    ({"events": [{"type": "a", "x": 0.0}]}, ("events[0].x", "must be in (0, 1] s, got 0.0")),
    ({"events": [{"type": "a", "x": 1.5}]}, ("events[0].x", "must be in (0, 1] s, got 1.5")),
    ({"t": 2.5}, ("t", "must be in (-inf, 0], got 2.5")),
    ({"n": 10}, ("n", "must be in [1, 10), got 10")),
])
def test_range_error_names_the_interval(data, expected):
    assert problems(data) == [expected]


@given(st.floats(-5, 5), st.floats(-5, 5), st.floats(-5, 5), st.booleans(), st.booleans())
def test_range_accepts_exactly_the_interval(v, lo, hi, lo_open, hi_open):
    validator = in_range(lo, hi, lo_open=lo_open, hi_open=hi_open).func
    inside = (v > lo if lo_open else v >= lo) and (v < hi if hi_open else v <= hi)
    try:
        validator(v)
        accepted = True
    except ValueError:
        accepted = False
    assert accepted == inside


def test_unknown_key_lists_the_allowed_fields():
    assert problems({"events": [{}, {"type": "b", "uniform": [1.0], "bogus": 1}]}) == [
        ("events[0]", "Unable to extract tag using discriminator 'type', got {}"),
        ("events[1].bogus", "unknown field; allowed here: type, uniform"),
    ]
    assert problems({"tt": 1}) == [
        ("tt", "unknown field; allowed here: t, n, names, maybe, events")]


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_nan_and_infinity_refused(bad):
    [(fld, msg)] = problems({"t": bad})
    assert fld == "t" and msg.startswith("must be a finite number, got ")


def test_strict_types_and_the_quoted_number_hint():
    assert problems({"n": "3"}) == [
        ("n", "must be a valid integer, got '3' (write numbers without quotes)")]
    assert problems({"n": 2.0}) == [("n", "must be a valid integer, got 2.0")]


def test_name_lists():
    assert problems({"names": []}) == [("names", "must name at least one element")]
    assert problems({"names": ["a", "b", "a"]}) == [("names", "'a' is listed twice")]
    assert _File.model_validate({"maybe": []}).maybe == []
    assert problems({"maybe": ["q", "q"]}) == [("maybe", "'q' is listed twice")]


def test_union_tags_are_stripped_once_per_position():
    # the tag "b" goes, the field "uniform" of member b stays, the list index follows
    assert problems({"events": [{"type": "b", "uniform": [1.0, None]}]}) == [
        ("events[0].uniform[1]", "must be a valid number, got None")]
    assert strip_union_tags(("events", 0, "a", "x"), {"a"}, _UNIONS) == ["events", 0, "x"]
    assert strip_union_tags(("events", 0, "a", "a"), {"a"}, _UNIONS) == ["events", 0, "a"]
    # not where a union is: kept
    assert strip_union_tags(("other", "a"), {"a"}, _UNIONS) == ["other", "a"]
    assert strip_union_tags(("events", "a"), {"a"}, _UNIONS) == ["events", "a"]


def test_field_path():
    assert field_path(["runs", 0, "events", 2, "t"]) == "runs[0].events[2].t"
    assert field_path(["pf", "[key]"]) == "pf (key)"
    assert field_path([]) == "(top level)"


def test_name_list_is_cut():
    assert name_list(["a", "b"]) == "a, b"
    assert name_list([f"n{i}" for i in range(5)], n=2) == "n0, n1, ... (5 in all)"


def test_raise_problems_names_the_file_and_the_fields():
    probs = [(f"f{i}", f"bad {i}") for i in range(6)]
    with pytest.raises(_MyError) as info:
        raise_problems(_MyError, "my.yaml", probs)
    exc = info.value
    assert str(exc) == "my.yaml: f0: bad 0 (and 5 more: f1, f2, f3, ...)"
    assert (exc.path, exc.field, exc.problems) == ("my.yaml", "f0", probs)
    with pytest.raises(_MyError, match=r"^x: a: b$"):
        raise_problems(_MyError, "x", [("a", "b")])


def test_every_loader_error_is_an_input_file_error(tmp_path):
    for cls in (ScenarioError, ConfigError, SweepSpecError):
        assert issubclass(cls, InputFileError) and issubclass(cls, ValueError)
    missing = tmp_path / "nope.yaml"
    with pytest.raises(SweepSpecError) as info:
        read_yaml_file(missing, "sweep file", SweepSpecError.for_file)
    assert info.value.path == str(missing) and info.value.field is None
    assert str(info.value).startswith(f"{missing}: cannot read the sweep file")


def test_validate_mapping():
    ok = validate_mapping(_File, {"n": 3}, error=_MyError, label="f.yaml", what="file",
                          problems=lambda errs: [pydantic_problem(e) for e in errs])
    assert ok.n == 3 and ok.names == ["x"]
    with pytest.raises(_MyError, match=r"^f.yaml: the file must be a mapping \(key: value\) at "
                                       r"the top level, got a list$"):
        validate_mapping(_File, [1], error=_MyError, label="f.yaml", what="file",
                         problems=lambda errs: [])
    # fields in the model's order: t before n
    with pytest.raises(_MyError, match=r"^f.yaml: t: must be in \(-inf, 0\], got 1.0 \(and 1 "
                                       r"more: n\)$"):
        validate_mapping(_File, {"n": 0, "t": 1.0}, error=_MyError, label="f.yaml", what="file",
                         problems=lambda errs: [pydantic_problem(e) for e in errs])
