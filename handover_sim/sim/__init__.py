"""The MuJoCo wing: scene, scripted human, teacher, controller, episode runner, rendering.

Knows nothing of ProMPs. Headless rendering needs ``MUJOCO_GL`` set before mujoco is first
imported; if the caller has not chosen a backend, EGL (Mesa's software EGL works without a GPU)
is selected here, before any submodule imports mujoco.
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
