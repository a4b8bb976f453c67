"""Write the corpus of bad input files used by ``tests/test_bad_inputs.py``.

Run ``python tests/bad_inputs/make_corpus.py`` from the repository root to regenerate it. Network
files are the benchmark net saved with :func:`pandapower.to_json` and corrupted; model files are a
small valid :class:`~mvmpc.identification.model.ImpulseResponseModel` (M = 12, the benchmark's
channel names) saved and corrupted; scenario files are written directly; control configuration
files (``configs/``, ``mvmpc compare --net configs/net.json --config FILE``) are written directly,
with ``configs/net.json`` the IEEE 33-bus example net of ``examples/make_nets.py``. ``cases.json``
lists, for each file, the command that reads it and the fragments its error message must contain
(the file name and the field).
"""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path

import numpy as np
import pandapower as pp

from mvmpc.identification.model import FILE_FORMAT, FILE_FORMAT_VERSION, ImpulseResponseModel
from mvmpc.identification.run import network_label
from mvmpc.network import benchmark_net, control_setup

HERE = Path(__file__).resolve().parent
CASES: list[dict] = []


def _case(rel: str, command: str, *fragments: str) -> None:
    CASES.append({"file": rel, "command": command, "expect": list(fragments)})


# ------------------------------------------------------------------------------------ networks
def _networks(out: Path) -> None:
    out.mkdir(exist_ok=True)

    def save(name: str, edit, *fragments: str) -> None:
        net = benchmark_net("7am")
        edit(net)
        pp.to_json(net, str(out / name))
        _case(f"networks/{name}", "network", name, *fragments)

    def setv(table: str, idx: int, col: str, value) -> callable:
        def edit(net):
            net[table][col] = net[table][col].astype(object)
            net[table].at[idx, col] = value
        return edit

    save("line_negative_length.json", setv("line", 3, "length_km", -1.2), "line", "length_km")
    save("line_zero_length.json", setv("line", 0, "length_km", 0.0), "line", "length_km")
    save("line_negative_r.json", setv("line", 5, "r_ohm_per_km", -0.2), "r_ohm_per_km")
    save("line_negative_x.json", setv("line", 7, "x_ohm_per_km", -0.1), "x_ohm_per_km")
    save("line_length_text.json", setv("line", 2, "length_km", "long"), "length_km")
    save("sgen_sn_mva_nan.json", setv("sgen", 2, "sn_mva", float("nan")), "sgen", "sn_mva")
    save("sgen_sn_mva_missing.json", lambda n: n.sgen.drop(columns="sn_mva", inplace=True),
         "sgen", "sn_mva")
    save("sgen_unknown_bus.json", setv("sgen", 1, "bus", 999), "sgen", "bus", "unknown bus")
    save("load_unknown_bus.json", setv("load", 4, "bus", 777), "load", "bus", "unknown bus")

    def switch_closed_nan(net):
        line = net.line.index[4]
        pp.create_switch(net, int(net.line.at[line, "from_bus"]), line, et="l", closed=True,
                         name="S5")
        setv("switch", net.switch.index[0], "closed", float("nan"))(net)

    save("switch_closed_nan.json", switch_closed_nan, "switch 'S5'", "closed",
         "must be true or false")

    def switch(et: str, element: int):
        def edit(net):
            pp.create_switch(net, int(net.line.from_bus.iloc[4]), int(net.line.index[4]),
                             et="l", closed=True, name="S5")
            net.switch["element"] = element
            net.switch["et"] = et
        return edit

    save("switch_unknown_line.json", switch("l", 99), "switch 'S5'", "element",
         "no line with index 99")
    save("switch_bad_kind.json", switch("x", 4), "switch 'S5'", "et", "got 'x'")
    save("load_p_nan.json", setv("load", 0, "p_mw", float("nan")), "load", "p_mw")
    save("bus_duplicate_name.json", setv("bus", 5, "name", "N03"), "bus", "name", "duplicate")
    save("bus_missing_name.json", setv("bus", 6, "name", None), "bus", "name")

    def two_ext_grids_one_bus(net):
        pp.create_ext_grid(net, int(net.ext_grid.bus.iloc[0]), vm_pu=1.0, name="second")

    save("two_ext_grids_one_bus.json", two_ext_grids_one_bus, "ext_grid", "at one bus")
    save("no_ext_grid.json", lambda n: n.ext_grid.drop(index=n.ext_grid.index, inplace=True),
         "ext_grid", "at least one")

    good = pp.to_json(benchmark_net("7am"))
    (out / "truncated.json").write_text(good[: len(good) // 2], encoding="utf-8")
    _case("networks/truncated.json", "network", "truncated.json", "malformed JSON")
    (out / "not_a_net.json").write_text(json.dumps({"bus": [1, 2], "line": []}), encoding="utf-8")
    _case("networks/not_a_net.json", "network", "not_a_net.json", "not a pandapower net")
    (out / "list.json").write_text("[1, 2, 3]\n", encoding="utf-8")
    _case("networks/list.json", "network", "list.json", "not a pandapower net")


# ------------------------------------------------------------------------------------ scenarios
SCENARIOS = {
    "malformed.yaml": ("hour: 7am\nduration_s: [10\n", "malformed YAML"),
    "unknown_field.yaml": ("hour: 7am\nduration_s: 10\nspeed: fast\n", "speed"),
    "duration_text.yaml": ("hour: 7am\nduration_s: ten\n", "duration_s"),
    "duration_negative.yaml": ("hour: 7am\nduration_s: -5\n", "duration_s"),
    "unknown_hour.yaml": ("hour: 9am\nduration_s: 10\n", "hour"),
    "pf_out_of_range.yaml": ("hour: 7am\nduration_s: 10\ninitial: {pf: {DG5: 1.5}}\n",
                             "initial.pf.DG5"),
    "unknown_dg.yaml": ("hour: 7am\nduration_s: 10\ninitial: {pf: {DG9: 0.9}}\n",
                        "initial.pf.DG9"),
    "unknown_load.yaml": (
        "hour: 7am\nduration_s: 10\nevents:\n  - {t: 1, type: load_scale, load: N99, factor: 2}\n",
        "events[0].load",
    ),
    "unknown_event_type.yaml": (
        "hour: 7am\nduration_s: 10\nevents:\n  - {t: 1, type: earthquake}\n", "events[0]",
    ),
    "tap_out_of_range.yaml": ("hour: 7am\nduration_s: 10\ninitial: {tap: 9}\n", "initial.tap"),
    "unknown_bus.yaml": ("hour: 7am\nduration_s: 10\nrecord_buses: [N02, N77]\n",
                         "record_buses[1]"),
    "missing_network_file.yaml": ("network: {file: nowhere.json}\nduration_s: 10\n",
                                  "network.file"),
    "bad_network_file.yaml": (
        "network: {file: ../networks/line_negative_length.json}\nduration_s: 10\n",
        "network.file", "line_negative_length.json", "length_km",
    ),
}


def _scenarios(out: Path) -> None:
    out.mkdir(exist_ok=True)
    for name, (text, *fragments) in SCENARIOS.items():
        (out / name).write_text(text, encoding="utf-8")
        _case(f"scenarios/{name}", "simulate", name, *fragments)


# ------------------------------------------------------------------------------------ configs
_RUN = "runs:\n  - name: r1\n    duration_s: 800\n    events:\n      - {{{event}}}\n"
CONFIGS = {
    "malformed.yaml": ("band_pu: [0.95\n", "malformed YAML"),
    "not_a_mapping.yaml": ("- band_pu\n- 0.95\n", "mapping"),
    "duplicate_key.yaml": ("pf_min: 0.8\npf_min: 0.7\n", "duplicate key"),
    "unknown_field.yaml": ("bandwidth: 0.1\n", "bandwidth", "allowed here"),
    "unknown_nested_field.yaml": ("horizons: {N: 10}\n", "horizons.N"),
    "band_text.yaml": ("band_pu: [low, 1.05]\n", "band_pu[0]"),
    "band_nan.yaml": ("band_pu: [.nan, 1.05]\n", "band_pu[0]"),
    "band_reversed.yaml": ("band_pu: [1.05, 0.95]\n", "band_pu"),
    "band_three.yaml": ("band_pu: [0.9, 1.0, 1.1]\n", "band_pu", "two voltages"),
    "pf_out_of_range.yaml": ("pf_min: 1.5\n", "pf_min"),
    "pf_reversed.yaml": ("pf_min: 0.95\npf_max: 0.9\n", "pf_min"),
    "horizons.yaml": ("horizons: {prediction_horizon: 100}\n", "horizons",
                      "impulse_response_length"),
    "sampling_zero.yaml": ("horizons: {sampling_time_s: 0}\n", "horizons.sampling_time_s"),
    "unknown_dg.yaml": ("manipulated_dgs: [DG14, DG99]\n", "manipulated_dgs[1]", "DG99"),
    "empty_dgs.yaml": ("manipulated_dgs: []\n", "manipulated_dgs", "at least one"),
    "duplicate_dg.yaml": ("manipulated_dgs: [DG14, DG14]\n", "manipulated_dgs", "twice"),
    "dg_both.yaml": ("manipulated_dgs: [DG14]\nmeasured_disturbance_dgs: [DG14]\n",
                     "measured_disturbance_dgs[0]", "also manipulated"),
    "unknown_bus.yaml": ("controlled_buses: [B18, B77]\n", "controlled_buses[1]", "B77"),
    "empty_buses.yaml": ("controlled_buses: []\n", "controlled_buses"),
    "slack_bus.yaml": ("controlled_buses: [B1, B18]\n", "controlled_buses[0]", "slack"),
    "oltc_unknown.yaml": ("oltc: TR9\n", "oltc", "TR9"),
    "other_dgs_unknown.yaml": ("other_dgs: droop\n", "other_dgs", "cosphi_p"),
    "rating_pf_zero.yaml": ("dg_rating: {power_factor: 0}\n", "dg_rating.power_factor"),
    "scale_negative.yaml": ("operating_point: {loads: -1}\n", "operating_point.loads"),
    "scale_text.yaml": ("operating_point: {dgs: double}\n", "operating_point.dgs"),
    "runs_not_list.yaml": ("runs: everything\n", "runs"),
    "runs_empty.yaml": ("runs: []\n", "runs", "at least one"),
    "runs_unknown_load.yaml": (_RUN.format(event="t: 10, type: load_scale, load: L99, "
                                                 "factor: 2"), "runs[0].events[0].load", "L99"),
    "runs_unknown_dg.yaml": (_RUN.format(event="t: 10, type: dg_power, dg: DG99, p_mw: 1"),
                             "runs[0].events[0].dg", "DG99"),
    "runs_event_type.yaml": (_RUN.format(event="t: 10, type: earthquake"),
                             "runs[0].events[0]", "event type"),
    "runs_event_late.yaml": (_RUN.format(event="t: 900, type: dg_trip, dg: DG18"),
                             "runs[0].events[0].t"),
    "runs_tap_no_oltc.yaml": (_RUN.format(event="t: 10, type: tap, step: 1"),
                              "runs[0].events[0].step", "no OLTC"),
    "runs_bad_name.yaml": ("runs:\n  - {name: a/b, duration_s: 10}\n", "runs[0].name"),
    "runs_duration.yaml": ("runs:\n  - {name: r, duration_s: -3}\n", "runs[0].duration_s"),
}


def _configs(out: Path) -> None:
    import sys

    out.mkdir(exist_ok=True)
    sys.path.insert(0, str(HERE.parents[1] / "examples"))
    from make_nets import case33bw_with_dgs

    pp.to_json(case33bw_with_dgs(), str(out / "net.json"))
    for name, (text, *fragments) in CONFIGS.items():
        (out / name).write_text(text, encoding="utf-8")
        _case(f"configs/{name}", "compare-config", name, *fragments)


# ------------------------------------------------------------------------------------ models
def _valid_model(**changes) -> ImpulseResponseModel:
    setup = control_setup()
    m = changes.pop("M", 12)
    ny, nu = len(setup.controlled_nodes), len(setup.manipulated_dgs)
    rng = np.random.default_rng(0)
    kw = dict(
        g=rng.normal(0.0, 1e-3, (m, ny, nu)),
        gamma=rng.normal(0.0, 1e-3, (m, ny, 2)),
        sampling_time_s=setup.sampling_time_s,
        output_names=setup.controlled_nodes,
        input_names=[f"pf_ref:{d}" for d in setup.manipulated_dgs],
        disturbance_names=["p_mw:DG1", "q_mvar:DG1"],
        operating_point="7am",
        network=network_label(benchmark_net("7am")),
        method="step",
        created="2026-01-01T00:00:00+00:00",
    )
    kw.update(changes)
    return ImpulseResponseModel(**kw)


def _raw_npz(path: Path, g, gamma, meta) -> None:
    meta_s = meta if isinstance(meta, str) else json.dumps(meta)
    with path.open("wb") as fh:
        np.savez(fh, g=g, gamma=gamma, metadata=np.array(meta_s))


def _models(out: Path) -> None:
    out.mkdir(exist_ok=True)
    good = _valid_model()
    meta = good._metadata()
    g, gamma = np.array(good.g), np.array(good.gamma)

    def raw(name: str, cmd: str, *fragments: str, g=g, gamma=gamma, meta=meta) -> None:
        _raw_npz(out / name, g, gamma, meta)
        _case(f"models/{name}", cmd, name, *fragments)

    raw("g_2d.npz", "reproduce", "g must be 3-D", g=g[:, :, 0])
    raw("g_nan.npz", "compare", "g must be finite", g=np.where(g > 0, np.nan, g))
    raw("gamma_inf.npz", "reproduce", "gamma must be finite", gamma=np.full_like(gamma, np.inf))
    raw("gamma_shape.npz", "reproduce", "gamma must have shape", gamma=gamma[:5])
    raw("g_complex.npz", "reproduce", "g must be a real numeric array", g=g + 1j)
    raw("t_zero.npz", "reproduce", "sampling_time_s", meta={**meta, "sampling_time_s": 0.0})
    raw("t_negative.npz", "compare", "sampling_time_s", meta={**meta, "sampling_time_s": -2.0})
    raw("t_text.npz", "reproduce", "sampling_time_s", meta={**meta, "sampling_time_s": "2 s"})
    raw("names_count.npz", "reproduce", "output_names",
        meta={**meta, "output_names": meta["output_names"][:-1]})
    raw("missing_field.npz", "reproduce", "network",
        meta={k: v for k, v in meta.items() if k != "network"})
    raw("wrong_format.npz", "reproduce", "format", meta={**meta, "format": "other.Model"})
    raw("metadata_not_json.npz", "reproduce", "metadata", meta="{not json")
    # compatible files, but not with the benchmark's MPC
    for name, cmd, change, frag in (
        ("other_t.npz", "reproduce", {"sampling_time_s": 1.0}, "sampling time"),
        ("other_network.npz", "compare", {"network": "IEEE 33-bus"}, "network"),
        ("short_m.npz", "reproduce", {"M": 5}, "M = 5"),
        ("outputs_reordered.npz", "compare",
         {"output_names": list(reversed(control_setup().controlled_nodes))}, "output_names"),
        ("inputs_q.npz", "reproduce",
         {"input_names": [f"q_ref:{d}" for d in control_setup().manipulated_dgs]},
         "input_names"),
        ("bad_disturbance.npz", "reproduce",
         {"disturbance_names": ["p_mw:DG1", "v_pu:N03"]}, "disturbance_names"),
    ):
        _valid_model(**change).save(out / name)
        _case(f"models/{name}", cmd, name, frag)
    # not an npz at all
    (out / "random_bytes.npz").write_bytes(bytes(range(256)) * 4)
    _case("models/random_bytes.npz", "reproduce", "random_bytes.npz", "not a readable .npz")
    (out / "empty.npz").write_bytes(b"")
    _case("models/empty.npz", "compare", "empty.npz", "not a readable .npz")
    buf = io.BytesIO()
    _raw_npz(out / "_tmp.npz", g, gamma, meta)
    data = (out / "_tmp.npz").read_bytes()
    (out / "_tmp.npz").unlink()
    (out / "truncated.npz").write_bytes(data[: len(data) // 2])
    _case("models/truncated.npz", "reproduce", "truncated.npz", "not a readable .npz")
    with zipfile.ZipFile(buf, "w") as zf:
        zf.writestr("g.npy", b"")
    (out / "missing_arrays.npz").write_bytes(buf.getvalue())
    _case("models/missing_arrays.npz", "reproduce", "missing_arrays.npz", "gamma", "metadata")
    with (out / "single_array.npz").open("wb") as fh:
        np.save(fh, g)
    _case("models/single_array.npz", "reproduce", "single_array.npz", "single array")
    assert meta["format"] == FILE_FORMAT and meta["format_version"] == FILE_FORMAT_VERSION


# ------------------------------------------------------------------- foreign nets (--net)
def _foreign(out: Path) -> None:
    """Nets a user brings (``identify --net FILE``): each failure one line naming the net, the
    cause and what to try. Made from the IEEE 33-bus example net (``configs/net.json``)."""
    import copy

    base = pp.from_json(str(HERE / "configs" / "net.json"))

    def save(name: str, edit, *fragments: str) -> None:
        net = copy.deepcopy(base)
        edit(net)
        pp.to_json(net, str(out / name))
        _case(f"networks/{name}", "net", name, *fragments)

    def meshed_substations(net):
        # a second substation inside the same connected part: B19 fed from two sides
        pp.create_ext_grid(net, int(net.line.at[net.line.index[17], "to_bus"]), vm_pu=1.0,
                           name="second")

    def island(net):
        net.line.loc[net.line.index[20], "in_service"] = False

    def slack_off(net):
        net.ext_grid["in_service"] = False

    def heavy(net):
        net.load["p_mw"] = net.load.p_mw * 40.0
        net.load["q_mvar"] = net.load.q_mvar * 40.0

    def no_rating(net):
        net.sgen["sn_mva"] = net.sgen.sn_mva.astype(float)
        net.sgen.loc[net.sgen.index[1], ["p_mw", "sn_mva"]] = [0.0, float("nan")]

    def bb_switch_to_nowhere(net):  # checked before the preparation, which fuses bus pairs
        pp.create_switch(net, int(net.bus.index[5]), int(net.bus.index[6]), et="b", closed=True,
                         name="S99")
        net.switch.loc[net.switch.index[-1], "element"] = 999

    def gen(net):
        pp.create_gen(net, int(net.bus.index[10]), 0.2, vm_pu=1.0, name="PV bus")

    def storage_named_like_a_load(net):  # storage units become loads of their own name
        pp.create_storage(net, int(net.bus.index[10]), -0.1, 0.2, name=str(net.load.name.iloc[3]))

    def xward(net):  # an element the plant does not model is refused, never ignored
        pp.create_xward(net, int(net.bus.index[10]), 0.1, 0.05, 0.0, 0.0, 0.01, 0.1, 1.0,
                        name="equivalent")

    def trafo3w_negative_leg(net):  # the pairwise vk break the triangle rule: a leg < 0
        hv = pp.create_bus(net, 110.0, name="HV2")
        mv, lv = pp.create_bus(net, 20.0, name="MV2"), pp.create_bus(net, 10.0, name="LV2")
        pp.create_transformer3w_from_parameters(
            net, hv, mv, lv, 110.0, 20.0, 10.0, 40.0, 40.0, 40.0, vk_hv_percent=2.0,
            vk_mv_percent=20.0, vk_lv_percent=2.0, vkr_hv_percent=0.3, vkr_mv_percent=0.3,
            vkr_lv_percent=0.3, pfe_kw=30.0, i0_percent=0.1, name="T3W")
        pp.create_line(net, int(net.bus.index[5]), mv, 1.0, "NA2XS2Y 1x185 RM/25 12/20 kV")

    def impedance_nan(net):  # a series impedance is a branch of the plant: its data checked
        pp.create_impedance(net, int(net.bus.index[5]), int(net.bus.index[6]), rft_pu=0.01,
                            xft_pu=float("nan"), sn_mva=10.0, name="reactor")

    def storage_p_nan(net):
        pp.create_storage(net, int(net.bus.index[10]), float("nan"), 0.2, name="Battery 1")

    save("foreign_meshed_substations.json", meshed_substations, "meshed substations",
         "foreign_meshed_substations.json:sub0")
    save("foreign_island.json", island, "not connected to the external grid", "island")
    save("foreign_no_slack.json", slack_off, "no usable slack", "ext_grid")
    save("foreign_pf_diverges.json", heavy, "power flow does not converge", "try")
    save("foreign_dg_no_rating.json", no_rating, "sgen", "sn_mva", "give the DG a rating")
    save("foreign_gen.json", gen, "cannot model", "'gen'", "replace_gen_by_sgen")
    save("foreign_switch_to_no_bus.json", bb_switch_to_nowhere, "switch 'S99'", "element",
         "no bus with index 999")
    save("foreign_storage_named_like_a_load.json", storage_named_like_a_load, "storage unit",
         "has the name of a load")
    save("foreign_storage_p_nan.json", storage_p_nan, "storage unit 'Battery 1'", "finite")
    save("foreign_impedance_nan.json", impedance_nan, "impedance 'reactor'", "xft_pu",
         "finite")
    save("foreign_trafo3w_negative_leg.json", trafo3w_negative_leg, "'T3W'", "triangle rule")
    save("foreign_xward.json", xward, "cannot model", "'xward' is not supported")


def main() -> None:
    CASES.clear()
    _networks(HERE / "networks")
    _foreign(HERE / "networks")
    _scenarios(HERE / "scenarios")
    _models(HERE / "models")
    _configs(HERE / "configs")
    (HERE / "cases.json").write_text(json.dumps(CASES, indent=1) + "\n", encoding="utf-8")
    print(f"{len(CASES)} bad files written under {HERE}")


if __name__ == "__main__":
    main()
