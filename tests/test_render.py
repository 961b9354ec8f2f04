"""Offscreen rendering, overlays, mp4 writing and the render errors (issue 3)."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from handover_sim.errors import FrameSizeError, GLUnavailableError, InvalidInputError, ShapeError, UnknownNameError
from handover_sim.sim.render import Overlay, Renderer, VideoWriter, render_scene_image, thin_path
from handover_sim.sim.scene import HandoverScene


@pytest.fixture(scope="module")
def scene():
    return HandoverScene()


@pytest.fixture(scope="module")
def renderer(scene):
    r = Renderer(scene, width=320, height=240)
    yield r
    r.close()


@pytest.mark.parametrize("camera", ["overview", "side", "handover", "robot_view"])
def test_frame_size_and_not_blank(renderer, camera):
    img = renderer.render(camera)
    assert img.shape == (240, 320, 3) and img.dtype == np.uint8
    # not blank: many distinct colours and real contrast (a failed GL context gives one colour)
    assert img.std() > 10
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 200


def test_cameras_differ(renderer):
    assert np.abs(renderer.render("overview").astype(int) - renderer.render("side").astype(int)).mean() > 5


def test_overlay_draws_spheres(scene, renderer):
    base = renderer.render("side")
    # a vertical line of spheres between robot and person, in front of the side camera
    pts = np.c_[np.full(20, 1.2), np.zeros(20), np.linspace(0.9, 1.5, 20)]
    pts[3] = np.nan  # unobserved rows are skipped
    img = renderer.render("side", overlays=[Overlay(pts, (1.0, 0.0, 0.0, 1.0), 0.03)])
    changed = np.any(img != base, axis=2)
    assert changed.sum() > 200
    red = (img[..., 0].astype(int) - img[..., 1] > 80) & changed
    assert red.sum() > 100


def test_overlay_path_draws_a_tube_like_touching_spheres(renderer):
    """A path through every 40th point covers what touching spheres on every point cover (the video
    draws its paths so, with fewer geoms): the capsules fill the gaps between the sparse points.
    The same sparse points as separate spheres (``path=False``) leave gaps (here 15 % of the dense
    line's pixels; the tube differs from it by 1 pixel of ~500), so the test fails if the capsules
    are not drawn; 2 % allows for antialiasing at the tube's rim."""
    s = np.linspace(0.0, 1.0, 401)
    pts = np.c_[np.full(s.size, 1.2), 0.3 * np.sin(3 * s), 0.9 + 0.6 * s]
    red = lambda img: (img[..., 0].astype(int) - img[..., 1] > 80)  # noqa: E731
    dense = red(renderer.render("side", overlays=[Overlay(pts, (1.0, 0.0, 0.0, 1.0), 0.02)]))
    tube = red(renderer.render("side", overlays=[Overlay(pts[::40], (1.0, 0.0, 0.0, 1.0), 0.02, path=True)]))
    dots = red(renderer.render("side", overlays=[Overlay(pts[::40], (1.0, 0.0, 0.0, 1.0), 0.02)]))
    assert dense.sum() > 300
    assert np.sum(dense != tube) < 0.02 * dense.sum()
    assert np.sum(dense & ~dots) > 0.08 * dense.sum()
    # coincident consecutive points and a single point draw a sphere, not a degenerate capsule
    for p in (np.repeat(pts[200:201], 3, axis=0), pts[200:201]):
        assert red(renderer.render("side", overlays=[Overlay(p, (1.0, 0.0, 0.0, 1.0), 0.03, path=True)])).sum() > 20


def test_thin_path_keeps_points_spacing_apart_and_both_ends():
    s = np.linspace(0.0, 1.0, 1001)
    pts = np.c_[s, np.zeros_like(s), np.zeros_like(s)]  # 1 mm apart
    pts[500] = np.nan
    out = thin_path(pts, 0.02)
    np.testing.assert_array_equal(out[0], pts[0])
    np.testing.assert_array_equal(out[-1], pts[-1])
    gaps = np.diff(out[:, 0])
    assert np.all(gaps[:-1] >= 0.02 - 1e-12) and np.all(gaps <= 0.021 + 1e-12) and len(out) in (50, 51)
    assert thin_path(pts[:2], 0.5).shape == (2, 3) and thin_path(pts[:0], 0.5).shape == (0, 3)
    with pytest.raises(ShapeError):
        thin_path(np.zeros((4, 2)), 0.02)
    for bad in (0.0, float("nan"), "2 cm"):
        with pytest.raises(InvalidInputError, match="spacing"):
            thin_path(pts, bad)


def test_overlay_validation():
    with pytest.raises(ShapeError):
        Overlay(np.zeros((4, 2)))
    with pytest.raises(InvalidInputError):
        Overlay(np.zeros((4, 3)), rgba=(1, 0, 0))
    with pytest.raises(InvalidInputError):
        Overlay(np.zeros((4, 3)), radius=-1)
    with pytest.raises(InvalidInputError, match="path"):
        Overlay(np.zeros((4, 3)), path="yes")


def test_unknown_camera_lists_cameras(renderer):
    with pytest.raises(UnknownNameError, match="overview") as e:
        renderer.render("top")
    assert {"overview", "side"} <= set(e.value.valid)


def test_frame_too_large_says_how_to_raise(scene):
    with pytest.raises(FrameSizeError, match="offwidth"):
        Renderer(scene, width=1920, height=1080)


def test_full_hd_buffer_720p(scene):
    with Renderer(scene, width=1280, height=720) as r:
        assert r.render("overview").shape == (720, 1280, 3)


def test_mp4_2s_written_and_readable(tmp_path, scene, renderer):
    import imageio.v2 as imageio

    scene.reset()
    out = tmp_path / "clip.mp4"
    with VideoWriter(out, fps=25) as vid:
        for _ in range(50):  # 2 s at 25 fps, 0.04 s of physics per frame
            scene.step(20)
            vid.write(renderer.render("overview"))
    assert out.exists() and not list(tmp_path.glob(".*tmp*"))
    rd = imageio.get_reader(str(out))
    frames = [f for f in rd]
    meta = rd.get_meta_data()
    rd.close()
    assert len(frames) == 50
    assert frames[0].shape == (240, 320, 3)
    assert meta["fps"] == pytest.approx(25)


def test_video_failure_leaves_no_file(tmp_path, renderer):
    out = tmp_path / "bad.mp4"
    with pytest.raises(ShapeError):
        with VideoWriter(out, fps=25) as vid:
            vid.write(renderer.render("overview"))
            vid.write(np.zeros((10, 10, 3), np.uint8))  # size change -> error
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_render_scene_image(tmp_path):
    import imageio.v2 as imageio

    out = render_scene_image(tmp_path / "scene.png", camera="side", width=640, height=480)
    img = imageio.imread(out)
    assert img.shape[:2] == (480, 640) and img.std() > 10
    with pytest.raises(InvalidInputError, match=r"must end in \.png, got .*scene\.jpg"):
        render_scene_image(tmp_path / "scene.jpg")  # a PNG under another name: refused before rendering
    assert not (tmp_path / "scene.jpg").exists()


def test_no_gl_gives_named_error():
    code = (
        "from handover_sim.sim.scene import HandoverScene\n"
        "from handover_sim.sim.render import Renderer\n"
        "from handover_sim.errors import GLUnavailableError\n"
        "try:\n"
        "    Renderer(HandoverScene())\n"
        "except GLUnavailableError as e:\n"
        "    print('GLUnavailableError:', e)\n"
    )
    env = dict(os.environ, MUJOCO_GL="disable")
    res = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert "GLUnavailableError:" in res.stdout
    assert "MUJOCO_GL" in res.stdout and "libegl1" in res.stdout
    assert GLUnavailableError.__name__ in res.stdout
