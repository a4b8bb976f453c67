"""Bad input files: one clear line on stderr naming the file and the field, exit 2, no traceback.

The corpus under ``tests/bad_inputs/`` is written by ``tests/bad_inputs/make_corpus.py``;
``cases.json`` says which command reads each file and what its message must contain. The loaders
of network and model files are also fuzzed (hypothesis): no input makes them raise anything but
their documented error.
"""

from __future__ import annotations

import io
import json
import math
import zipfile
from pathlib import Path

import numpy as np
import pandapower as pp
import pandas as pd
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mvmpc.cli import main
from mvmpc.identification.model import ImpulseResponseModel, ModelFileError
from mvmpc.network import benchmark_net
from mvmpc.network.io import NetworkFileError, load_net

CORPUS = Path(__file__).resolve().parent / "bad_inputs"
CASES = json.loads((CORPUS / "cases.json").read_text(encoding="utf-8"))


def test_corpus_is_large_and_complete():
    assert len(CASES) >= 20
    for case in CASES:
        assert (CORPUS / case["file"]).is_file(), case["file"]
    kinds = {c["file"].split("/")[0] for c in CASES}
    assert kinds == {"networks", "scenarios", "models", "configs"}


def _argv(case: dict, tmp_path: Path) -> list[str]:
    path = str(CORPUS / case["file"])
    out = str(tmp_path / "out")
    cmd = case["command"]
    if cmd == "network":  # a network file is read through a scenario that names it
        scen = tmp_path / "uses_net.yaml"
        scen.write_text(f"network: {{file: {json.dumps(path)}}}\nduration_s: 5\n",
                        encoding="utf-8")
        return ["simulate", str(scen), "--out", out, "--no-progress"]
    if cmd == "net":  # a foreign net given to --net
        return ["identify", "--net", path, "--out", str(tmp_path / "m.npz")]
    if cmd == "simulate":
        return ["simulate", path, "--out", out, "--no-progress"]
    if cmd == "compare-config":  # a control configuration, applied to a good net
        net = str(CORPUS / "configs" / "net.json")
        return ["compare", "--net", net, "--config", path, "--out", out, "--quick"]
    return [cmd, "--model", path, "--out", out, "--quick"]


@pytest.mark.parametrize("case", CASES, ids=[c["file"] for c in CASES])
def test_bad_file_is_one_line_user_error(case, tmp_path, capsys):
    code = main(_argv(case, tmp_path))
    err = capsys.readouterr().err
    assert code == 2, err
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("mvmpc: error: "), err
    for fragment in case["expect"]:
        assert fragment in lines[0], (fragment, lines[0])
    assert not (tmp_path / "out" / "summary.json").exists()


def test_network_file_error_names_element_and_field():
    path = CORPUS / "networks" / "line_negative_length.json"
    with pytest.raises(NetworkFileError) as info:
        load_net(path)
    exc = info.value
    assert exc.path == str(path) and exc.field == "length_km"
    assert exc.element.startswith("line ") and "index 3" in exc.element
    assert "must be finite and > 0 (km), got -1.2" in str(exc)


def test_valid_net_round_trips(tmp_path):
    p = tmp_path / "net.json"
    pp.to_json(benchmark_net("1pm"), str(p))
    net = load_net(p)
    assert len(net.ext_grid) == 1 and len(net.sgen) == 8


def test_a_file_read_again_is_a_fresh_parse_and_a_changed_file_is_read_anew(tmp_path):
    """A file's parse is kept per process by its bytes: every read equals pandapower's own
    fresh parse of the file (tables, dtypes, index, std types), is the caller's own copy, and a
    rewritten file is read anew."""
    from pandapower.toolbox import nets_equal

    from mvmpc.network.io import read_json_net

    p = tmp_path / "net.json"
    pp.to_json(benchmark_net("7am"), str(p))
    first = read_json_net(p)
    first.load.loc[first.load.index[0], "p_mw"] = 99.0  # the caller's copy, changed in place
    first.std_types["line"].clear()
    again = read_json_net(p)
    fresh = pp.from_json(str(p))
    assert again is not first and again.load is not first.load
    assert nets_equal(again, fresh, check_only_results=False)
    for table in ("bus", "line", "load", "sgen", "trafo", "ext_grid"):
        pd.testing.assert_frame_equal(again[table], fresh[table])
    assert again.std_types == fresh.std_types
    pp.to_json(benchmark_net("1pm"), str(p))  # new bytes, same path
    assert nets_equal(read_json_net(p), pp.from_json(str(p)), check_only_results=False)
    assert not nets_equal(read_json_net(p), fresh, check_only_results=False)


@pytest.mark.parametrize("argv", [
    ["network", "--hour", "9am"],
    ["network", "--pf", "0"],
    ["network", "--tap", "40"],
    ["network", "--plot", "/nonexistent-dir/p.png"],
    ["identify", "--out", "/nonexistent-dir/m.npz"],
    ["report", "/nonexistent-dir"],
    ["bench", "plant", "--repeats", "0"],
    ["bench", "control", "--steps", "-3"],
    ["frobnicate"],
    ["simulate", "/nonexistent-dir/s.yaml", "--out", "x"],
    ["reproduce", "--model", "/nonexistent-dir/m.npz", "--out", "x"],
])
def test_other_user_errors_are_one_line(argv, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and err.startswith("mvmpc: error: "), err


@pytest.mark.parametrize(("argv", "fragments"), [
    (["identify", "--net", "simbench:1-MV-nowhere--0-sw"], ["unknown SimBench MV code",
                                                           "simbench_codes"]),
    (["identify", "--net", "simbench:1-HVMV-mixed-all-0-sw"], ["not an MV grid"]),
    (["identify", "--net", "simbench:1-LV-rural1--0-sw"], ["not an MV grid", "1-MVLV-"]),
    (["compare", "--net", "pandapower:mv_oberrhein:sub7", "--quick"], [":sub0 to :sub1"]),
    (["identify", "--net", "pandapower:no_such_net"], ["unknown pandapower net", "mv_oberrhein",
                                                      "pandapower.networks"]),
    (["identify", "--net", "pandapower:create_bus"], ["unknown pandapower net"]),
    (["identify", "--net", "pandapower:create_dickert_lv_feeders"], [
        "needs the argument(s) net, busbar_index", "pandapower.to_json"]),
    # any builder of pandapower.networks runs, and the net it builds is judged like a file
    (["identify", "--net", "pandapower:case9"], ["'gen' is not supported",
                                                 "replace_gen_by_sgen"]),
    (["compare", "--net", "pandapower:create_synthetic_voltage_control_lv_network", "--quick"],
     ["no MV bus", "25 at 0.4 kV"]),
    (["identify", "--net", "cim:grid.xml"], ["unknown network source", "simbench:CODE"]),
    (["screen", "--net", "simbench:1-MV-rural--0-sw@xW"], ["unknown study case", "lW"]),
    (["screen", "--net", "pandapower:mv_oberrhein:sub0"], ["no time series",
                                                           "simbench:CODE"]),
    (["screen", "--net", "/nonexistent-dir/net.json"], ["cannot read the network file"]),
])
def test_foreign_source_errors_are_one_line(argv, fragments, tmp_path, capsys):
    if argv[0] != "screen":
        argv = [*argv, "--out", str(tmp_path / ("m.npz" if argv[0] == "identify" else "o"))]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("mvmpc: error: "), err
    for f in fragments:
        assert f in lines[0], (f, lines[0])


def test_out_folder_that_is_a_file(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    assert main(["reproduce", "--out", str(f / "sub"), "--quick"]) == 2
    err = capsys.readouterr().err
    assert "cannot create the output folder" in err and str(f) in err


# ----------------------------------------------------------------------------- fuzzing
_JSON = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=True)
    | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner,
                                                                max_size=4),
    max_leaves=12,
)

_HC = [HealthCheck.function_scoped_fixture, HealthCheck.too_slow]
_TABLES = ("bus", "line", "load", "sgen", "ext_grid", "trafo")
_COLUMNS = ("name", "bus", "from_bus", "to_bus", "length_km", "r_ohm_per_km", "x_ohm_per_km",
            "p_mw", "q_mvar", "sn_mva", "vn_kv", "vm_pu", "hv_bus", "lv_bus", "in_service")


@pytest.fixture(scope="module")
def net_json() -> dict:
    return json.loads(pp.to_json(benchmark_net("7am")))


@settings(max_examples=60, deadline=None, suppress_health_check=_HC)
@given(content=st.one_of(
    st.binary(max_size=64),
    st.text(max_size=64),
    _JSON.map(json.dumps),
    st.fixed_dictionaries({"_module": st.just("pandapower.auxiliary"),
                           "_class": st.just("pandapowerNet"), "_object": _JSON}).map(json.dumps),
))
def test_fuzz_load_net_random_content(tmp_path, content):
    p = tmp_path / "fuzz.json"
    if isinstance(content, bytes):
        p.write_bytes(content)
    else:
        p.write_text(content, encoding="utf-8", errors="surrogatepass")
    with pytest.raises(NetworkFileError) as info:
        load_net(p)
    assert str(p) in str(info.value)


@settings(max_examples=15, deadline=None, suppress_health_check=_HC)
@given(table=st.sampled_from(_TABLES), column=st.sampled_from(_COLUMNS),
       row=st.integers(0, 3), value=_JSON, drop=st.booleans())
def test_fuzz_load_net_corrupted_benchmark(tmp_path, net_json, table, column, row, value, drop):
    """Corrupt one cell (or drop one column) of a real net: either a valid net or the error."""
    data = json.loads(json.dumps(net_json))
    frame = json.loads(data["_object"][table]["_object"])
    if column in frame["columns"]:
        j = frame["columns"].index(column)
        if drop:
            frame["columns"].pop(j)
            for r in frame["data"]:
                r.pop(j)
        elif row < len(frame["data"]):
            frame["data"][row][j] = value
    data["_object"][table]["_object"] = json.dumps(frame)
    p = tmp_path / "corrupt.json"
    p.write_text(json.dumps(data), encoding="utf-8")
    try:
        net = load_net(p)
    except NetworkFileError as exc:
        assert str(p) in str(exc)
    else:
        assert len(net.ext_grid) == 1


def _npz_bytes(arrays: dict) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


_ARRAYS = st.one_of(
    st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=8).map(np.array),
    st.tuples(st.integers(0, 3), st.integers(0, 3), st.integers(0, 3)).map(
        lambda s: np.ones(s)),
    st.tuples(st.integers(0, 3), st.integers(0, 3)).map(lambda s: np.zeros(s)),
    st.text(max_size=10).map(np.array),
    st.integers(-3, 3).map(np.array),
)
_META = st.one_of(
    _JSON.map(json.dumps),
    st.fixed_dictionaries(
        {"format": st.just("mvmpc.ImpulseResponseModel"), "format_version": st.just(1)},
        optional={k: _JSON for k in ("sampling_time_s", "output_names", "input_names",
                                     "disturbance_names", "operating_point", "network",
                                     "method", "plant_version", "mvmpc_version", "created",
                                     "info")},
    ).map(json.dumps),
)


@settings(max_examples=60, deadline=None, suppress_health_check=_HC)
@given(content=st.one_of(
    st.binary(max_size=200),
    st.builds(lambda g, gamma, meta: _npz_bytes({"g": g, "gamma": gamma,
                                                  "metadata": np.array(meta)}),
              _ARRAYS, _ARRAYS, _META),
    st.dictionaries(st.sampled_from(["g", "gamma", "metadata", "x"]), _ARRAYS,
                    max_size=3).map(_npz_bytes),
    st.binary(min_size=1, max_size=50).map(lambda b: _zip_with(b)),
))
def test_fuzz_model_load(tmp_path, content):
    p = tmp_path / "fuzz.npz"
    p.write_bytes(content)
    try:
        model = ImpulseResponseModel.load(p)
    except ModelFileError as exc:
        assert str(p) in str(exc)
    else:  # only a consistent model loads
        assert model.M >= 1 and math.isfinite(model.sampling_time_s)
        assert model.sampling_time_s > 0 and np.all(np.isfinite(model.g))


def _zip_with(payload: bytes) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        zf.writestr("g.npy", payload)
        zf.writestr("gamma.npy", payload[::-1])
        zf.writestr("metadata.npy", payload)
    return buf.getvalue()
