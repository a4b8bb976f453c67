"""The command line: output a user reads, files it writes, clean errors."""

import subprocess
import sys

import pytest

from mvmpc.cli import main


def test_network_command_prints_and_plots(tmp_path, capsys):
    png = tmp_path / "profile.png"
    assert main(["network", "--hour", "7am", "--plot", str(png)]) == 0
    out = capsys.readouterr().out
    assert "N18" in out and "NO" in out  # N18 is out of band at 7am, unity pf
    assert "OLTC tap position: -3" in out
    assert png.stat().st_size > 10_000
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_network_command_pf_brings_in_band(capsys):
    assert main(["network", "--hour", "7am", "--pf", "0.9"]) == 0
    out = capsys.readouterr().out
    assert " NO" not in out


def test_bad_pf_is_a_user_error(capsys):
    assert main(["network", "--pf", "1.5"]) == 2
    assert "--pf must be in (0, 1]" in capsys.readouterr().err


def test_bad_workers_and_candidate_are_user_errors(tmp_path, capsys):
    for argv in (["compare", "--out", str(tmp_path / "c"), "--workers", "0"],
                 ["reproduce", "--out", str(tmp_path / "r"), "--workers", "-1"]):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert "--workers must be an integer >= 1" in err and len(err.strip().splitlines()) == 1
    assert main(["reproduce", "--out", str(tmp_path / "r"), "--workers", "two"]) == 2
    err = capsys.readouterr().err
    assert "--workers: must be an integer >= 1 or auto, got 'two'" in err
    assert main(["compare", "--out", str(tmp_path / "c"), "--candidate", "mpc_magic"]) == 2
    err = capsys.readouterr().err
    assert "--candidate: 'mpc_magic' is not a strategy compare runs" in err and "qu_eu" in err
    assert not (tmp_path / "c").exists() and not (tmp_path / "r").exists()  # nothing started


def test_a_refused_net_starts_no_worker(tmp_path, capsys, monkeypatch):
    # the inputs are read before the workers' fork server is started (and before auto samples
    # the load): a bad net costs no worker process
    from mvmpc.studies import parallel

    started: list[int] = []
    monkeypatch.setattr(parallel, "prestart", started.append)
    for workers in ("2", "auto"):
        assert main(["compare", "--net", str(tmp_path / "missing.json"), "--out",
                     str(tmp_path / "c"), "--workers", workers]) == 2
        assert "missing.json" in capsys.readouterr().err
    # a configuration without its net is refused before any worker too
    assert main(["compare", "--config", str(tmp_path / "c.yaml"), "--out", str(tmp_path / "c"),
                 "--workers", "2"]) == 2
    assert "--config needs --net" in capsys.readouterr().err
    assert started == [] and not (tmp_path / "c").exists()


EARLY_START = r"""
import sys
from mvmpc.cli import main
from mvmpc.studies import parallel
seen = []
parallel.prestart = lambda w: seen.append((w, "mvmpc.studies.compare" in sys.modules))
code = main(sys.argv[1:])
print(code, seen)
"""


def test_a_quick_reproduction_starts_no_worker_whatever_workers_says(tmp_path, capsys,
                                                                     monkeypatch):
    # one run: the fork server is not started, and the run is this process's own
    from mvmpc.studies import parallel

    started: list[int] = []
    monkeypatch.setattr(parallel, "prestart", started.append)
    assert main(["reproduce", "--quick", "--out", str(tmp_path / "r"), "--workers", "2",
                 "--no-progress", "--no-cache"]) == 0
    assert "(in this process)" in capsys.readouterr().out
    assert started and set(started) == {1}  # asked, by the CLI and the study, for none


def test_the_benchmark_s_fork_server_starts_before_the_study_is_imported(tmp_path):
    # in a fresh process: the benchmark has no file to read first, so the server is asked for
    # before the study's imports (the candidate, checked after them, is then refused)
    proc = subprocess.run([sys.executable, "-c", EARLY_START, "compare", "--out",
                           str(tmp_path / "c"), "--workers", "2", "--candidate", "nope"],
                          capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert proc.stdout.split() == ["2", "[(2,", "False)]"], proc.stdout + proc.stderr
    assert "--candidate: 'nope'" in proc.stderr


def test_compare_on_two_workers_from_the_command_line(tmp_path, capsys):
    # the CLI starts the workers' fork server before it imports the study
    import pandas as pd

    out = tmp_path / "c"
    assert main(["compare", "--out", str(out), "--quick", "--workers", "2", "--no-cache",
                 "--strategies", "no_control,cosphi_p"]) == 0
    table = pd.read_csv(out / "compare.csv")
    assert sorted(zip(table["run"], table["strategy"], strict=True)) == [
        ("exp1_7am", "cosphi_p"), ("exp1_7am", "no_control"),
        ("exp2_7am", "cosphi_p"), ("exp2_7am", "no_control")]
    assert set(table["status"]) == {"ok"}
    assert "results in" in capsys.readouterr().out


def test_python_dash_m_mvmpc_is_the_command(tmp_path):
    import subprocess
    import sys

    # run from an empty folder: the installed package, not the source tree on sys.path
    ok = subprocess.run([sys.executable, "-m", "mvmpc", "--help"], cwd=tmp_path,
                        capture_output=True, text=True, timeout=120)
    assert ok.returncode == 0 and "reproduce" in ok.stdout
    bad = subprocess.run([sys.executable, "-m", "mvmpc", "network", "--pf", "2"], cwd=tmp_path,
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and bad.stderr.startswith("mvmpc: error:")


def test_the_entry_point_exits_with_main_s_status_after_its_output(tmp_path, monkeypatch,
                                                                   capsys):
    # run() freezes the objects before exiting (the interpreter's last collections skipped):
    # what the command wrote is whole and its status is main's
    import gc

    from PIL import Image

    from mvmpc.cli import run

    png = tmp_path / "profile.png"
    for argv, status in ((["network", "--plot", str(png)], 0), (["network", "--pf", "2"], 2)):
        monkeypatch.setattr(sys, "argv", ["mvmpc", *argv])
        try:
            with pytest.raises(SystemExit) as ended:
                run()
        finally:
            gc.unfreeze()  # this test process goes on collecting
        assert ended.value.code == status
    out = capsys.readouterr()
    assert "Losses (MW)" in out.out and out.err.startswith("mvmpc: error:")
    with Image.open(png) as im:
        im.load()
        assert im.size[0] > 100


def test_no_progress_leaves_stderr_to_the_errors(tmp_path, capsys):
    """``--no-progress`` (reproduce, compare, day, simulate, sweep): no bar on stderr."""
    from mvmpc.cli import build_parser

    argv = ["day", "--strategies", "no_control", "--hours-of-day", "0.05", "--start-h", "12"]
    assert main([*argv, "--out", str(tmp_path / "bar")]) == 0
    assert "day: " in capsys.readouterr().err  # the bar, by default
    assert main([*argv, "--out", str(tmp_path / "quiet"), "--no-progress"]) == 0
    assert capsys.readouterr().err == ""
    assert (tmp_path / "quiet" / "day_kpis.csv").is_file()
    parser = build_parser()
    for cmd in ("reproduce", "compare", "day", "sweep", "simulate"):
        extra = ["spec.yaml"] if cmd in ("sweep", "simulate") else []
        assert parser.parse_args([cmd, *extra, "--out", "x", "--no-progress"]).no_progress
