"""Bad sweep files: ``mvmpc sweep`` prints one line naming the file and the field, exits 2.

The corpus under ``tests/bad_inputs/sweeps/`` is written by its ``make_sweep_corpus.py``;
its ``cases.json`` says what each message must contain.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from mvmpc.cli import main

CORPUS = Path(__file__).resolve().parents[1] / "bad_inputs" / "sweeps"
CASES = json.loads((CORPUS / "cases.json").read_text(encoding="utf-8"))


def test_corpus_is_complete():
    assert len(CASES) >= 25
    for case in CASES:
        assert (CORPUS / case["file"]).is_file(), case["file"]


@pytest.mark.parametrize("case", CASES, ids=[c["file"] for c in CASES])
def test_bad_sweep_file_is_one_line_user_error(case, tmp_path, capsys):
    out = tmp_path / "out"
    code = main(["sweep", str(CORPUS / case["file"]), "--out", str(out), "--no-progress"])
    err = capsys.readouterr().err
    assert code == 2, err
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("mvmpc: error: ")
    for fragment in case["expect"]:
        assert fragment in lines[0], (fragment, lines[0])
    assert not out.exists()  # nothing written for a bad file


@pytest.mark.parametrize(("extra", "fragment"), [
    (["--workers", "0"], "--workers must be an integer >= 1"),
    (["--workers", "2", "--scheduler", "tcp://127.0.0.1:1"], "exclude each other"),
])
def test_bad_options(extra, fragment, tmp_path, capsys):
    spec = Path(__file__).resolve().parents[2] / "examples" / "sweep" / "small.yaml"
    code = main(["sweep", str(spec), "--out", str(tmp_path / "o"), *extra])
    err = capsys.readouterr().err
    assert code == 2 and fragment in err and len(err.strip().splitlines()) == 1
