"""Offscreen rendering of the handover scene, overlays, and mp4 video.

Headless rendering uses ``MUJOCO_GL=egl`` (set in :mod:`handover_sim.sim` before mujoco is
imported); Mesa's software EGL works without a GPU. Frames are ``(H, W, 3) uint8``.

Example
-------
>>> from handover_sim.sim.scene import HandoverScene
>>> from handover_sim.sim.render import Renderer, Overlay, VideoWriter
>>> scene = HandoverScene()
>>> with Renderer(scene, width=640, height=480) as r, VideoWriter("out.mp4", fps=25) as vid:
...     for k in range(50):
...         scene.step(20)
...         vid.write(r.render("overview", overlays=[Overlay(points, (0, 1, 0, 0.6), 0.01)]))
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np

from handover_sim._io import atomic_path
from handover_sim.errors import (
    FrameSizeError,
    GLUnavailableError,
    InvalidInputError,
    RenderError,
    ShapeError,
    UnknownNameError,
)

__all__ = ["Overlay", "Renderer", "VideoWriter", "render_scene_image", "thin_path"]

_GL_HINT = (
    "set MUJOCO_GL=egl (headless; on Debian install libegl1, libegl-mesa0 and libgl1-mesa-dri) or "
    "MUJOCO_GL=osmesa (libosmesa6) before mujoco is first imported; MUJOCO_GL is now {!r}"
)


def _backend_in_use() -> str:
    """The GL backend mujoco chose when it was first imported (it reads MUJOCO_GL only then)."""
    try:
        from mujoco.rendering.classic import gl_context
    except ImportError:  # other mujoco layouts
        return "unknown"
    ctx = getattr(gl_context, "GLContext", None)
    if ctx is None:
        return "none (rendering disabled or its library failed to load)"
    mod = ctx.__module__
    gl = getattr(gl_context, "_MUJOCO_GL", "")
    hint = " - mujoco was imported before MUJOCO_GL was set" if mod.endswith("glfw") and gl == "" else ""
    return f"{mod}{hint}"


@dataclass(frozen=True)
class Overlay:
    """Points drawn as small spheres in the rendered scene, or a path drawn as a tube through them.

    Parameters
    ----------
    points : array (n, 3)
        World positions (m). Rows with NaN (unobserved) are skipped.
    rgba : sequence of 4 floats in [0, 1]
        Colour and opacity.
    radius : float
        Sphere (tube) radius (m), > 0.
    path : bool
        Draw a tube through the points in their order (a capsule from each point to the next; a
        single point is a sphere) instead of one sphere per point. A path needs far fewer points
        than a row of touching spheres for the same look (`thin_path`), and with Mesa's software
        renderer every geom adds to the frame's cost (640x480: about 30 ms of CPU without
        overlays, 130 ms with 600 spheres; ``scripts/bench_sim.py`` prints it).
    """

    points: np.ndarray
    rgba: tuple[float, float, float, float] = (0.1, 0.9, 0.1, 0.8)
    radius: float = 0.01
    path: bool = False
    _pts: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        try:
            p = np.array(self.points, dtype=float)
        except (TypeError, ValueError) as exc:
            raise InvalidInputError(f"Overlay points: expected a float array (n, 3), got {self.points!r}") from exc
        if p.ndim != 2 or p.shape[1] != 3:
            raise ShapeError(f"Overlay points: expected shape (n, 3), got {p.shape}")
        rgba = np.array(self.rgba, dtype=float)
        if rgba.shape != (4,) or not np.all((rgba >= 0) & (rgba <= 1)):
            raise InvalidInputError(f"Overlay rgba: expected 4 floats in [0, 1], got {self.rgba!r}")
        r = float(self.radius)
        if not (np.isfinite(r) and r > 0):
            raise InvalidInputError(f"Overlay radius: expected a positive finite float (m), got {self.radius!r}")
        object.__setattr__(self, "_pts", p[np.all(np.isfinite(p), axis=1)])
        object.__setattr__(self, "rgba", tuple(float(v) for v in rgba))
        object.__setattr__(self, "radius", r)
        if not isinstance(self.path, (bool, np.bool_)):
            raise InvalidInputError(f"Overlay path: expected a bool, got {self.path!r}")
        object.__setattr__(self, "path", bool(self.path))


def thin_path(points, spacing: float) -> np.ndarray:
    """The points of a path (n, 3) kept at least ``spacing`` (m) apart along it: the first, each
    next one at least ``spacing`` from the last kept, and the last; rows with NaN are dropped.
    A tube (``Overlay(path=True)``) through them looks as one through every point wherever the
    path bends on a radius much larger than ``spacing`` (a chord of length c departs from an arc
    of radius R by c^2 / 8R: 0.1 mm at c = 2 cm, R = 0.5 m), with fewer geoms to render."""
    p = np.asarray(points, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ShapeError(f"thin_path points: expected shape (n, 3), got {p.shape}")
    try:
        ok = bool(np.isfinite(spacing) and spacing > 0)
    except TypeError:
        ok = False
    if not ok:
        raise InvalidInputError(f"thin_path spacing: expected a positive finite float (m), got {spacing!r}")
    p = p[np.all(np.isfinite(p), axis=1)]
    if len(p) < 3:
        return p
    keep = [0]
    for k in range(1, len(p) - 1):
        if np.sum((p[k] - p[keep[-1]]) ** 2) >= spacing * spacing:
            keep.append(k)
    keep.append(len(p) - 1)
    return p[keep]


class Renderer:
    """Offscreen renderer of a :class:`~handover_sim.sim.scene.HandoverScene` (or any object with
    ``model`` and ``data``).

    Parameters
    ----------
    scene : HandoverScene
    width, height : int
        Frame size in pixels; must fit the model's offscreen buffer (``<visual><global offwidth
        offheight>``, 1280 x 720 in ``assets/scene.xml``).
    max_geom : int
        Capacity of the abstract scene (model geoms plus overlay spheres).
    shadows, reflections : bool
        Shadow maps and the floor reflection. Off by default: with Mesa's software renderer each
        costs about half the frame rate (640x480: ~25 fps without, ~7 fps with both).
    """

    def __init__(self, scene, *, width: int = 640, height: int = 480, max_geom: int = 4000,
                 shadows: bool = False, reflections: bool = False):
        self.scene = scene
        model = scene.model
        for name, v in (("width", width), ("height", height)):
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise InvalidInputError(f"{name}: expected a positive integer (pixels), got {v!r}")
        ow, oh = int(model.vis.global_.offwidth), int(model.vis.global_.offheight)
        if width > ow or height > oh:
            raise FrameSizeError(
                f"frame {width}x{height} exceeds the offscreen buffer {ow}x{oh}; raise it in the scene MJCF "
                f'with <visual><global offwidth="{max(width, ow)}" offheight="{max(height, oh)}"/></visual>'
            )
        self.width, self.height = int(width), int(height)
        try:
            self._r = mujoco.Renderer(model, height=self.height, width=self.width, max_geom=max_geom)
        except Exception as exc:  # the GL backends raise ImportError, RuntimeError, mujoco.FatalError, ...
            raise GLUnavailableError(
                f"could not create an OpenGL context ({type(exc).__name__}: {exc}; backend in use: "
                f"{_backend_in_use()}); " + _GL_HINT.format(os.environ.get("MUJOCO_GL"))
            ) from exc
        self._names = [model.camera(i).name for i in range(model.ncam)]
        self._r.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = bool(shadows)
        self._r.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = bool(reflections)

    def camera_id(self, camera: str | int) -> int:
        """Id of a named camera (or -1 for ``"free"``); unknown -> UnknownNameError."""
        if camera == "free":
            return -1
        if isinstance(camera, (int, np.integer)) and not isinstance(camera, bool):
            if 0 <= camera < len(self._names):
                return int(camera)
        elif camera in self._names:
            return self._names.index(camera)
        raise UnknownNameError("camera", camera, self._names + ["free"])

    def render(self, camera: str | int = "overview", overlays: list[Overlay] | None = None) -> np.ndarray:
        """Render the current state from a camera.

        Parameters
        ----------
        camera : str or int
            Camera name (``overview``, ``side``, ``handover``, ``robot_view``), index, or ``"free"``.
        overlays : list of Overlay, optional
            Spheres or tubes added to the scene (not physical).

        Returns
        -------
        array (height, width, 3) uint8
        """
        cam = self.camera_id(camera)
        r = self._r
        r.update_scene(self.scene.data, camera=cam)
        if overlays:
            sc = r.scene
            eye = np.eye(3).ravel()
            for ov in overlays:
                if not isinstance(ov, Overlay):
                    raise InvalidInputError(f"overlays: expected Overlay objects, got {type(ov).__name__}")
                size = np.array([ov.radius, 0.0, 0.0])
                rgba = np.array(ov.rgba, dtype=np.float32)
                pts = ov._pts
                tube = ov.path and len(pts) > 1
                n = len(pts) - 1 if tube else len(pts)
                if sc.ngeom + n > sc.maxgeom:
                    raise RenderError(f"too many overlay geoms: the scene holds {sc.maxgeom} geoms, {sc.ngeom} are "
                                      f"used and this overlay needs {n} more (raise Renderer(max_geom=...))")
                for k in range(n):
                    g = sc.geoms[sc.ngeom]
                    mujoco.mjv_initGeom(g, int(mujoco.mjtGeom.mjGEOM_SPHERE), size, pts[k], eye, rgba)
                    # the capsule from point k to k + 1 (two coincident points: the sphere)
                    if tube and np.any(pts[k + 1] != pts[k]):
                        mujoco.mjv_connector(g, int(mujoco.mjtGeom.mjGEOM_CAPSULE), ov.radius, pts[k], pts[k + 1])
                    sc.ngeom += 1
        return r.render()

    def close(self) -> None:
        """Free the GL context."""
        r = getattr(self, "_r", None)
        if r is not None:
            r.close()
            self._r = None

    def __enter__(self) -> "Renderer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _tmp_path(path: Path) -> Path:
    return path.with_name(f".{path.stem}.tmp-{os.getpid()}{path.suffix}")


class VideoWriter:
    """mp4 writer (imageio-ffmpeg, H.264); frames go to a temporary file renamed on success.

    Parameters
    ----------
    path : path
        Output ``.mp4`` file.
    fps : float
        Frames per second, > 0.

    Use as a context manager; on an exception the temporary file is removed and ``path`` untouched.
    """

    def __init__(self, path: str | Path, fps: float = 25.0):
        self.path = Path(path)
        f = float(fps)
        if not (np.isfinite(f) and f > 0):
            raise InvalidInputError(f"fps: expected a positive number, got {fps!r}")
        self.fps = f
        self._tmp = _tmp_path(self.path)
        self._w = None
        self._shape = None
        self.n_frames = 0

    def __enter__(self) -> "VideoWriter":
        import imageio.v2 as imageio

        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._w = imageio.get_writer(str(self._tmp), fps=self.fps, codec="libx264", quality=7,
                                     macro_block_size=16, ffmpeg_log_level="error")
        return self

    def write(self, frame: np.ndarray) -> None:
        """Append one (H, W, 3) uint8 frame; every frame must have the size of the first."""
        if self._w is None:
            raise RenderError("VideoWriter.write outside its `with` block")
        f = np.asarray(frame)
        if f.ndim != 3 or f.shape[2] != 3 or f.dtype != np.uint8:
            raise ShapeError(f"frame: expected (H, W, 3) uint8, got {f.shape} {f.dtype}")
        if self._shape is None:
            self._shape = f.shape
        elif f.shape != self._shape:
            raise ShapeError(f"frame: expected {self._shape} like the first frame, got {f.shape}")
        self._w.append_data(f)
        self.n_frames += 1

    def __exit__(self, exc_type, exc, tb) -> None:
        w, self._w = self._w, None
        try:
            if w is not None:
                w.close()
        finally:
            if exc_type is None and self.n_frames > 0:
                os.replace(self._tmp, self.path)
            else:
                self._tmp.unlink(missing_ok=True)
        if exc_type is None and self.n_frames == 0:
            raise RenderError(f"no frames written to {self.path}")


def render_scene_image(out: str | Path, *, camera: str = "overview", width: int = 1280, height: int = 720,
                       shadows: bool = True) -> Path:
    """Render the home scene (robot at ``home``, the person at the start pose) to a PNG.

    Parameters
    ----------
    out : path
        Output PNG file (written to a temporary name, then renamed).
    camera : str
        Camera name.
    width, height : int
        Frame size (pixels), at most 1280 x 720.
    shadows : bool
        Shadows and floor reflection (a still image can afford them).

    Returns
    -------
    Path
        The written file.
    """
    import imageio.v2 as imageio

    from handover_sim.sim.scene import HandoverScene

    out = Path(out)
    if out.suffix.lower() != ".png":  # before the render: the file is a PNG whatever its name says
        raise InvalidInputError(f"render_scene_image writes a PNG: the output path must end in .png, got {str(out)!r}")
    scene = HandoverScene()
    with Renderer(scene, width=width, height=height, shadows=shadows, reflections=shadows) as r:
        img = r.render(camera)
    with atomic_path(out, suffix=".png") as tmp:
        imageio.imwrite(tmp, img, format="png")
    return out
