"""Test configuration: headless rendering must be selected before mujoco is first imported."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
