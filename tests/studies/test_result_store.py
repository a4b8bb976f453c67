"""The result store: keys by content and code, safe fallbacks, and a reproduction that takes its
model and OPF references from it, equal to one that computes them."""

from __future__ import annotations

import contextlib
import copy
import json
import pickle
import warnings
from pathlib import Path

import pandas as pd
import pytest

from mvmpc.cli import main
from mvmpc.control import opf
from mvmpc.identification import run as identification_run
from mvmpc.network import benchmark_net, control_setup
from mvmpc.studies import result_store
from mvmpc.studies.reproduce import reproduce, short_plan
from mvmpc.studies.result_store import (
    ResultStore,
    ResultStoreWarning,
    identification_key,
    opf_key,
    tree_digest,
)

TIMING_KPIS = {"wall_s", "qp_time_median_s", "qp_time_max_s"}
EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


def test_key_follows_the_inputs_and_the_code(monkeypatch):
    store = ResultStore("unused")
    net, setup = benchmark_net("7am"), control_setup()
    k = opf_key(store, net, setup, None)
    assert k == opf_key(store, benchmark_net("7am"), setup, None)  # content, not identity
    assert k == opf_key(store, net, setup, opf.OPFConfig())  # None is the default config
    other = copy.deepcopy(net)
    other.load.loc[other.load.index[0], "p_mw"] += 1e-6
    assert opf_key(store, other, setup, None) != k
    assert opf_key(store, net, setup, opf.OPFConfig(q_mode="capability")) != k
    from dataclasses import replace
    assert opf_key(store, net, replace(setup, v_max_pu=1.05), None) != k
    ident = identification_key(store, net, "7am", method="step", setup=setup, input_kind="pf",
                               validate=True)
    assert ident.kind == "identification" and ident.digest != k.digest
    assert identification_key(store, net, "7am", method="step", setup=setup, input_kind="q",
                              validate=True) != ident
    # another version of mvmpc's code (or of numpy, ...) never reads this entry
    monkeypatch.setattr(result_store, "code_fingerprint", lambda: "another code")
    assert opf_key(store, net, setup, None) != k
    with pytest.raises(ValueError, match="kind"):
        store.key("../up")
    with pytest.raises(TypeError, match="str"):
        store.key("opf", 1.0)


def test_tree_digest_sees_every_file_but_compiled_caches(tmp_path):
    (tmp_path / "pkg" / "data").mkdir(parents=True)
    (tmp_path / "pkg" / "a.py").write_text("x = 1\n")
    (tmp_path / "pkg" / "data" / "t.csv").write_text("1,2\n")
    d0 = tree_digest(tmp_path / "pkg")
    (tmp_path / "pkg" / "__pycache__").mkdir()
    (tmp_path / "pkg" / "__pycache__" / "a.cpython-311.pyc").write_bytes(b"\0")
    (tmp_path / "pkg" / "__pycache__" / "k.nbi").write_bytes(b"\0")
    assert tree_digest(tmp_path / "pkg") == d0
    (tmp_path / "pkg" / "data" / "t.csv").write_text("1,3\n")
    d1 = tree_digest(tmp_path / "pkg")
    assert d1 != d0
    (tmp_path / "pkg" / "data" / "t.csv").rename(tmp_path / "pkg" / "data" / "u.csv")
    assert tree_digest(tmp_path / "pkg") not in (d0, d1)


def test_unreadable_entries_are_computed_again(tmp_path):
    store = ResultStore(tmp_path / "store")
    key, other = store.key("opf", "a"), store.key("opf", "b")
    assert store.load(key) is None  # nothing stored: no warning
    assert store.save(key, {"v": [1.0, 2.0]})
    assert store.load(key) == {"v": [1.0, 2.0]}
    assert store.load(key, dict) == {"v": [1.0, 2.0]}
    with pytest.warns(ResultStoreWarning, match="not the result expected"):
        assert store.load(key, list) is None
    data = store.path(key).read_bytes()
    store.path(key).write_bytes(data[: len(data) // 2])  # a truncated file
    with pytest.warns(ResultStoreWarning, match="unreadable entry"):
        assert store.load(key) is None
    store.path(other).parent.mkdir(parents=True, exist_ok=True)
    store.path(other).write_bytes(data)  # another key's entry under this key's name
    with pytest.warns(ResultStoreWarning, match="not an entry of this key"):
        assert store.load(other) is None
    store.path(key).write_bytes(pickle.dumps({"format": 0, "key": key, "value": 1}))
    with pytest.warns(ResultStoreWarning, match="not an entry of this key"):
        assert store.load(key) is None
    # the first layout's single pickle under this layout's name
    store.path(key).write_bytes(pickle.dumps({"format": 1, "key": key, "value": 1}))
    with pytest.warns(ResultStoreWarning, match="not an entry of this key"):
        assert store.load(key) is None
    # a new save replaces the bad entry
    assert store.save(key, 3) and store.load(key) == 3


def test_a_folder_that_cannot_be_written_is_reported_once(tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    store = ResultStore(blocker)
    with pytest.warns(ResultStoreWarning, match="going on without storing"):
        assert not store.save(store.key("opf", "a"), 1)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert not store.save(store.key("opf", "b"), 2)  # said once
    with pytest.warns(ResultStoreWarning, match="cannot read"):
        assert store.load(store.key("opf", "a")) is None


@contextlib.contextmanager
def _nothing_computed(monkeypatch):
    """As in a new process, nothing in the in-process caches; and no identification or OPF may
    be computed inside the block."""
    identification_run._cached_identify.cache_clear()
    opf._cached_solve.cache_clear()

    def refuse(*_a, **_k):
        raise AssertionError("computed again instead of taken from the store")

    with monkeypatch.context() as m:
        m.setattr(identification_run, "_identify", refuse)
        m.setattr(opf, "_solve", refuse)
        yield


def _kpis(summary):
    return {run: {k: v for k, v in kpis.items() if k not in TIMING_KPIS}
            for run, kpis in summary["runs"].items()}


def test_reproduction_from_the_store_equals_one_that_computes(tmp_path, monkeypatch):
    store = ResultStore(tmp_path / "store")
    plan = short_plan()
    first = reproduce(tmp_path / "a", plan=plan, figures=False, store=store)
    assert first["result_store"] == {"dir": str(store.root), "OPF pf 7am": "computed",
                                     "identification pf 7am": "computed"}
    assert first["provenance"]["config"]["result_store"] == str(store.root)
    with _nothing_computed(monkeypatch):
        second = reproduce(tmp_path / "b", plan=plan, figures=False, store=store)
    assert second["result_store"] == {"dir": str(store.root), "OPF pf 7am": "loaded",
                                      "identification pf 7am": "loaded"}
    assert second["status"] == "complete"
    assert _kpis(second) == _kpis(first)
    ident_a = json.loads((tmp_path / "a" / "identification.json").read_text())
    ident_b = json.loads((tmp_path / "b" / "identification.json").read_text())
    assert ident_b == ident_a and isinstance(ident_a["validation"], dict)
    assert (tmp_path / "b" / "model_7am.npz").read_bytes() == (
        tmp_path / "a" / "model_7am.npz").read_bytes()
    # (a damaged entry is a miss with a warning: test_unreadable_entries_are_computed_again)


def test_cli_stores_in_the_default_folder_unless_told_not_to(tmp_path, monkeypatch):
    default = tmp_path / "default-store"
    monkeypatch.setenv("MVMPC_CACHE_DIR", str(default))
    assert main(["reproduce", "--out", str(tmp_path / "r1"), "--quick", "--no-cache"]) == 0
    assert not default.exists()
    summary = json.loads((tmp_path / "r1" / "summary.json").read_text())
    assert summary["result_store"] is None
    mine = tmp_path / "my-store"
    assert main(["reproduce", "--out", str(tmp_path / "r2"), "--quick",
                 "--cache-dir", str(mine)]) == 0
    assert len(list((mine / "v2" / "identification").rglob("*.pkl"))) == 1
    assert len(list((mine / "v2" / "opf").rglob("*.pkl"))) == 1
    assert not default.exists()
    assert main(["reproduce", "--out", str(tmp_path / "r3"), "--quick", "--no-cache",
                 "--cache-dir", str(mine)]) == 2


@pytest.mark.slow
def test_comparison_from_the_store_equals_one_that_computes(tmp_path, monkeypatch):
    from mvmpc.studies.compare import compare

    store = ResultStore(tmp_path / "store")
    kw = {"quick": True, "strategies": ["mpc_paper", "mpc_q", "cosphi_p"], "figures": False,
          "store": store}
    first = compare(tmp_path / "a", **kw)
    prov = json.loads((tmp_path / "a" / "compare.json").read_text())["provenance"]
    origins = prov["result_store"]
    assert origins["dir"] == str(store.root)
    assert {k for k in origins if k != "dir"} == {
        "identification pf 7am", "identification q 7am", "OPF pf 7am", "OPF q 7am"}
    with _nothing_computed(monkeypatch):
        second = compare(tmp_path / "b", **kw)
    prov = json.loads((tmp_path / "b" / "compare.json").read_text())["provenance"]
    assert {v for k, v in prov["result_store"].items() if k != "dir"} == {"loaded"}
    def results(rows):  # wall-clock columns left out
        return [{k: v for k, v in r.items()
                 if k != "wall_s" and not k.startswith(("step_time", "qp_time"))} for r in rows]

    # exactly equal, NaN where NaN (a local law has no QP)
    pd.testing.assert_frame_equal(pd.DataFrame(results(second["rows"])),
                                  pd.DataFrame(results(first["rows"])), check_exact=True)


def test_cache_command_lists_and_clears_only_the_stores_own_files(tmp_path, capsys):
    store = ResultStore(tmp_path / "dir")
    store.save(store.key("opf", "a"), 1)
    store.save(store.key("opf", "b"), 2)
    store.save(store.key("identification", "c"), 3)
    (tmp_path / "dir" / "notes.txt").write_text("mine")  # a --cache-dir with other files
    (tmp_path / "dir" / "v2" / "opf" / "zz.pkl").write_text("not an entry")
    assert store.entries() == {"identification": (1, store.path(store.key(
        "identification", "c")).stat().st_size), "opf": (2, sum(
            store.path(store.key("opf", k)).stat().st_size for k in "ab"))}
    assert main(["cache", "--cache-dir", str(store.root)]) == 0
    out = capsys.readouterr().out
    assert "identification" in out and "    2 entries" in out
    assert main(["cache", "--cache-dir", str(store.root), "--clear"]) == 0
    assert "3 entries removed" in capsys.readouterr().out
    assert store.entries() == {} and store.load(store.key("opf", "a")) is None
    assert (tmp_path / "dir" / "notes.txt").read_text() == "mine"
    assert (tmp_path / "dir" / "v2" / "opf" / "zz.pkl").exists()
    assert not (tmp_path / "dir" / "v2" / "identification").exists()  # left empty: removed
    assert main(["cache", "--cache-dir", str(store.root)]) == 0
    assert "empty" in capsys.readouterr().out


def _refuse_to_load():
    raise RuntimeError("the value was unpickled")


class _LoadsLoudly:
    """Pickles fine; unpickling it raises."""

    def __reduce__(self):
        return _refuse_to_load, ()


def test_listing_reads_the_headers_and_not_the_values(tmp_path):
    """``mvmpc cache`` and prune classify an entry by its header alone: a value that cannot be
    unpickled is never touched (a model's value would import pandapower and the rest)."""
    store = ResultStore(tmp_path / "dir")
    key = store.key("opf", "loud")
    assert store.save(key, _LoadsLoudly())
    assert store.stale_entries() == [] and store.prune() == 0
    assert store.entries()["opf"][0] == 1
    with pytest.warns(ResultStoreWarning, match="the value was unpickled"):
        assert store.load(key) is None  # reading the value does unpickle it


def test_prune_removes_only_what_this_code_cannot_use(tmp_path, monkeypatch, capsys):
    store = ResultStore(tmp_path / "dir")
    store.save(store.key("opf", "a"), 1)
    store.save(store.key("identification", "b"), 2)
    # an entry of the first layout (one pickle, no code recorded) and a garbled one
    old = store.key("opf", "old")
    old_path = store.root / "v1" / "opf" / old.digest[:2] / f"{old.digest}.pkl"
    for path, data in ((old_path, pickle.dumps({"format": 1, "key": old, "value": 3})),
                       (store.path(store.key("opf", "garbled")), b"not a pickle")):
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(data)
    (tmp_path / "dir" / "notes.txt").write_text("mine")
    with monkeypatch.context() as m:  # another version of mvmpc's code
        m.setattr(result_store, "code_fingerprint", lambda: "another code")
        other = store.key("opf", "a")
        store.save(other, 4)
        store.save(store.key("identification", "c"), 5)
    assert store.load(store.key("opf", "a")) == 1  # this code's key, this code's entry
    assert main(["cache", "--cache-dir", str(store.root)]) == 0
    assert "4 of them from other versions" in capsys.readouterr().out
    assert main(["cache", "--cache-dir", str(store.root), "--prune"]) == 0
    assert "4 entries removed" in capsys.readouterr().out
    assert store.load(store.key("opf", "a")) == 1
    assert store.load(store.key("identification", "b")) == 2
    assert {k: n for k, (n, _) in store.entries().items()} == {"identification": 1, "opf": 1}
    assert store.stale_entries() == [] and store.prune() == 0
    assert (tmp_path / "dir" / "notes.txt").read_text() == "mine"
    assert not (tmp_path / "dir" / "v1").exists()  # left empty: removed
    assert main(["cache", "--cache-dir", str(store.root)]) == 0
    assert "other versions" not in capsys.readouterr().out
    # one or the other: a one-line user error
    assert main(["cache", "--cache-dir", str(store.root), "--prune", "--clear"]) == 2
    assert "not allowed with" in capsys.readouterr().err


def test_day_from_the_store_equals_one_that_computes(tmp_path, monkeypatch):
    from mvmpc.scenarios.day_profile import DayProfileConfig
    from mvmpc.studies.day import run_days

    store = ResultStore(tmp_path / "store")
    cfg = DayProfileConfig(seed=3, start_h=12.0, hours=0.1)
    kw = {"strategies": ["mpc_paper", "mpc_scheduled", "mpc_q"], "config": cfg,
          "figures": False, "store": store}
    first = run_days(tmp_path / "a", **kw)
    day = json.loads((tmp_path / "a" / "day.json").read_text())
    assert set(day["result_store"]) == {
        "dir", "identification pf 7am", "identification q 7am", "identification pf 1am",
        "identification pf 1pm", "identification pf 7pm",
        *(f"OPF {k} {h}" for k in ("pf", "q") for h in ("1am", "7am", "1pm", "7pm"))}
    with _nothing_computed(monkeypatch):
        second = run_days(tmp_path / "b", **kw)
    day = json.loads((tmp_path / "b" / "day.json").read_text())
    assert {v for k, v in day["result_store"].items() if k != "dir"} == {"loaded"}

    def results(rows):  # wall-clock columns left out
        return [{k: v for k, v in r.items() if k not in ("wall_s", "steps_per_s")}
                for r in rows]

    pd.testing.assert_frame_equal(pd.DataFrame(results(second["rows"])),
                                  pd.DataFrame(results(first["rows"])), check_exact=True)


def test_a_sweep_in_a_new_folder_takes_its_model_and_opfs_from_the_store(tmp_path, monkeypatch):
    from mvmpc.studies.sweep import KPIS_FILE, SWEEP_JSON, VOLATILE_COLUMNS, sweep
    from mvmpc.studies.sweep_spec import sweep_spec_from_mapping

    spec = sweep_spec_from_mapping({
        "name": "t_store", "seed": 3, "n_samples": 2, "duration_s": 30.0,
        "operating_points": ["7am", "1pm"], "strategies": ["qu_eu", "mpc_exact"],
        "plant": "quasi_static",
        "disturbances": [{"kind": "dg_step", "dg": ["DG5"], "final_mw": {"uniform": [1.0, 3.5]},
                          "t_s": {"uniform": [5.0, 20.0]}}],
    })
    store = ResultStore(tmp_path / "store")

    def run(folder, **kw):
        sweep(spec, tmp_path / folder, serial=True, report=False, store=store, **kw)
        prov = json.loads((tmp_path / folder / SWEEP_JSON).read_text())["provenance"]
        kpis = pd.read_parquet(tmp_path / folder / KPIS_FILE).drop(columns=list(VOLATILE_COLUMNS))
        return prov, kpis

    first, kpis_a = run("a")
    assert first["result_store"] == {"dir": str(store.root), "identification pf 7am": "computed",
                                     "OPF pf 7am": "computed", "OPF pf 1pm": "computed"}
    assert first["model_files"]["pf"]["identified_now"] is True
    with _nothing_computed(monkeypatch):
        second, kpis_b = run("b")
    assert second["result_store"] == {"dir": str(store.root), "identification pf 7am": "loaded",
                                      "OPF pf 7am": "loaded", "OPF pf 1pm": "loaded"}
    assert second["model_files"]["pf"]["identified_now"] is False
    assert (tmp_path / "b" / "model_pf_7am.npz").read_bytes() == (
        tmp_path / "a" / "model_pf_7am.npz").read_bytes()
    pd.testing.assert_frame_equal(kpis_b, kpis_a)
    # --force identifies anew and neither reads nor writes the store (the OPFs still come from it)
    forced, _ = run("b", force=True)
    assert forced["result_store"]["identification pf 7am"] == "computed"
    assert forced["result_store"]["OPF pf 7am"] == "loaded"


def test_sweep_cli_refuses_cache_dir_with_no_cache_before_making_the_folder(tmp_path, capsys):
    out = tmp_path / "s"
    code = main(["sweep", str(EXAMPLES / "sweep" / "small.yaml"), "--out", str(out),
                 "--no-cache", "--cache-dir", str(tmp_path / "store")])
    assert code == 2 and "--no-cache" in capsys.readouterr().err
    assert not out.exists()
