"""``run_split``: the child's share runs in another process, every outcome is this process's,
and a failed or hung child's share is run again here."""

from __future__ import annotations

import os
import time

import pytest

from mvmpc.report.fork_split import halves, run_each, run_split


def _writer(path, fail=False, hang_in_child=False, parent=None):
    def task():
        if hang_in_child and os.getpid() != parent:
            time.sleep(30)
        path.write_text(str(os.getpid()))
        if fail:
            raise ValueError(path.name)
    return task


def test_halves_balance_the_costs():
    assert halves([3.0, 1.0, 1.0, 1.0]) == ([0], [1, 2, 3])
    assert halves([1.0] * 5) == ([0, 2, 4], [1, 3])
    assert halves([]) == ([], [])


def test_run_each_runs_every_task_after_a_failure(tmp_path):
    tasks = [_writer(tmp_path / "a", fail=True), _writer(tmp_path / "b")]
    out = run_each(tasks)
    assert isinstance(out[0], ValueError) and out[1] is None
    assert (tmp_path / "a").exists() and (tmp_path / "b").exists()


@pytest.mark.skipif(not hasattr(os, "fork"), reason="no os.fork")
def test_the_childs_share_runs_in_another_process(tmp_path):
    paths = [tmp_path / f"t{i}" for i in range(6)]
    assert run_split([_writer(p) for p in paths]) == [None] * 6
    pids = {int(p.read_text()) for p in paths}
    assert len(pids) == 2 and os.getpid() in pids


def test_few_tasks_run_here(tmp_path):
    paths = [tmp_path / f"t{i}" for i in range(3)]
    assert run_split([_writer(p) for p in paths], min_tasks=4) == [None] * 3
    assert {int(p.read_text()) for p in paths} == {os.getpid()}


@pytest.mark.skipif(not hasattr(os, "fork"), reason="no os.fork")
def test_a_failing_childs_share_is_run_again_here_and_its_error_returned(tmp_path):
    paths = [tmp_path / f"t{i}" for i in range(4)]
    # costs put task 0 alone in this process's share, 1-3 in the child's; task 2 fails
    tasks = [_writer(p, fail=i == 2) for i, p in enumerate(paths)]
    out = run_split(tasks, [3.0, 1.0, 1.0, 1.0])
    assert [type(e) for e in out] == [type(None), type(None), ValueError, type(None)]
    assert {int(p.read_text()) for p in paths} == {os.getpid()}  # this process ran 1-3 again


@pytest.mark.skipif(not hasattr(os, "fork"), reason="no os.fork")
def test_a_hung_child_is_killed_and_its_share_run_here(tmp_path):
    paths = [tmp_path / f"t{i}" for i in range(4)]
    tasks = [_writer(p, hang_in_child=True, parent=os.getpid()) for p in paths]
    t0 = time.monotonic()
    assert run_split(tasks, timeout_s=0.5) == [None] * 4
    assert time.monotonic() - t0 < 10
    assert {int(p.read_text()) for p in paths} == {os.getpid()}


def test_children_report_each_batch_and_close_ends_the_hung_ones(tmp_path):
    from mvmpc.report.fork_split import Children

    parent = os.getpid()
    kids = Children()
    kids.start([_writer(tmp_path / "a")], "a")
    kids.start([_writer(tmp_path / "b", fail=True)], "b")
    assert kids.payloads() == ["a", "b"]
    assert kids.collect() == [("a", True), ("b", False)]
    assert kids.payloads() == [] and kids.collect() == []
    # both ran in another process
    assert {int((tmp_path / n).read_text()) for n in "ab"} != {parent}
    kids.start([_writer(tmp_path / "c", hang_in_child=True, parent=parent)], "c")
    t0 = time.monotonic()
    kids.close()
    assert time.monotonic() - t0 < 10 and not (tmp_path / "c").exists()
    assert kids.collect() == []
