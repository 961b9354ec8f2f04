"""A set of handover demonstrations in memory and on disk: validated arrays, provenance, file format.

The trajectory given to the interaction ProMP is the approach, from the human's start to the
handover: ``T = round(t_end / dt) + 1`` rows of (wrist x, y, z, q1..q7) (:meth:`DemoSet.trajectories`).
The closing and holding part is kept separately (``hold_q``, ``hold_gripper``, ``hold_wrist``) so the
ProMP models the reach only.

File format (``.npz``, written atomically and byte-reproducibly): one ``meta`` entry holding UTF-8
JSON (``format``, ``schema_version``, ``generator_version``, ``scene_version``, ``dt``, generation
settings, rejections and per-demo scalars) and, for demo i, arrays ``d{i:03d}_t``, ``_wrist``, ``_q``, ``_gripper``,
``_hold_q``, ``_hold_gripper``, ``_hold_wrist``.
"""

from __future__ import annotations

import io
import json
import os
import zipfile
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, overload

import numpy as np

from handover_sim._io import atomic_path
from handover_sim.errors import FileFormatError, InvalidInputError, ShapeError

__all__ = ["Demonstration", "DemoSet", "SCHEMA_VERSION", "GENERATOR_VERSION", "FORMAT_NAME", "N_JOINTS"]

#: Version of the file layout; bump on any incompatible change.
SCHEMA_VERSION = 1
#: Version of what :func:`handover_sim.demos.generate.make_demos` produces for a given (n, seed, scene): bump whenever a change
#: of the generator (human, teacher, playback, design) can change a set's contents. Files written
#: before this field existed read as version 1. Version 2 stores each motion's bulge as drawn;
#: version 3 plays each demo back through the evaluation's task loop (its release rule and outcomes).
GENERATOR_VERSION = 3
#: The ``format`` field every demo file carries.
FORMAT_NAME = "handover_sim.demos"
#: Number of robot joints.
N_JOINTS = 7

_ARRAYS = ("t", "wrist", "q", "gripper", "hold_q", "hold_gripper", "hold_wrist")
_ZIP_DATE = (1980, 1, 1, 0, 0, 0)  # fixed zip timestamps: same data -> same bytes


def _frozen(a: Any, name: str, shape: tuple[int | None, ...]) -> np.ndarray:
    arr = np.array(a, dtype=float)  # a private copy
    if arr.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, arr.shape)):
        want = "(" + ", ".join("T" if s is None else str(s) for s in shape) + ")"
        raise ShapeError(f"{name} must have shape {want}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InvalidInputError(f"{name} must be finite")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class Demonstration:
    """One kept handover demonstration.

    Parameters
    ----------
    t : ndarray, shape (T,)
        Times ``k dt`` (s) of the approach, from the human's start to the handover.
    wrist : ndarray, shape (T, 3)
        Human wrist positions (world, m), noise free.
    q : ndarray, shape (T, 7)
        Robot joint positions (rad) taught by IK: ``q[0]`` is home, ``q[-1]`` grasps the cup.
    gripper : ndarray, shape (T,)
        Gripper command (0 open .. 1 closed); open during the approach.
    hold_q : ndarray, shape (H, 7)
        Joint targets after the arrival, while the gripper closes and holds (rows at t[-1] + (k+1) dt).
    hold_gripper : ndarray, shape (H,)
        Gripper command after the arrival.
    hold_wrist : ndarray, shape (H, 3)
        Wrist positions after the arrival (the human holds still until the handover is released).
    place : ndarray, shape (3,)
        The wrist's handover place (world, m).
    cup_place : ndarray, shape (3,)
        Where the cup grasp point is at the handover (world, m).
    duration : float
        The human's movement time (s).
    profile : str
        The human's speed profile.
    seed : int
        Seed of the human motion (``sample_motion(seed, ...)`` redraws it).
    motion : dict
        ``HumanMotion.to_dict()`` of the human motion.
    info : dict
        Teaching and playback figures (floats): peak joint speed ratio, grasp errors, timings.
    """

    t: np.ndarray
    wrist: np.ndarray
    q: np.ndarray
    gripper: np.ndarray
    hold_q: np.ndarray
    hold_gripper: np.ndarray
    hold_wrist: np.ndarray
    place: np.ndarray
    cup_place: np.ndarray
    duration: float
    profile: str
    seed: int
    motion: dict = field(default_factory=dict)
    info: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        t = _frozen(self.t, "t", (None,))
        T = t.shape[0]
        if T < 2:
            raise ShapeError(f"a demonstration needs at least 2 samples, got {T}")
        vals = {
            "t": t,
            "wrist": _frozen(self.wrist, "wrist", (T, 3)),
            "q": _frozen(self.q, "q", (T, N_JOINTS)),
            "gripper": _frozen(self.gripper, "gripper", (T,)),
            "hold_q": _frozen(self.hold_q, "hold_q", (None, N_JOINTS)),
            "place": _frozen(self.place, "place", (3,)),
            "cup_place": _frozen(self.cup_place, "cup_place", (3,)),
        }
        H = vals["hold_q"].shape[0]
        vals["hold_gripper"] = _frozen(self.hold_gripper, "hold_gripper", (H,))
        vals["hold_wrist"] = _frozen(self.hold_wrist, "hold_wrist", (H, 3))
        dt = np.diff(t)
        if np.any(dt <= 0) or np.ptp(dt) > 1e-9 * max(1.0, float(t[-1])):
            raise InvalidInputError("t must be evenly spaced and increasing (row k at k * dt)")
        vals["duration"] = float(self.duration)
        vals["seed"] = int(self.seed)
        vals["profile"] = str(self.profile)
        vals["motion"] = dict(self.motion)
        vals["info"] = dict(self.info)
        for k, v in vals.items():
            object.__setattr__(self, k, v)

    @property
    def dt(self) -> float:
        """Time step (s)."""
        return float(self.t[1] - self.t[0])

    @property
    def n_steps(self) -> int:
        """Number of approach rows T."""
        return int(self.t.shape[0])

    @property
    def path_length(self) -> float:
        """Length of the sampled wrist path (m)."""
        return float(np.linalg.norm(np.diff(self.wrist, axis=0), axis=1).sum())

    @property
    def peak_wrist_speed(self) -> float:
        """Largest wrist speed (m/s), by finite differences at dt."""
        return float(np.linalg.norm(np.diff(self.wrist, axis=0), axis=1).max() / self.dt)

    def trajectory(self) -> np.ndarray:
        """The interaction trajectory (T, 10): wrist x, y, z (m) then q1..q7 (rad); a new array."""
        return np.hstack([self.wrist, self.q])

    def joint_speed(self) -> np.ndarray:
        """Joint speeds (rad/s) of the approach and hold by finite differences: shape (T + H - 1, 7)."""
        return np.abs(np.diff(np.vstack([self.q, self.hold_q]), axis=0)) / self.dt


class DemoSet(Sequence):
    """A list-like set of :class:`Demonstration` made with one scene version.

    Parameters
    ----------
    demos : sequence of Demonstration
        All with the same ``dt``.
    scene_version : str
        Version of the scene/assets the demos were made with.
    rejected : sequence of dict, optional
        One entry per rejected candidate: ``{"seed": int, "stage": "teach" | "playback", "reason": str}``.
    config : dict, optional
        Generation settings (JSON-serialisable), written into the file.
    generator_version : int
        :data:`GENERATOR_VERSION` of the code that made the set.

    Attributes
    ----------
    dt : float
        Time step (s) of every demonstration.
    elapsed_s : float or None
        Wall time of :func:`make_demos` (s); not saved (files stay byte-identical).
    """

    def __init__(self, demos: Sequence[Demonstration], *, scene_version: str,
                 rejected: Sequence[dict] = (), config: dict | None = None,
                 generator_version: int = GENERATOR_VERSION):
        self._demos = list(demos)
        for d in self._demos:
            if not isinstance(d, Demonstration):
                raise InvalidInputError(f"DemoSet holds Demonstration objects, got {type(d).__name__}")
        dts = {round(d.dt, 12) for d in self._demos}
        if len(dts) > 1:
            raise InvalidInputError(f"all demonstrations must share one dt, got {sorted(dts)}")
        self.dt = float(dts.pop()) if dts else None
        self.scene_version = str(scene_version)
        self.rejected = [dict(r) for r in rejected]
        self.config = dict(config or {})
        self.generator_version = int(generator_version)
        self.elapsed_s: float | None = None

    # --- list-like ----------------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self._demos)

    @overload
    def __getitem__(self, i: int) -> Demonstration: ...
    @overload
    def __getitem__(self, i: slice) -> list[Demonstration]: ...

    def __getitem__(self, i):
        return self._demos[i]

    def __iter__(self) -> Iterator[Demonstration]:
        return iter(self._demos)

    def __repr__(self) -> str:
        return f"DemoSet({len(self)} demos, {len(self.rejected)} rejected, dt={self.dt}, scene {self.scene_version})"

    # --- data for the ProMP -------------------------------------------------------------------
    def trajectories(self) -> list[np.ndarray]:
        """The approach trajectories: a list of (T_i, 10) arrays (wrist xyz, q1..q7), new arrays."""
        return [d.trajectory() for d in self._demos]

    @property
    def durations(self) -> np.ndarray:
        """Human movement times (s), shape (N,)."""
        return np.array([d.duration for d in self._demos])

    def summary(self) -> str:
        """Human-readable statistics: kept/rejected with reasons, durations, path lengths, speeds."""
        lines = [f"demonstrations: {len(self)} kept, {len(self.rejected)} rejected "
                 f"(dt {self.dt} s, scene {self.scene_version})"]
        reasons: dict[str, int] = {}
        for r in self.rejected:
            key = f"{r.get('stage', '?')}: {r.get('reason', '?')}"
            reasons[key] = reasons.get(key, 0) + 1
        for k, c in sorted(reasons.items()):
            lines.append(f"  rejected {c} x {k}")
        if len(self):
            dur = self.durations
            pl = np.array([d.path_length for d in self])
            ps = np.array([d.peak_wrist_speed for d in self])
            cup = np.array([d.cup_place for d in self])
            vmax = np.max([d.joint_speed().max(axis=0) for d in self], axis=0)
            lines.append(f"  durations {dur.min():.2f}-{dur.max():.2f} s (ratio {dur.max() / dur.min():.2f}), "
                         f"{len(set(d.profile for d in self))} profile(s): "
                         + ", ".join(sorted(set(d.profile for d in self))))
            lines.append(f"  wrist path length {pl.min():.3f}-{pl.max():.3f} m (mean {pl.mean():.3f}); "
                         f"peak wrist speed {ps.min():.2f}-{ps.max():.2f} m/s")
            ext = cup.max(axis=0) - cup.min(axis=0)
            lines.append("  handover places (cup) span x %.2f, y %.2f, z %.2f m" % tuple(ext))
            lim = self.config.get("velocity_limits")
            if lim is not None:
                ratio = vmax / np.asarray(lim)
                lines.append("  peak joint speed / limit: " + " ".join(f"{r:.2f}" for r in ratio)
                             + f" (max {ratio.max():.2f})")
            else:
                lines.append("  peak joint speed (rad/s): " + " ".join(f"{v:.2f}" for v in vmax))
            phys = [d.info["peak_joint_speed_ratio_physics"] for d in self if "peak_joint_speed_ratio_physics" in d.info]
            if phys:
                lines.append(f"  peak joint speed / limit in physics playback: max {max(phys):.2f}")
            acc = [d.info["peak_joint_accel_rad_s2"] for d in self if "peak_joint_accel_rad_s2" in d.info]
            if acc:
                lines.append(f"  peak joint acceleration {max(acc):.1f} rad/s^2")
            T = np.array([d.n_steps for d in self])
            H = np.array([d.hold_q.shape[0] for d in self])
            lines.append(f"  approach rows T {T.min()}-{T.max()} (for the ProMP), hold rows {H.min()}-{H.max()}")
            for k, label in (("final_grasp_error_m", "grasp error at arrival (IK)"),
                             ("arrival_grasp_error_m", "grasp error at arrival (physics)"),
                             ("cup_drop_m", "cup sag during the 1 s hold")):
                v = [d.info[k] for d in self if k in d.info]
                if v:
                    lines.append(f"  {label}: max {1000 * max(v):.1f} mm")
            rel = [d.info["release_time_s"] - d.motion.get("duration", d.duration) for d in self
                   if "release_time_s" in d.info and not d.motion.get("pause_at")]
            if rel:
                lines.append(f"  human lets go {min(rel):.2f}-{max(rel):.2f} s after the arrival")
        if self.elapsed_s is not None:
            lines.append(f"  made in {self.elapsed_s:.1f} s wall time")
        return "\n".join(lines)

    @property
    def provenance(self) -> dict[str, Any]:
        """What made the set: ``n`` and ``seed`` asked of :func:`make_demos` (None if unknown),
        ``generator_version`` and ``scene_version``."""
        return {"n": self.config.get("n"), "seed": self.config.get("seed"),
                "generator_version": self.generator_version, "scene_version": self.scene_version}

    # --- file IO ------------------------------------------------------------------------------
    def _meta(self) -> dict:
        return {
            "format": FORMAT_NAME,
            "schema_version": SCHEMA_VERSION,
            "generator_version": self.generator_version,
            "scene_version": self.scene_version,
            "dt": self.dt,
            "n": len(self),
            "config": self.config,
            "rejected": self.rejected,
            "demos": [{"duration": d.duration, "profile": d.profile, "seed": d.seed,
                       "place": d.place.tolist(), "cup_place": d.cup_place.tolist(),
                       "motion": d.motion, "info": d.info} for d in self],
        }

    def save(self, path: str | os.PathLike) -> Path:
        """Write the set to ``path`` (.npz) atomically (temporary file in the same directory, then
        rename). The same set always gives the same bytes. Returns the path."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        entries: list[tuple[str, bytes]] = []
        meta = json.dumps(self._meta(), sort_keys=True, indent=1).encode("utf-8")
        entries.append(("meta.npy", _npy_bytes(np.frombuffer(meta, dtype=np.uint8))))
        for i, d in enumerate(self):
            for name in _ARRAYS:
                entries.append((f"d{i:03d}_{name}.npy", _npy_bytes(getattr(d, name))))
        with atomic_path(path) as tmp:
            with open(tmp, "wb") as f:
                with zipfile.ZipFile(f, "w", compression=zipfile.ZIP_DEFLATED) as z:
                    for name, data in entries:
                        info = zipfile.ZipInfo(name, date_time=_ZIP_DATE)
                        info.compress_type = zipfile.ZIP_DEFLATED
                        info.external_attr = 0o644 << 16
                        z.writestr(info, data)
        return path

    @classmethod
    def load(cls, path: str | os.PathLike, *, scene_version: str | None = None) -> DemoSet:
        """Read and validate a file written by :meth:`save`.

        Parameters
        ----------
        path : path-like
        scene_version : str, optional
            If given, the file's scene version must equal it.

        Raises
        ------
        FileFormatError
            Not a demo file, corrupt, wrong schema or scene version, or bad shapes.
        """
        path = Path(path)
        if not path.is_file():
            raise FileFormatError(f"no demo file at {path}")
        try:
            with np.load(path, allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files}
        except FileFormatError:
            raise
        except Exception as e:  # zipfile.BadZipFile, ValueError, OSError, EOFError, ...
            raise FileFormatError(f"{path} is not a readable .npz demo file: {type(e).__name__}: {e}") from e
        if "meta" not in arrays:
            raise FileFormatError(f"{path} has no 'meta' entry; expected a {FORMAT_NAME} file")
        try:
            meta = json.loads(arrays.pop("meta").tobytes().decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as e:
            raise FileFormatError(f"{path}: metadata is not valid JSON: {e}") from e
        if not isinstance(meta, dict) or meta.get("format") != FORMAT_NAME:
            got = meta.get("format") if isinstance(meta, dict) else type(meta).__name__
            raise FileFormatError(f"{path}: expected format {FORMAT_NAME!r}, got {got!r}")
        if meta.get("schema_version") != SCHEMA_VERSION:
            raise FileFormatError(f"{path}: expected schema version {SCHEMA_VERSION}, "
                                  f"got {meta.get('schema_version')!r}")
        if scene_version is not None and meta.get("scene_version") != scene_version:
            raise FileFormatError(f"{path}: made with scene version {meta.get('scene_version')!r}, "
                                  f"expected {scene_version!r}")
        try:
            n = int(meta["n"])
            entries = meta["demos"]
            if len(entries) != n:
                raise FileFormatError(f"{path}: meta lists {len(entries)} demos but n = {n}")
            demos = []
            for i, e in enumerate(entries):
                arr = {}
                for name in _ARRAYS:
                    key = f"d{i:03d}_{name}"
                    if key not in arrays:
                        raise FileFormatError(f"{path}: missing array {key!r}")
                    arr[name] = arrays[key]
                demos.append(Demonstration(**arr, place=e["place"], cup_place=e["cup_place"],
                                           duration=e["duration"], profile=e["profile"], seed=e["seed"],
                                           motion=e.get("motion", {}), info=e.get("info", {})))
            ds = cls(demos, scene_version=meta["scene_version"], rejected=meta.get("rejected", []),
                     config=meta.get("config", {}), generator_version=int(meta.get("generator_version", 1)))
        except FileFormatError:
            raise
        except (KeyError, TypeError, ValueError) as e:  # includes ShapeError / InvalidInputError
            raise FileFormatError(f"{path}: invalid demo data: {type(e).__name__}: {e}") from e
        if meta.get("dt") is not None and ds.dt is not None and abs(ds.dt - float(meta["dt"])) > 1e-12:
            raise FileFormatError(f"{path}: meta dt {meta['dt']} does not match the arrays' dt {ds.dt}")
        return ds


def _npy_bytes(a: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.lib.format.write_array(buf, np.ascontiguousarray(a), allow_pickle=False)
    return buf.getvalue()
