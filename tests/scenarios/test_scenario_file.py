"""Scenario files: a corpus of bad files, the examples, network files and fuzzing of the loader."""

from __future__ import annotations

import hashlib
import re
import textwrap
import typing
from pathlib import Path

import pandapower as pp
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mvmpc.network import HOURS, benchmark_net
from mvmpc.plant.events import DGReference, LoadScale, TapCommand
from mvmpc.scenarios.experiments import EXPERIMENT1_DURATION_S, experiment1_events
from mvmpc.scenarios.scenario_file import (
    EVENT_TYPES,
    HourName,
    Scenario,
    ScenarioError,
    load_scenario,
    scenario_from_mapping,
)

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = ROOT / "examples"


def test_a_scenario_s_hours_are_the_benchmark_s():
    """The scenario schema spells the hours out for type checkers; they must stay the
    benchmark's, in its order."""
    assert typing.get_args(HourName) == HOURS

GOOD = """\
hour: 7am
duration_s: 60
events:
  - {t: 5, type: load_scale, load: N08, factor: 1.5}
"""


def _write(tmp_path: Path, text: str, name: str = "scenario.yaml") -> Path:
    p = tmp_path / name
    p.write_text(textwrap.dedent(text), encoding="utf-8")
    return p


# (id, file content, field named in the message, a fragment stating what is allowed)
BAD = [
    ("missing-duration", "hour: 7am\n", "duration_s", "required"),
    ("unknown-top-field", GOOD + "durashun_s: 3\n", "durashun_s", "allowed here: description"),
    ("unknown-hour", "hour: 8am\nduration_s: 10\n", "hour", "'1am', '7am', '1pm' or '7pm'"),
    ("hour-missing-benchmark", "duration_s: 10\n", "hour", "1am, 7am, 1pm, 7pm"),
    ("duration-zero", "hour: 7am\nduration_s: 0\n", "duration_s", "(0, inf)"),
    ("duration-text", "hour: 7am\nduration_s: ten\n", "duration_s", "valid number"),
    ("duration-quoted", "hour: 7am\nduration_s: '10'\n", "duration_s", "without quotes"),
    ("sample-too-long", "hour: 7am\nduration_s: 10\nsample_s: 2\n", "sample_s", "(0, 1]"),
    ("step-zero", "hour: 7am\nduration_s: 10\nplant: {step_s: 0}\n", "plant.step_s", "(0, 0.5]"),
    ("plant-not-mapping", "hour: 7am\nduration_s: 10\nplant: [1, 2]\n", "plant", "mapping"),
    ("dg-model-unknown", "hour: 7am\nduration_s: 10\nplant: {dg_models: {DG1: sync7}}\n",
     "plant.dg_models.DG1", "'sync5', 'sync2' or 'inverter'"),
    ("dg-model-unknown-dg", "hour: 7am\nduration_s: 10\nplant: {dg_models: {DG9: sync2}}\n",
     "plant.dg_models.DG9", "DG1, DG2"),
    ("zip-shares", "hour: 7am\nduration_s: 10\nplant: {load_model: {z_p: 0.8, i_p: 0.5}}\n",
     "plant.load_model", "z_p + i_p must be <= 1"),
    ("zip-negative", "hour: 7am\nduration_s: 10\nplant: {load_model: {z_q: -0.1}}\n",
     "plant.load_model.z_q", "[0, 1]"),
    ("exp-missing-nq", "hour: 7am\nduration_s: 10\nplant: {load_model: {exponential: {n_p: 1}}}\n",
     "plant.load_model.exponential.n_q", "required"),
    ("load-model-mixed", "hour: 7am\nduration_s: 10\n"
     "plant: {load_model: {exponential: {n_p: 1, n_q: 2}, z_p: 1}}\n",
     "plant.load_model.z_p", "allowed here: exponential"),
    ("negative-factor", GOOD.replace("factor: 1.5", "factor: -1"), "events[0].factor", "[0, inf)"),
    ("event-after-end", GOOD.replace("t: 5", "t: 61"), "events[0].t", "[0, 60]"),
    ("event-before-start", GOOD.replace("t: 5", "t: -1"), "events[0].t", "[0, inf)"),
    ("unknown-event-type", GOOD + "  - {t: 6, type: explode, load: N08}\n", "events[1].type",
     "load_scale, load_set"),
    ("event-without-type", GOOD + "  - {t: 6, load: N08}\n", "events[1].type", "dg_reference"),
    ("event-unknown-field", GOOD + "  - {t: 6, type: dg_trip, dg: DG1, when: now}\n",
     "events[1].when", "allowed here: t, type, dg"),
    ("event-missing-field", GOOD + "  - {t: 6, type: dg_power, dg: DG1}\n", "events[1].p_mw",
     "required"),
    ("unknown-load", GOOD.replace("load: N08", "load: N99"), "events[0].load", "N03, N04"),
    ("unknown-dg", GOOD + "  - {t: 6, type: dg_trip, dg: DG0}\n", "events[1].dg", "DG1, DG2"),
    ("pf-zero", GOOD + "  - {t: 6, type: dg_reference, dg: DG5, pf: 0}\n", "events[1].pf",
     "(0, 1]"),
    ("pf-above-one", "hour: 7am\nduration_s: 10\ninitial: {pf: {DG5: 1.1}}\n", "initial.pf.DG5",
     "(0, 1]"),
    ("pf-unknown-dg", "hour: 7am\nduration_s: 10\ninitial: {pf: {DG42: 0.9}}\n",
     "initial.pf.DG42", "DG1, DG2"),
    ("reference-both", GOOD + "  - {t: 6, type: dg_reference, dg: DG5, pf: 0.9, q_mvar: -1}\n",
     "events[1].pf", "exactly one of pf"),
    ("reference-none", GOOD + "  - {t: 6, type: dg_reference, dg: DG5}\n", "events[1].pf",
     "exactly one of pf"),
    ("tap-out-of-range", "hour: 7am\nduration_s: 10\ninitial: {tap: 7}\n", "initial.tap",
     "[-6, 6]"),
    ("tap-not-integer", "hour: 7am\nduration_s: 10\ninitial: {tap: 1.5}\n", "initial.tap",
     "valid integer"),
    ("tap-step-zero", GOOD + "  - {t: 6, type: tap, step: 0}\n", "events[1].step", "non-zero"),
    ("load-set-negative", GOOD + "  - {t: 6, type: load_set, load: N08, p_mw: -1, q_mvar: 0}\n",
     "events[1].p_mw", "[0, inf) MW"),
    ("nan-value", GOOD + "  - {t: 6, type: load_set, load: N08, p_mw: 1, q_mvar: .nan}\n",
     "events[1].q_mvar", "finite"),
    ("events-not-list", "hour: 7am\nduration_s: 10\nevents: {t: 1}\n", "events", "valid list"),
    ("event-not-mapping", "hour: 7am\nduration_s: 10\nevents: [load_scale]\n", "events[0]",
     "mapping"),
    ("unknown-bus", "hour: 7am\nduration_s: 10\nrecord_buses: [N02, N99]\n", "record_buses[1]",
     "N01, N02"),
    ("bus-twice", "hour: 7am\nduration_s: 10\nrecord_buses: [N02, N02]\n", "record_buses[1]",
     "listed twice"),
    ("network-unknown-kind", "network: meshed\nhour: 7am\nduration_s: 10\n", "network",
     "'benchmark' or a mapping"),
    ("network-file-missing", "network: {file: nowhere.json}\nduration_s: 10\n", "network.file",
     "no such file"),
    ("network-file-unknown-field", "network: {path: x.json}\nduration_s: 10\n", "network.path",
     "allowed here: file, oltc"),
    ("hour-with-file", "network: {file: x.json}\nhour: 7am\nduration_s: 10\n", "hour",
     "only meaningful for network: benchmark"),
    ("bool-for-number", "hour: 7am\nduration_s: yes\n", "duration_s", "valid number"),
]


@pytest.mark.parametrize(("text", "fld", "fragment"), [b[1:] for b in BAD],
                         ids=[b[0] for b in BAD])
def test_bad_scenario_names_file_and_field(tmp_path, text, fld, fragment):
    path = _write(tmp_path, text)
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    msg = str(info.value)
    assert msg.startswith(f"{path}: {fld}: "), msg
    assert fragment in msg, msg
    assert info.value.field == fld
    assert info.value.path == str(path)
    assert "\n" not in msg


def test_corpus_is_large_enough():
    assert len(BAD) >= 12


@pytest.mark.parametrize(
    ("content", "fragment"),
    [
        (b"hour: [7am\n", "malformed YAML at line 2"),
        (b"hour: 7am\n  duration_s: 10\n", "malformed YAML at line 2"),
        (b"hour: 7am\nhour: 1pm\nduration_s: 10\n", "duplicate key 'hour'"),
        (b"- hour: 7am\n", "must be a mapping (key: value) at the top level, got a list"),
        (b"just text\n", "must be a mapping (key: value) at the top level, got a str"),
        (b"", "the file is empty"),
        (b"hour: \xff\xfe\n", "not UTF-8"),
    ],
    ids=["unclosed", "indent", "duplicate", "list", "scalar", "empty", "binary"],
)
def test_file_level_errors_name_the_file(tmp_path, content, fragment):
    path = tmp_path / "broken.yaml"
    path.write_bytes(content)
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert str(info.value).startswith(f"{path}: ")
    assert fragment in str(info.value)


def test_unreadable_file(tmp_path):
    with pytest.raises(ScenarioError, match=r"missing\.yaml: cannot read the scenario file"):
        load_scenario(tmp_path / "missing.yaml")
    with pytest.raises(ScenarioError, match="cannot read the scenario file"):
        load_scenario(tmp_path)  # a folder


def test_several_problems_are_all_collected(tmp_path):
    path = _write(tmp_path, "hour: 7am\nduration_s: 10\nsample_s: 3\nplant: {step_s: -1}\n")
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    fields = [f for f, _ in info.value.problems]
    assert fields == ["sample_s", "plant.step_s"]
    assert "(and 1 more: plant.step_s)" in str(info.value)


def test_good_file_defaults_and_events(tmp_path):
    path = _write(tmp_path, GOOD + "  - {t: 1.0e+1, type: dg_reference, dg: DG5, pf: 0.9}\n"
                                   "  - {t: 2e1, type: tap, step: 1}\n")
    sc = load_scenario(path)
    assert isinstance(sc, Scenario)
    assert sc.sha256 == hashlib.sha256(path.read_bytes()).hexdigest()
    assert sc.path == path.resolve()
    c = sc.content()
    assert c["sample_s"] == 1.0 and c["network"] == "benchmark"
    assert c["plant"]["step_s"] == 0.02 and c["plant"]["tap_operating_time_s"] == 5.0
    assert c["plant"]["load_model"] == {"z_p": 0.0, "i_p": 1.0, "z_q": 1.0, "i_q": 0.0}
    assert sc.plant_events() == [
        LoadScale(5.0, "N08", 1.5), DGReference(10.0, "DG5", pf=0.9), TapCommand(20.0, 1),
    ]


def test_build_plant_applies_initial_point_and_options(tmp_path):
    path = _write(tmp_path, """\
        hour: 1pm
        duration_s: 10
        plant:
          step_s: 0.05
          load_model: {exponential: {n_p: 1, n_q: 2}}
          dg_models: {DG1: inverter}
          tap_operating_time_s: 2
          rest_tol: 0
        initial: {tap: -1, pf: {DG4: 0.95, DG6: 1}}
        """)
    sc = load_scenario(path)
    net = sc.build_net()
    assert int(net.trafo.loc[net.trafo.name == "TR AT/MT", "tap_pos"].iloc[0]) == -1
    plant = sc.build_plant()
    assert plant.tap_pos == -1
    refs = plant.references()
    assert refs["DG4"]["pf_ref"] == pytest.approx(0.95)
    assert refs["DG6"]["pf_ref"] == pytest.approx(1.0)
    assert "q_ref_mvar" in refs["DG5"]
    cfg = plant.config
    assert cfg.step_s == 0.05 and cfg.tap_operating_time_s == 2.0 and cfg.rest_tol == 0.0
    assert cfg.dg_models == {"DG1": "inverter"}
    assert (cfg.load_model.n_p, cfg.load_model.n_q, cfg.load_model.i_p) == (1.0, 2.0, 0.0)


def test_network_file_relative_to_scenario(tmp_path):
    net = benchmark_net("1am")
    net.sgen.loc[net.sgen.name == "DG8", "name"] = "PV-east"
    (tmp_path / "nets").mkdir()
    pp.to_json(net, str(tmp_path / "nets" / "mine.json"))
    sub = tmp_path / "runs"
    sub.mkdir()
    text = """\
        network: {file: ../nets/mine.json}
        duration_s: 5
        initial: {pf: {PV-east: 0.9}, tap: 0}
        events: [{t: 1, type: dg_power, dg: PV-east, p_mw: 1.0}]
        """
    sc = load_scenario(_write(sub, text))
    assert sc.oltc == "TR AT/MT"
    assert sc.build_plant().references()["PV-east"]["pf_ref"] == pytest.approx(0.9)
    bad = _write(sub, text.replace("dg: PV-east", "dg: DG8"), "bad.yaml")
    with pytest.raises(ScenarioError, match=r"bad\.yaml: events\[0\]\.dg: unknown DG 'DG8'"):
        load_scenario(bad)
    garbage = tmp_path / "nets" / "garbage.json"
    garbage.write_text("{not json", encoding="utf-8")
    bad2 = _write(sub, text.replace("mine.json", "garbage.json"), "bad2.yaml")
    with pytest.raises(ScenarioError, match=r"bad2\.yaml: network\.file: cannot read"):
        load_scenario(bad2)
    bad3 = _write(sub, text.replace("file: ../nets/mine.json", "file: ../nets/mine.json, "
                                    "oltc: TR9"), "bad3.yaml")
    with pytest.raises(ScenarioError, match=r"bad3\.yaml: network\.oltc: transformer 'TR9'"):
        load_scenario(bad3)


def test_examples_load():
    exp1 = load_scenario(EXAMPLES / "experiment1_7am_open_loop.yaml")
    assert exp1.spec.hour == "7am"
    assert exp1.duration_s == EXPERIMENT1_DURATION_S
    assert exp1.plant_events() == experiment1_events()
    assert set(exp1.spec.initial.pf) == {"DG4", "DG5", "DG6", "DG7", "DG8"}
    minimal = load_scenario(EXAMPLES / "minimal.yaml")
    assert minimal.duration_s <= 60


def test_docs_complete_example_loads_and_uses_every_event_type(tmp_path):
    text = (ROOT / "docs" / "scenarios.md").read_text(encoding="utf-8")
    block = re.search(r"## A complete example\n\n```yaml\n(.*?)```", text, re.S)
    assert block is not None
    sc = load_scenario(_write(tmp_path, block.group(1)))
    assert {e.type for e in sc.spec.events} == set(EVENT_TYPES)
    for t in EVENT_TYPES:
        assert f"| `{t}` |" in text  # every event type documented


# ----------------------------------------------------------------------------- fuzzing
_KEYS = [
    "description", "network", "hour", "duration_s", "sample_s", "record_buses", "plant",
    "initial", "events", "step_s", "load_model", "dg_models", "tap_operating_time_s", "rest_tol",
    "tap", "pf",
    "t", "type", "load", "dg", "factor", "p_mw", "q_mvar", "step", "file", "oltc", "exponential",
    "n_p", "n_q", "z_p", "i_p", "bogus",
]
_WORDS = ["benchmark", "7am", "1am", "N08", "N32.2", "DG5", "sync5", "inverter", *EVENT_TYPES]
_scalars = (
    st.none() | st.booleans() | st.integers(-20, 2000)
    | st.floats(allow_nan=True, allow_infinity=True) | st.sampled_from(_WORDS)
    | st.text(st.characters(codec="utf-8"), max_size=8)
)
_values = st.recursive(
    _scalars,
    lambda inner: st.lists(inner, max_size=4)
    | st.dictionaries(st.sampled_from(_KEYS) | st.sampled_from(_WORDS), inner, max_size=5),
    max_leaves=16,
)
_BASE = yaml.safe_load(GOOD)


def _mutated() -> st.SearchStrategy[dict]:
    """A valid scenario with one or two fields replaced, removed or added."""

    @st.composite
    def build(draw: st.DrawFn) -> dict:
        data = {**_BASE, "events": [dict(e) for e in _BASE["events"]],
                "plant": {"step_s": 0.02}, "initial": {"pf": {"DG5": 1.0}}}
        parts = {"top": data, "event": data["events"][0], "plant": data["plant"],
                 "initial": data["initial"]}
        for _ in range(draw(st.integers(1, 2))):
            target = parts[draw(st.sampled_from(sorted(parts)))]
            key = draw(st.sampled_from(_KEYS))
            if draw(st.booleans()) and key in target:
                del target[key]
            else:
                target[key] = draw(_values)
        return data

    return build()


@pytest.fixture(scope="module")
def fuzz_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("fuzz")


def _only_scenario_errors(path: Path) -> None:
    try:
        sc = load_scenario(path)
    except ScenarioError as exc:
        assert str(exc).startswith(str(path))
    else:
        assert isinstance(sc, Scenario)
        sc.plant_events()
        sc.content()


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.dictionaries(st.sampled_from(_KEYS), _values, max_size=8) | _mutated())
def test_fuzz_mappings_raise_only_scenario_errors(fuzz_dir, data):
    path = fuzz_dir / "fuzz.yaml"
    path.write_text(yaml.safe_dump(data, allow_unicode=True), encoding="utf-8")
    _only_scenario_errors(path)


@settings(max_examples=40, deadline=None)
@given(text=st.text(max_size=80) | st.binary(max_size=40))
def test_fuzz_raw_text_raises_only_scenario_errors(fuzz_dir, text):
    path = fuzz_dir / "raw.yaml"
    path.write_bytes(text.encode("utf-8", "surrogatepass") if isinstance(text, str) else text)
    _only_scenario_errors(path)


def test_scenario_from_mapping_without_file():
    sc = scenario_from_mapping(yaml.safe_load(GOOD))
    assert sc.path is None and sc.sha256 is None
    with pytest.raises(ScenarioError, match=r"^<scenario>: duration_s:"):
        scenario_from_mapping({"hour": "7am"})
