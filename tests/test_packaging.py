"""The package as a user installs it: the core sets no environment variable, the simulator wing
chooses EGL only when the user has not chosen, and a built wheel carries its MJCF and renders the
scene from a folder outside the checkout."""

import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _python(code: str, *, env_gl: str | None, cwd: Path | None = None, pythonpath: str | None = None):
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYTHONPATH")}
    if env_gl is not None:
        env["MUJOCO_GL"] = env_gl
    if pythonpath is not None:
        env["PYTHONPATH"] = pythonpath
    return subprocess.run([sys.executable, "-c", code], env=env, cwd=cwd, capture_output=True, text=True,
                          timeout=300)


def test_importing_the_core_sets_no_environment_variable():
    code = ("import os; before = dict(os.environ); import handover_sim, handover_sim.promp, handover_sim.cli; "
            "import sys; assert 'mujoco' not in sys.modules, 'the core imported mujoco'; "
            "print(sorted(set(os.environ.items()) ^ set(before.items())))")
    r = _python(code, env_gl=None)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]"


@pytest.mark.parametrize("preset, expected", [(None, "egl"), ("glfw", "glfw")])
def test_the_simulator_chooses_egl_only_when_unset(preset, expected):
    r = _python("import os, handover_sim.sim.scene; print(os.environ['MUJOCO_GL'])", env_gl=preset)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == expected


@pytest.mark.slow
def test_a_built_wheel_carries_the_mjcf_and_renders_elsewhere(tmp_path):
    dist = tmp_path / "dist"
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--quiet", "-w", str(dist), str(ROOT)],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    (wheel,) = dist.glob("handover_sim-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    for f in ("scene.xml", "iiwa14.xml", "gripper.xml", "human.xml", "cup.xml", "README.md"):
        assert f"handover_sim/sim/assets/{f}" in names, f
    # install the wheel alone into a folder (the dependencies come from this environment) and run
    # the command from another folder: only the wheel's files can be found there
    site = tmp_path / "site"
    r = subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "--quiet", "--target", str(site),
                        str(wheel)], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    code = ("import sys, handover_sim; from handover_sim.cli import main; "
            "print(handover_sim.__file__); sys.exit(main(['render-scene', '--out', 'scene.png', "
            "'--width', '320', '--height', '240']))")
    r = _python(code, env_gl=None, cwd=elsewhere, pythonpath=str(site))
    assert r.returncode == 0, r.stdout + r.stderr
    assert r.stdout.splitlines()[0].startswith(str(site))
    assert (elsewhere / "scene.png").stat().st_size > 1000
