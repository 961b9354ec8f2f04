"""The MuJoCo wing: scene, scripted human, teacher, controller, episode runner, rendering.

Knows nothing of ProMPs. Every module of the project that imports mujoco or dm_control lives in
this package, so this is the one place that chooses the rendering backend: headless rendering needs
``MUJOCO_GL`` set before mujoco is first imported, and if the caller has not chosen one, EGL (Mesa's
software EGL works without a GPU) is selected here, before any submodule imports mujoco.
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
