"""Fixtures and hooks shared by every test directory.

* ``chromium``: the headless browser of the HTML-report tests (:class:`Chromium`), found on the
  PATH or at ``$MVMPC_CHROMIUM``; the test is skipped without one.
* ``plotly_figures``: the plotly figures of an HTML page, decoded from their JSON (what plotly
  writes depends on whether orjson is installed: compare values, never bytes).
* ``synthetic_frame``: a closed-loop run's time series in the recorder's format, for the
  figure and report writers.
* ``MVMPC_NO_SKIP=1`` (set by ``.ci/run``) turns every skip into a failure, so a CI run cannot
  pass with the browser test or a solver cross-check silently left out.
* The suite runs on two xdist workers, each test file on one of them (pyproject.toml's
  ``addopts``): a module fixture is computed once; session fixtures and the content caches
  once per worker. No test may rely on another file's tests having run.
* Files with an end-to-end (``slow``) test are collected first, then the others by number of
  tests (:func:`pytest_collection_modifyitems`; each file's tests keep their order), and xdist
  hands the files out in that order (``--no-loadscope-reorder``): the long files start early and
  the run ends on short ones, instead of xdist's order by number of tests, which left the
  few-test end-to-end files for last and one worker idle while the other finished them.
* SimBench's CSV database is read once per test process (:func:`_simbench_read_once`): every
  ``simbench.get_simbench_net(code)`` returns a deep copy of the first read of ``code``. The
  files that read ``1-MV-rural--0-sw`` (:data:`SHARED_SCOPES`) are one xdist work unit, run
  one after the other on one worker, so the 7-8 s read happens once, not on both workers
  (:func:`pytest_xdist_make_scheduler`; every other file is its own unit, as ``loadfile``).
* Every test has its own empty result store (``$MVMPC_CACHE_DIR``, :func:`_own_result_store`),
  so that no test reads what an earlier one, or an earlier run of the suite, stored, and none
  writes into the user's ``~/.cache/mvmpc``; the processes a test starts inherit it.
* One BLAS/OpenMP thread per test process (:data:`THREAD_ENV`, unless set in the environment),
  as mvmpc.studies.parallel gives its workers: the xdist workers are the parallelism, and a
  BLAS pool in each only oversubscribes the cores (the year screen's products took 2.2x the wall
  and CPU time with OpenBLAS' two threads per worker on the 2-core machine). Set here, before
  numpy is imported, so the xdist workers and every process a test starts inherit it.
"""

from __future__ import annotations

import copy
import functools
import importlib.util
import json
import os
import re
import shutil
import signal
import subprocess
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Any

import pytest

#: The numerical libraries' thread pools: one thread per test process (module docstring).
THREAD_ENV = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
for _name in THREAD_ENV:
    os.environ.setdefault(_name, "1")

#: Environment variable that makes every skipped test fail (CI sets it).
NO_SKIP_ENV = "MVMPC_NO_SKIP"
#: Environment variable naming the Chromium (or Chrome) binary for the browser tests.
CHROMIUM_ENV = "MVMPC_CHROMIUM"

CHROMIUM_FLAGS = (
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", "--disable-quic",
    "--no-first-run", "--disable-background-networking", "--disable-component-update",
    "--disable-sync", "--disable-extensions", "--hide-scrollbars",
)
"""Flags for a headless run on a machine without network access or a display."""


#: Test files that share one xdist work unit (they read the same SimBench net; module docstring).
SHARED_SCOPES: dict[str, str] = dict.fromkeys((
    "tests/bench/test_bench_screen.py",
    "tests/network/test_dg_choice.py",
    "tests/network/test_sources.py",
    "tests/scenarios/test_simbench_profiles.py",
    "tests/studies/test_day_net.py",
    "tests/studies/test_screen.py",
    "tests/studies/test_sweep_net.py",
    "tests/test_bad_inputs.py",
), "simbench:1-MV-rural--0-sw")


@pytest.hookimpl(tryfirst=True, optionalhook=True)
def pytest_xdist_make_scheduler(config: pytest.Config, log: Any) -> Any:
    """``--dist loadfile`` with the files of :data:`SHARED_SCOPES` in one work unit; any other
    ``--dist`` mode is xdist's own."""
    if config.getvalue("dist") != "loadfile":
        return None
    from xdist.scheduler import LoadFileScheduling

    class SharedFileScheduling(LoadFileScheduling):
        def _split_scope(self, nodeid: str) -> str:
            path = super()._split_scope(nodeid)
            return SHARED_SCOPES.get(path, path)

    return SharedFileScheduling(config, log)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Files with a ``slow`` test first, then by number of tests (module docstring); stable, and
    each file's tests stay in their order."""
    by_file: dict[Path, list[pytest.Item]] = {}
    for item in items:
        by_file.setdefault(item.path, []).append(item)
    slow = {p for p, its in by_file.items() if any(i.get_closest_marker("slow") for i in its)}
    order = sorted(by_file, key=lambda p: (p not in slow, -len(by_file[p])))
    items[:] = [item for p in order for item in by_file[p]]


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo[Any]):
    outcome = yield
    report = outcome.get_result()
    if os.environ.get(NO_SKIP_ENV) == "1" and report.skipped and not hasattr(report, "wasxfail"):
        reason = report.longrepr[2] if isinstance(report.longrepr, tuple) else report.longrepr
        report.outcome = "failed"
        report.longrepr = (f"{item.nodeid} was skipped ({reason}) but {NO_SKIP_ENV}=1 requires "
                           "every test to run: install what it needs (README, 'Tests')")


@pytest.fixture(autouse=True)
def _own_result_store(tmp_path_factory: pytest.TempPathFactory,
                      monkeypatch: pytest.MonkeyPatch) -> None:
    """``$MVMPC_CACHE_DIR``: an empty folder of this test's own (module docstring)."""
    monkeypatch.setenv("MVMPC_CACHE_DIR", str(tmp_path_factory.mktemp("result-store")))


@pytest.fixture(scope="session", autouse=True)
def _simbench_read_once() -> Iterator[None]:
    """``simbench.get_simbench_net(code)`` reads the whole CSV database, profiles included
    (7-9 s here, for a net that deep-copies in 0.02 s): in this test process each code is read
    once and every call gets a deep copy of that read, the same tables as a fresh read.
    Calls with other arguments go to simbench unchanged."""
    try:
        import simbench
    except ImportError:  # the tests that need it fail or skip on their own
        yield
        return
    real = simbench.get_simbench_net
    read: dict[str, Any] = {}

    @functools.wraps(real)
    def get_simbench_net(sb_code_info, *args, **kwargs):
        if args or kwargs or not isinstance(sb_code_info, str):
            return real(sb_code_info, *args, **kwargs)
        if sb_code_info not in read:
            read[sb_code_info] = real(sb_code_info)
        return copy.deepcopy(read[sb_code_info])

    simbench.get_simbench_net = get_simbench_net
    try:
        yield
    finally:
        simbench.get_simbench_net = real


def chromium_binary() -> str | None:
    """``$MVMPC_CHROMIUM``, else chromium / chromium-browser / google-chrome on the PATH, else
    Debian's ``/usr/bin/chromium``; None when there is none."""
    env = os.environ.get(CHROMIUM_ENV)
    if env:
        return env
    for name in ("chromium", "chromium-browser", "google-chrome"):
        found = shutil.which(name)
        if found:
            return found
    return "/usr/bin/chromium" if Path("/usr/bin/chromium").is_file() else None


@dataclass(frozen=True)
class Chromium:
    """A headless Chromium: :meth:`run` starts it once with a fresh profile."""

    binary: str

    def run(self, profile: Path, args: list[str], timeout_s: float = 90.0,
            ) -> tuple[int, str, str]:
        """(return code, stdout, stderr) of one headless run with ``args`` (the page URL last).

        The profile folder is new for each run; a run that does not end within ``timeout_s`` is
        killed with its whole process group and fails the test."""
        cmd = [self.binary, *CHROMIUM_FLAGS, f"--user-data-dir={profile}",
               "--virtual-time-budget=10000", *args]
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                start_new_session=True)
        try:
            out, err = proc.communicate(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.communicate()
            pytest.fail(f"chromium did not finish within {timeout_s} s: {' '.join(cmd)}")
        return proc.returncode, out.decode("utf-8", "replace"), err.decode("utf-8", "replace")


@pytest.fixture(scope="session")
def chromium() -> Chromium:
    """The browser of the HTML-report tests; skips the test when there is none."""
    binary = chromium_binary()
    if binary is None:
        pytest.skip(f"no chromium binary for the browser test (Debian: apt-get install "
                    f"chromium; or set {CHROMIUM_ENV}=/path/to/chrome)")
    return Chromium(binary)


_NEW_PLOT = re.compile(r'Plotly\.newPlot\(\s*"([^"]+)",\s*')


def decode_plotly_figures(page: str) -> dict[str, dict[str, Any]]:
    """The plotly figures of an HTML page: div id -> ``{"data": [...], "layout": {...}}``,
    decoded from the JSON arguments of each ``Plotly.newPlot`` call, in page order."""
    dec = json.JSONDecoder()
    out: dict[str, dict[str, Any]] = {}
    for m in _NEW_PLOT.finditer(page):
        data, end = dec.raw_decode(page, m.end())
        end = page.index(",", end) + 1
        while page[end].isspace():
            end += 1
        layout, _ = dec.raw_decode(page, end)
        out[m.group(1)] = {"data": data, "layout": layout}
    return out


@pytest.fixture(scope="session")
def plotly_figures() -> Callable[[str], dict[str, dict[str, Any]]]:
    """:func:`decode_plotly_figures`."""
    return decode_plotly_figures


EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def load_example_script(name: str) -> ModuleType:
    """The example script ``examples/<name>.py`` as a module, loaded from its path (the
    examples folder is not a package and is never put on ``sys.path``)."""
    path = EXAMPLES / f"{name}.py"
    spec = importlib.util.spec_from_file_location(f"mvmpc_examples_{name}", path)
    if spec is None or spec.loader is None:
        raise ImportError(f"cannot load {path}")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="session")
def make_nets() -> ModuleType:
    """``examples/make_nets.py`` (the builders of the checked-in example nets)."""
    return load_example_script("make_nets")


@pytest.fixture(scope="session")
def synthetic_frame() -> Callable[..., Any]:
    """``synthetic_frame(t_end=300.0, tap_moves=False)``: a closed-loop run in the recorder's
    format (every bus N01..N32, 8 DGs, 1-s samples, the paper's controlled nodes' references),
    for the writers of figures and reports."""
    return _synthetic_frame


def _synthetic_frame(t_end: float = 300.0, tap_moves: bool = False) -> Any:
    """See the ``synthetic_frame`` fixture."""
    import numpy as np
    import pandas as pd

    from mvmpc.network import control_setup

    t = np.arange(0.0, t_end + 1.0, 1.0)
    ctrl = t % 2 == 0
    d: dict[str, np.ndarray] = {"t_s": t}
    for k in range(1, 33):
        d[f"vm_pu:N{k:02d}"] = 1.0 + 0.003 * (k % 12) + 0.004 * np.exp(-t / 60.0)
    d["vm_pu:N18"] = 1.095 + 0.012 * np.exp(-t / 40.0)
    for k in range(1, 9):
        d[f"p_mw:DG{k}"] = np.full_like(t, 0.5 + 0.5 * k)
    for k in range(1, 9):
        d[f"q_mvar:DG{k}"] = -0.1 * k * (1.0 - np.exp(-t / 30.0)) if k >= 4 else np.zeros_like(t)
    for k in range(1, 9):
        pf = np.where(ctrl, 0.9 + 0.05 * np.cos(t / 50.0 + k), np.nan)
        d[f"pf_ref:DG{k}"] = pd.Series(pf).ffill().to_numpy() if k >= 4 else np.ones_like(t)
    d["tap_pos"] = np.where((t > 150) & tap_moves, -2, -3)
    d["eps1"] = np.where(ctrl, 0.0, np.nan)
    d["eps2"] = np.where(ctrl, np.maximum(0.0, d["vm_pu:N18"] - 1.1), np.nan)
    d["qp_status"] = np.where(ctrl, 0.0, np.nan)
    d["qp_time_s"] = np.where(ctrl, 2e-5, np.nan)
    d["step_time_s"] = np.full_like(t, 1e-4)
    for i, n in enumerate(control_setup().controlled_nodes):
        d[f"v_ref:{n}"] = np.full_like(t, 1.0 + 0.009 * i)
    return pd.DataFrame(d)
