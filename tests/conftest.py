"""Test configuration. The rendering backend is chosen by the package, as for a user:
``handover_sim.sim`` selects EGL when ``MUJOCO_GL`` is unset (tests/test_packaging.py checks that).
It is imported here, before any test module imports mujoco directly."""

import handover_sim.sim  # noqa: F401
