"""Fill numba's on-disk cache before the test workers start (``tests/conftest.py`` runs this
file twice, side by side, when the suite runs on xdist workers).

On a fresh clone nothing is compiled yet, and every process of the suite that reaches a kernel
before some other process has cached it compiles it again: the two xdist workers, the fresh
processes of the bench tests, the fork server's and Dask's workers. Two processes, one per part
below, compile the kernels once instead, in about 21 s side by side; the tests then load them.
Measured on the 2-core machine, wall time of the whole suite from an empty cache: 292 s
without this, 272 s with it (about 220 s from a full cache).

Usage: ``python numba_warmup.py plant|rest``. A failure here is harmless: a kernel left out is
compiled by the first test that needs it, as without this file.
"""

from __future__ import annotations

import sys


def plant() -> None:
    """The RMS plant's kernels (the identification's step experiments), then the paper MPC's
    QP and the losses in a short closed loop."""
    import dataclasses

    from mvmpc.control.opf import opf_references
    from mvmpc.identification.run import identify_benchmark
    from mvmpc.network import benchmark_net, control_setup
    from mvmpc.scenarios.closed_loop import run_closed_loop
    from mvmpc.studies.reproduce import ReproductionPlan

    setup = control_setup()
    model = identify_benchmark("7am", setup=setup, validate=False).model
    spec = dataclasses.replace(ReproductionPlan().specs()[1], duration_s=20.0)
    run_closed_loop(spec, model, setup, references=opf_references(benchmark_net("7am"), setup))


def rest() -> None:
    """pandapower's power flow, the OPF, the quasi-static plant and mvmpc's own MPC (which needs
    no identified model) in a short quasi-static closed loop."""
    import dataclasses

    import pandapower as pp

    from mvmpc.control.opf import opf_references
    from mvmpc.control.voltage_mpc_controller import VoltageMPCController
    from mvmpc.network import benchmark_net, control_setup
    from mvmpc.network.sensitivity import NetworkLinearisation
    from mvmpc.scenarios.closed_loop import run_controller
    from mvmpc.studies.reproduce import ReproductionPlan

    setup = control_setup()
    net = benchmark_net("7am")
    pp.runpp(net)
    refs = opf_references(net, setup)
    spec = dataclasses.replace(ReproductionPlan().specs()[1], duration_s=20.0,
                               plant_kind="quasi_static")
    run_controller(spec, VoltageMPCController(NetworkLinearisation(net), setup), setup,
                   references=refs)


if __name__ == "__main__":
    {"plant": plant, "rest": rest}[sys.argv[1]]()
