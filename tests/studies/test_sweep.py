"""The sweep runner: Dask with 1 and 2 workers gives the same KPIs as a serial run, failures are
recorded while the other runs finish, re-runs skip finished scenarios and an interrupted folder
resumes to the same table as an uninterrupted run."""

from __future__ import annotations

import contextlib
import json
import shutil
import time
from pathlib import Path

import pandas as pd
import pytest
import yaml

from mvmpc.cli import main
from mvmpc.studies.sweep import (
    KPI_COLUMNS,
    KPIS_FILE,
    RUNS_DIR,
    SWEEP_JSON,
    VOLATILE_COLUMNS,
    sweep,
)
from mvmpc.studies.sweep_scenarios import expand
from mvmpc.studies.sweep_spec import sweep_spec_from_mapping

pytestmark = pytest.mark.slow

# Load N32.2 scaled 80-fold collapses the quasi-static network (no power-flow solution): the
# plant fails with a SimulationError at 30 s, a scenario result, not a crash.
COLLAPSE = 80.0


def _data(seed: int) -> dict:
    return {
        "name": "t_sweep", "seed": seed, "n_samples": 3, "duration_s": 60.0,
        "operating_points": ["7am"], "strategies": ["qu_eu", "mpc_exact"],
        "plant": "quasi_static",
        "disturbances": [
            {"kind": "dg_step", "dg": ["DG5", "DG8"], "final_mw": {"uniform": [1.0, 3.5]},
             "t_s": {"uniform": [5.0, 40.0]}},
            {"kind": "load_scale", "name": "big", "load": "N32.2",
             "factor": {"choice": [1.0, COLLAPSE]}, "t_s": 30.0},
        ],
    }


def _seed() -> int:
    """The first seed whose 3 samples include both a collapsing and a normal sample."""
    for seed in range(100):
        spec = sweep_spec_from_mapping(_data(seed))
        n = sum(s.params["big_factor"] == COLLAPSE for s in expand(spec) if s.strategy == "qu_eu")
        if 0 < n < 3:
            return seed
    raise AssertionError("no seed found")


SEED = _seed()


def deterministic(df: pd.DataFrame) -> pd.DataFrame:
    return df.drop(columns=list(VOLATILE_COLUMNS)).reset_index(drop=True)


@pytest.fixture(scope="module")
def spec_file(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("spec") / "sweep.yaml"
    p.write_text(yaml.safe_dump(_data(SEED)), encoding="utf-8")
    return p


@pytest.fixture(scope="module")
def serial_dir(spec_file, tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("serial")
    sweep(spec_file, d, serial=True, report=True)
    return d


def _with_model(src: Path, dst: Path) -> Path:
    dst.mkdir(parents=True, exist_ok=True)
    shutil.copy2(src / "model_pf_7am.npz", dst / "model_pf_7am.npz")
    return dst


def test_serial_sweep_records_the_plant_failures_and_finishes_the_rest(serial_dir):
    table = pd.read_parquet(serial_dir / KPIS_FILE)
    assert len(table) == 6 and list(table["sample"]) == [0, 0, 1, 1, 2, 2]
    collapse = table.big_factor == COLLAPSE
    assert collapse.any() and (~collapse).any()
    bad, good = table[collapse], table[~collapse]
    assert set(bad.status) == {"failed"} and set(bad.error_type) == {"SimulationError"}
    assert bad.error.str.contains("did not converge").all()
    assert (bad.sim_end_s < 60.0).all() and (bad.sim_end_s >= 29.0).all()
    assert set(good.status) == {"ok"} and (good.error == "").all()
    assert (good.sim_end_s == 60.0).all()
    assert good[list(KPI_COLUMNS)].notna().all().drop("slack_time_s").all()
    # the MPC has slacks, Q(U) has none
    assert good[good.strategy == "mpc_exact"].slack_time_s.notna().all()
    assert good[good.strategy == "qu_eu"].slack_time_s.isna().all()
    info = json.loads((serial_dir / SWEEP_JSON).read_text())
    assert info["status"] == "complete_with_failures"
    assert info["counts"]["failed"] == int(collapse.sum()) and info["counts"]["ok"] == len(good)
    assert {f["scenario_id"] for f in info["failures"]} == set(bad.scenario_id)
    assert info["provenance"]["model_files"]["pf"]["sha256"]
    assert len(list((serial_dir / RUNS_DIR).glob("*.parquet"))) == 6
    html = (serial_dir / "report.html").read_text(encoding="utf-8")
    for sid in bad.scenario_id:
        assert sid in html


def test_dask_one_and_two_workers_give_the_serial_kpis(spec_file, serial_dir, tmp_path,
                                                       capsys):
    from distributed import LocalCluster

    serial = deterministic(pd.read_parquet(serial_dir / KPIS_FILE))
    # one worker: the command line's local cluster
    d1 = _with_model(serial_dir, tmp_path / "one")
    code = main(["sweep", str(spec_file), "--out", str(d1), "--workers", "1", "--no-progress"])
    out = capsys.readouterr().out
    assert code == 0, out
    assert "6 scenarios: " in out and "0 already done, 6 run" in out
    one = pd.read_parquet(d1 / KPIS_FILE)
    # two workers: an existing cluster given by its address (--scheduler)
    d2 = _with_model(serial_dir, tmp_path / "two")
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster:
        res = sweep(spec_file, d2, scheduler=cluster.scheduler_address)
    assert res.scheduler["kind"] == "address" and res.scheduler["n_workers"] == 2
    two = pd.read_parquet(d2 / KPIS_FILE)
    assert json.loads((d1 / SWEEP_JSON).read_text())["scheduler"]["n_workers"] == 1
    pd.testing.assert_frame_equal(deterministic(one), serial)
    pd.testing.assert_frame_equal(deterministic(two), serial)
    # the runs did happen in worker processes, not in this one
    assert not one.worker.str.endswith(f":{__import__('os').getpid()}").any()
    assert (d2 / "report.html").is_file()


def test_rerun_skips_ok_runs_and_retries_failed_ones(serial_dir, tmp_path):
    d = tmp_path / "again"
    shutil.copytree(serial_dir, d)
    before = pd.read_parquet(d / KPIS_FILE)
    n_failed = int((before.status != "ok").sum())
    calls = []
    res = sweep(_spec_of(d), d, serial=True,
                progress=lambda done, total, row: calls.append(row["scenario_id"]))
    assert res.counts["submitted"] == n_failed == len(calls)
    assert res.counts["skipped"] == len(before) - n_failed
    assert set(calls) == set(before.scenario_id[before.status != "ok"])
    pd.testing.assert_frame_equal(deterministic(res.table), deterministic(before))
    # force runs everything again (and re-identifies the model)
    calls.clear()
    res = sweep(_spec_of(d), d, serial=True, force=True, report=False,
                progress=lambda done, total, row: calls.append(1))
    assert len(calls) == len(before) and res.counts["skipped"] == 0


def _spec_of(folder: Path):
    info = json.loads((folder / SWEEP_JSON).read_text())
    return sweep_spec_from_mapping(info["spec"])


LOCAL = {"name": "t_local", "seed": 5, "n_samples": 3, "duration_s": 40.0,
         "operating_points": ["7am", "1pm"], "strategies": ["no_control", "qu_eu"],
         "plant": "quasi_static",
         "disturbances": [{"kind": "dg_step", "dg": ["DG6", "DG7"],
                           "final_mw": {"uniform": [1.0, 3.0]}, "t_s": {"uniform": [5, 30]}}]}


@pytest.fixture(scope="module")
def local_full(tmp_path_factory):
    """The uninterrupted serial run of LOCAL (the reference of the resumed runs)."""
    full = sweep(sweep_spec_from_mapping(LOCAL), tmp_path_factory.mktemp("full"), serial=True,
                 report=False)
    assert full.counts["ok"] == 12
    return full


def test_interrupted_sweep_resumes_to_the_uninterrupted_table(tmp_path, local_full):
    spec = sweep_spec_from_mapping(LOCAL)
    full = local_full

    def stop_after_five(done, total, row):
        if done == 5:
            raise KeyboardInterrupt

    d = tmp_path / "cut"
    with pytest.raises(KeyboardInterrupt):
        sweep(spec, d, serial=True, progress=stop_after_five, report=False)
    part = pd.read_parquet(d / KPIS_FILE)
    assert (part.status == "ok").sum() == 5 and (part.status == "pending").sum() == 7
    assert len(list((d / RUNS_DIR).glob("*.parquet"))) == 5
    assert json.loads((d / SWEEP_JSON).read_text())["status"] == "interrupted"
    calls = []
    res = sweep(spec, d, serial=True, progress=lambda *a: calls.append(1))
    assert len(calls) == 7 and res.counts["skipped"] == 5 and res.status == "complete"
    pd.testing.assert_frame_equal(deterministic(res.table), deterministic(full.table))
    # nothing left: a third call runs no task
    calls.clear()
    again = sweep(spec, d, serial=True, progress=lambda *a: calls.append(1), report=False)
    assert calls == [] and again.counts["submitted"] == 0 and again.counts["skipped"] == 12


def test_changed_spec_does_not_reuse_stale_results(tmp_path):
    d = tmp_path / "s"
    sweep(sweep_spec_from_mapping(LOCAL), d, serial=True, report=False)
    changed = dict(LOCAL, duration_s=45.0)
    res = sweep(sweep_spec_from_mapping(changed), d, serial=True, report=False)
    assert res.counts["submitted"] == 12 and res.counts["skipped"] == 0
    assert res.counts["stale_run_files"] == 12
    assert (res.table.duration_s == 45.0).all()


def _raise_on_sample_one(ctx):
    from mvmpc.control.local_laws import NoControl

    if ctx.run.name.startswith("sample1_"):
        raise RuntimeError("deliberate failure in the factory")
    return NoControl(name="no_control")


def test_exception_in_a_task_is_recorded_and_the_others_finish(tmp_path):
    res = sweep(sweep_spec_from_mapping(LOCAL), tmp_path / "e", serial=True, report=True,
                factories={"no_control": _raise_on_sample_one})
    t = res.table
    err = t[t.status == "error"]
    assert set(err.strategy) == {"no_control"} and set(err["sample"]) == {1}
    assert len(err) == 2 and set(err.error_type) == {"RuntimeError"}
    assert (err.error == "deliberate failure in the factory").all()
    assert (t[t.status != "error"].status == "ok").all() and len(t) == 12
    info = json.loads((tmp_path / "e" / SWEEP_JSON).read_text())
    assert all("deliberate failure" in f["traceback"] for f in info["failures"])
    html = (tmp_path / "e" / "report.html").read_text(encoding="utf-8")
    assert "deliberate failure in the factory" in html


def _workers_alive() -> list:
    """This process's descendants other than multiprocessing's resource tracker and the fork
    server itself (each started once and kept for the life of the interpreter, cluster or not).
    The fork server's children (the local cluster's workers) carry its command line, so it is
    told apart by its pid."""
    import multiprocessing.forkserver as mf

    psutil = pytest.importorskip("psutil")
    server = getattr(mf._forkserver, "_forkserver_pid", None)
    out = []
    for p in psutil.Process().children(recursive=True):
        try:
            if p.pid != server and "resource_tracker" not in " ".join(p.cmdline()):
                out.append(p)
        except psutil.NoSuchProcess:
            pass
    return out


def test_the_local_clusters_workers_are_seen_alive_and_gone():
    from mvmpc.studies.sweep_dask import _local_cluster

    assert _workers_alive() == []
    cluster = _local_cluster(1)
    try:
        assert len(_workers_alive()) >= 1  # the worker forked by the fork server is seen
    finally:
        cluster.close()
    deadline = time.monotonic() + 10
    while _workers_alive() and time.monotonic() < deadline:
        time.sleep(0.1)
    assert _workers_alive() == []


def test_a_second_cluster_on_the_machine_is_no_warning():
    # another cluster's HTTP server on distributed's default port 8787 (or whatever holds it)
    import socket
    import warnings

    from mvmpc.studies.sweep_dask import _local_cluster

    other = socket.socket()
    with contextlib.suppress(OSError):  # taken already: the case itself
        other.bind(("127.0.0.1", 8787))
        other.listen()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            cluster = _local_cluster(1)
        try:
            host, port = cluster.scheduler.http_server.address, cluster.scheduler.http_server.port
            assert host == "127.0.0.1" and port != 8787  # this machine only
        finally:
            cluster.close()
    finally:
        other.close()


def test_ctrl_c_on_dask_cancels_the_rest_and_resumes_to_the_uninterrupted_table(
        tmp_path, local_full, monkeypatch):
    import distributed

    spec = sweep_spec_from_mapping(LOCAL)
    assert _workers_alive() == []
    submitted: list[str] = []
    cancelled: list = []
    real_submit, real_cancel = distributed.Client.submit, distributed.Client.cancel

    def submit(self, *args, **kwargs):
        submitted.append(args[1].scenario_id)  # run_scenario(sc, shared)
        return real_submit(self, *args, **kwargs)

    def cancel(self, futures, *args, **kwargs):
        cancelled.extend(futures)
        return real_cancel(self, futures, *args, **kwargs)

    monkeypatch.setattr(distributed.Client, "submit", submit)
    monkeypatch.setattr(distributed.Client, "cancel", cancel)

    def ctrl_c_after_the_first(done, total, row):
        if done == 1:
            raise KeyboardInterrupt

    d = tmp_path / "cut"
    with pytest.raises(KeyboardInterrupt):
        sweep(spec, d, n_workers=1, progress=ctrl_c_after_the_first, report=False)
    # every submitted future was cancelled, the cluster and its worker processes are gone
    assert len(submitted) == 12
    assert len(cancelled) == 12 and all(f.status == "cancelled" for f in cancelled)
    assert _workers_alive() == []
    part = pd.read_parquet(d / KPIS_FILE)
    assert list(part.scenario_id) == list(local_full.table.scenario_id)
    assert (part.status == "ok").sum() == 1 and (part.status == "pending").sum() == 11
    ok_id = part.scenario_id[part.status == "ok"].item()
    assert [p.stem for p in (d / RUNS_DIR).glob("*.parquet")] == [ok_id]
    info = json.loads((d / SWEEP_JSON).read_text())
    assert info["status"] == "interrupted"
    assert info["counts"]["ok"] == 1 and info["counts"]["pending"] == 11
    # the finished row is the uninterrupted run's row
    ref = deterministic(local_full.table).set_index("scenario_id")
    got = deterministic(part).set_index("scenario_id")
    pd.testing.assert_series_equal(got.loc[ok_id], ref.loc[ok_id])
    # the re-run (Dask again) submits exactly the pending scenarios and ends at the full table
    submitted.clear()
    res = sweep(spec, d, n_workers=1, report=False)
    assert sorted(submitted) == sorted(part.scenario_id[part.status == "pending"])
    assert res.status == "complete" and res.counts["skipped"] == 1
    assert res.counts["submitted"] == 11
    pd.testing.assert_frame_equal(deterministic(res.table), deterministic(local_full.table))
    assert json.loads((d / SWEEP_JSON).read_text())["status"] == "complete"
    assert _workers_alive() == []


def _silent_listener():
    """A TCP server that accepts connections (the kernel's backlog) but never answers."""
    import socket

    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    s.bind(("127.0.0.1", 0))
    s.listen(8)
    return s


@pytest.mark.parametrize("target", ["refused", "silent"])
def test_unreachable_scheduler_is_one_line_and_exit_2(target, tmp_path, capsys):
    spec = Path(__file__).resolve().parents[2] / "examples" / "sweep" / "small.yaml"
    listener = _silent_listener() if target == "silent" else None
    try:
        # port 1 (tcpmux) is closed here: the connection is refused and retried until the timeout;
        # the silent server accepts it and never answers the handshake
        address = ("tcp://127.0.0.1:1" if listener is None
                   else f"tcp://127.0.0.1:{listener.getsockname()[1]}")
        out = tmp_path / "o"
        code = main(["sweep", str(spec), "--out", str(out), "--scheduler", address,
                     "--connect-timeout", "1.5", "--no-progress"])
    finally:
        if listener is not None:
            listener.close()
    err = capsys.readouterr().err
    assert code == 2, err
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(f"mvmpc: error: --scheduler {address}: ")
    assert "within 1.5 s" in lines[0]
    assert not any(out.rglob("*"))  # nothing written: the check comes before the set-up


@pytest.mark.parametrize("value", ["0", "-1", "nan"])
def test_bad_connect_timeout(value, tmp_path, capsys):
    spec = Path(__file__).resolve().parents[2] / "examples" / "sweep" / "small.yaml"
    code = main(["sweep", str(spec), "--out", str(tmp_path / "o"), "--scheduler",
                 "tcp://127.0.0.1:1", "--connect-timeout", value])
    err = capsys.readouterr().err
    assert code == 2 and "--connect-timeout must be" in err and len(err.strip().splitlines()) == 1
