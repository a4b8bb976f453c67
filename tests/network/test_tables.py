"""The transcribed tables equal the paper's numbers (values read off the paper by hand)."""

import pytest

from mvmpc.network.tables import HOURS, assumptions, check_hour, read_table


def test_table2_dgs():
    t = read_table("dg").set_index("name")
    assert list(t.index) == [f"DG{i}" for i in range(1, 9)]
    assert t.loc["DG1", "p_1am_mw"] == 4.95831
    assert t.loc["DG3", "type"] == "PV" and t.loc["DG3", "p_7am_mw"] == 1.559
    assert t.loc["DG6", "p_1pm_mw"] == 3.245381
    assert t.loc["DG8", "p_7pm_mw"] == 1.645603
    assert t.p_nominal_mw.sum() == pytest.approx(37.1)
    # totals per hour, summed by hand from Table 2
    assert t.p_7am_mw.sum() == pytest.approx(17.474)
    assert t.p_1am_mw.sum() == pytest.approx(15.196112)
    assert list(t.feeder) == [1, 1, 1, 2, 2, 2, 1, 1]


def test_tables3_to_6():
    hv = read_table("hv_mv_transformer").iloc[0]
    assert (hv.sn_mva, hv.copper_losses_kw, hv.vk_percent) == (50, 176, 15.5)
    assert (hv.n_taps, hv.tap_max, hv.tap_min, hv.tap_step_percent) == (12, 6, -6, 1.5)
    lv = read_table("mv_lv_transformer_types").set_index("sn_kva")
    assert lv.loc[630, "copper_losses_kw"] == 5.6 and lv.loc[630, "vk_percent"] == 6
    assert lv["count"].sum() == 18
    tr = read_table("transformers")
    assert len(tr) == 19 and tr.name.iloc[0] == "TR AT/MT"
    counts = tr.type.value_counts()
    for model, n in lv.set_index("model")["count"].items():
        assert counts[model] == n
    lt = read_table("line_types").set_index("name")
    assert lt.loc["ARG7H1RX 185mmq", "r_ohm_per_km"] == 0.218
    assert lt.loc["Aerea Cu 25mmq", "l_mh_per_km"] == 1.389
    assert lt.loc["Aerea Cu 70mmq", "c_uf_per_km"] == 0.009


def test_table7_lines():
    t = read_table("lines")
    assert len(t) == 30
    assert t.set_index("name").loc["D1-17_18", "length_km"] == 4
    assert t.set_index("name").loc["D2-02_19", "length_km"] == 3.6
    lengths = t.groupby("feeder").length_km.sum()
    assert lengths[1] == pytest.approx(27.018)  # the paper rounds to 27 km
    assert lengths[2] == pytest.approx(36.934)  # the paper says 36.9 km


def test_table8_loads():
    t = read_table("loads").set_index("name")
    assert len(t) == 31
    assert t.loc["N03", "p_7am_mw"] == 1.7007 and t.loc["N03", "q_7am_mvar"] == 0.8274
    assert t.loc["N32.2", "q_7pm_mvar"] == 0.3650585
    assert t.loc["N11", "p_7am_mw"] == 0 and t.loc["N23", "p_1pm_mw"] == 0
    assert t.loc["N27.3", "type"] == "A-LV"
    assert t.p_7am_mw.sum() == pytest.approx(9.0311)  # summed by hand
    assert (t.type.str.endswith("-LV")).sum() == 18


def test_assumptions_and_hours():
    a = assumptions()
    assert a["oltc"]["initial_tap"] == -3
    assert set(a["placement"]) == {f"DG{i}" for i in range(1, 9)}
    assert check_hour("7am") == "7am" and HOURS == ("1am", "7am", "1pm", "7pm")
    with pytest.raises(ValueError, match="allowed: 1am"):
        check_hour("8am")
