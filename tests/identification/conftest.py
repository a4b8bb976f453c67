"""Fixtures for the identification tests: a known linear plant and configs matching it."""

from __future__ import annotations

from collections.abc import Callable

import pytest
from linear_test_plant import LinearSystem, LinearTestPlant, hook_set_p_ref, random_system

from mvmpc.identification import IdentificationConfig

M_TEST = 40


@pytest.fixture(scope="session")
def system() -> LinearSystem:
    # t0 != 0 checks that experiments use the plant's absolute clock.
    return random_system(seed=0, ny=3, nu=2, ndg=2, sampling_time_s=2.0, t0_s=10.0)


@pytest.fixture(scope="session")
def make_plant(system: LinearSystem) -> Callable[[], LinearTestPlant]:
    return lambda: LinearTestPlant(system)


@pytest.fixture(scope="session")
def config(system: LinearSystem) -> IdentificationConfig:
    return IdentificationConfig(
        output_buses=system.buses,
        manipulated_dgs=system.manipulated_dgs,
        disturbance_dgs=system.disturbance_dgs,
        dg_rating_mva=dict(zip(system.disturbance_dgs, system.rating_mva.tolist(), strict=True)),
        sampling_time_s=system.sampling_time_s,
        M=M_TEST,
        n_settle=3,
        n_extra=5,
        prbs_n_samples=1500,
        prbs_hold=3,
        noise_std_vm_pu=1e-4,
        set_p_ref=hook_set_p_ref,
    )
