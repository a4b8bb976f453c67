"""Atomic writes leave their files with the mode ``open()`` gives a new file (0666 less the
umask), not ``mkstemp``'s 0600: a results folder is readable by whoever may read its CSVs."""

from __future__ import annotations

import os
import stat

import numpy as np

from mvmpc.atomic_files import temp_beside
from mvmpc.identification.model import ImpulseResponseModel
from mvmpc.scenarios.provenance import write_json_atomic


def _mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


def test_json_and_model_files_have_the_mode_of_a_plain_file(tmp_path):
    plain = tmp_path / "plain.csv"
    plain.write_text("a\n", encoding="utf-8")  # the reference: what open() makes here
    write_json_atomic(tmp_path / "summary.json", {"x": 1})
    model = ImpulseResponseModel(g=np.zeros((3, 2, 1)), gamma=np.zeros((3, 2, 0)),
                                 sampling_time_s=2.0, output_names=["N1", "N2"],
                                 input_names=["pf_ref:DG4"])
    model.save(tmp_path / "model.npz")
    for name in ("summary.json", "model.npz"):
        assert _mode(tmp_path / name) == _mode(plain), name
    # nothing left behind but the three files
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model.npz", "plain.csv",
                                                          "summary.json"]


def test_temporary_files_are_new_and_distinct(tmp_path):
    target = tmp_path / "out.json"
    fds = [temp_beside(target) for _ in range(20)]
    names = {p for _, p in fds}
    assert len(names) == 20
    for fd, p in fds:
        os.close(fd)
        assert p.parent == tmp_path and p.name.startswith(".out.json.") and p.stat().st_size == 0


def test_a_failed_write_keeps_the_old_content_and_leaves_no_temporary_file(tmp_path):
    import pytest

    from mvmpc.atomic_files import write_atomic, write_bytes_atomic

    target = tmp_path / "table.csv"
    write_bytes_atomic(target, b"old\n")

    def half(p):
        p.write_bytes(b"ne")
        raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        write_atomic(target, half)
    assert target.read_bytes() == b"old\n"
    assert [p.name for p in tmp_path.iterdir()] == ["table.csv"]
    # durable or not, a successful write replaces the content; the model loads back
    for durable in (False, True):
        write_atomic(target, lambda p, d=durable: p.write_text(f"new {d}\n"), durable=durable)
        assert target.read_text() == f"new {durable}\n"
    model = ImpulseResponseModel(g=np.ones((3, 2, 1)), gamma=np.zeros((3, 2, 0)),
                                 sampling_time_s=2.0, output_names=["N1", "N2"],
                                 input_names=["pf_ref:DG4"])
    back = ImpulseResponseModel.load(model.save(tmp_path / "m.npz"))
    assert np.array_equal(back.g, model.g) and (tmp_path / "m.npz").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.npz", "table.csv"]
