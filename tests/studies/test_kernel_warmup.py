"""The child of :func:`mvmpc.studies.kernel_warmup.compile_beside` fills numba's cache, and the
process that forked it loads those kernels from there instead of compiling them."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

SCRIPT = r"""
import json, sys
from mvmpc.control.opf import opf_references
from mvmpc.control.qp import _residual_kernel, _screen_kernel
from mvmpc.network import benchmark_net, control_setup
from mvmpc.network.powerflow import fixed_point_iteration
from mvmpc.report.fork_split import wait_child
from mvmpc.studies.kernel_warmup import compile_beside, _small_qp

net, setup = benchmark_net("7am"), control_setup()
pid = compile_beside(net, setup)
child_ok = pid is not None and wait_child(pid, 300.0)
opf_references(net, setup)
_small_qp()
again = compile_beside(net, setup)  # this process has the kernels now
stats = {name: [sum(f.stats.cache_hits.values()), sum(f.stats.cache_misses.values())]
         for name, f in (("power flow", fixed_point_iteration), ("QP residual", _residual_kernel),
                         ("QP screen", _screen_kernel))}
print(json.dumps({"child_ok": child_ok, "again": again, "stats": stats}))
"""


@pytest.mark.slow  # a fresh process compiling the kernels into an empty cache: ~10 s
def test_the_parent_loads_what_the_child_compiled(tmp_path):
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba")}  # empty: nothing compiled
    proc = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True,
                          env=env, timeout=600, check=False)
    assert proc.returncode == 0, proc.stderr[-3000:]
    got = json.loads(proc.stdout.strip().splitlines()[-1])
    assert got["child_ok"] is True
    assert got["again"] is None
    # every kernel came from the cache the child wrote: hits, and not one miss (a compile)
    for name, (hits, misses) in got["stats"].items():
        assert hits >= 1 and misses == 0, (name, hits, misses)
