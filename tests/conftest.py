"""Test configuration. The rendering backend is chosen by the package, as for a user:
``handover_sim.sim`` selects EGL when ``MUJOCO_GL`` is unset (tests/test_packaging.py checks that).
It is imported here, before any test module imports mujoco directly."""

import handover_sim.sim  # noqa: F401


import numpy as np  # noqa: E402
import pytest  # noqa: E402


@pytest.fixture(scope="session")
def seed2_demos():
    """10 demonstrations of the seed-2 generator (the policy tests' data; made once per session)."""
    from handover_sim.demos import make_demos

    return make_demos(n=10, seed=2, progress=False)


@pytest.fixture(scope="session")
def seed0_demos12():
    """12 demonstrations of the seed-0 generator (the LOOCV's and the tracker's closed-loop tests;
    made once per session). They span the same 2-5 s durations and handover box as the default 22
    (Latin hypercube)."""
    from handover_sim.demos import make_demos

    return make_demos(n=12, seed=0, progress=False)


@pytest.fixture(scope="session")
def seed2_model(seed2_demos):
    """The hand-set interaction model on demos 1-9 of ``seed2_demos`` (demo 0 held out), 3 EM
    iterations; tests must not change it."""
    from handover_sim.policy import fit_interaction_model
    from handover_sim.policy.model import HAND_SET_COV_PRIOR, HAND_SET_NOISE_STD

    train = list(seed2_demos)[1:]
    return fit_interaction_model([d.trajectory() for d in train], seed2_demos.dt,
                                 cup_offsets=np.array([d.cup_place - d.place for d in train]),
                                 noise_std=HAND_SET_NOISE_STD, cov_prior=HAND_SET_COV_PRIOR, max_iter=3)
