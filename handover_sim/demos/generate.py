"""Generate a demonstration set: script the human, teach the robot, keep what plays back in physics.

The stand-in for the paper's 22 recorded handovers (Sec. IV-A.2): a scripted human reaches toward
the robot at different speeds and places (:mod:`handover_sim.sim.human`); the robot's reaction is
taught by differential IK along the human's phase (:mod:`handover_sim.sim.teacher`); each
demonstration is played back in the MuJoCo scene and kept only if the cup ends in the gripper and
stays there for 1 s after the human lets go. Rejections are counted with their reasons.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from handover_sim.demos.dataset import GENERATOR_VERSION, Demonstration, DemoSet
from handover_sim.errors import FileFormatError, InvalidInputError, ShapeError, UnknownNameError

__all__ = ["make_demos", "ensure_demos", "EnsuredDemos"]


def _demo_seed(seed: int, i: int) -> int:
    """Seed of candidate i: a 32-bit integer drawn from SeedSequence([seed, i])."""
    return int(np.random.SeedSequence([seed, i]).generate_state(1)[0])


_SCENE = None  # per worker process: the scene of _teach_and_play


def _teach_and_play(motion, dt: float, seed: int, scene=None):
    """Teach the robot ``motion`` and play the demonstration back in physics: the
    :class:`Demonstration` (``seed``: the candidate's), or a dict ``{"stage", "reason"[, "detail"]}``
    if it was rejected. ``scene``: the scene to use (it is reset); default one per process."""
    from handover_sim.sim import teacher
    from handover_sim.sim.scene import HandoverScene

    global _SCENE
    if scene is None:
        if _SCENE is None:
            _SCENE = HandoverScene()
        scene = _SCENE
    try:
        taught = teacher.teach(motion, scene=scene, dt=dt)
    except teacher.TeachingError as e:
        return {"stage": "teach", "reason": e.reason, "detail": str(e)}
    result = teacher.playback(taught, scene)
    if not result.ok:
        return {"stage": "playback", "reason": result.reason}
    return Demonstration(
        t=taught.t, wrist=taught.wrist, q=taught.q, gripper=taught.gripper,
        hold_q=taught.hold_q, hold_gripper=taught.hold_gripper, hold_wrist=taught.hold_wrist,
        place=motion.place, cup_place=taught.cup_place, duration=motion.duration,
        profile=motion.profile, seed=seed, motion=motion.to_dict(),
        info={**taught.info, **result.info})


_PROFILE_CHOICES = ("minjerk", "slow-fast", "fast-slow", "mixed")


def make_demos(
    n: int = 22,
    seed: int = 0,
    progress: bool = True,
    *,
    duration_range: tuple[float, float] = (2.0, 5.0),
    box: Any = None,
    profile: str = "minjerk",
    dt: float = 0.01,
    max_attempts: int | None = None,
    scene: Any = None,
    executor: Any = None,
) -> DemoSet:
    """Generate ``n`` validated handover demonstrations.

    The set is designed as a Latin hypercube over the n slots: slot j gets the duration
    ``linspace(low, high, n)[perm_d[j]]`` (so the kept set spans the whole range, 2.5x for the
    default) and a handover cell that is the ``perm_x[j]``-th, ``perm_y[j]``-th and ``perm_z[j]``-th
    of n equal slices of the box along x, y and z (the permutations drawn from ``seed``). Candidate
    i (filling the next open slot; a rejected candidate's replacement fills the same slot) draws
    its place within the cell (a replacement: within the whole box, in case the cell is out of
    reach), its via point and start jitter by ``sample_motion(_demo_seed(seed, i), ...)``. Each candidate is taught (:func:`handover_sim.sim.teacher.teach`)
    and played back in physics (:func:`handover_sim.sim.teacher.playback`); failures are recorded
    in ``DemoSet.rejected`` with the stage and reason.

    Parameters
    ----------
    n : int
        Number of demonstrations to keep, >= 1.
    seed : int
        Seed of the whole set; same seed -> identical set (and file bytes).
    progress : bool
        Show a tqdm progress bar.
    duration_range : (float, float)
        Range of human movement times (s).
    box : ((xlo, xhi), (ylo, yhi), (zlo, zhi)), optional
        Box of cup handover places (world, m); default :data:`handover_sim.sim.human.HANDOVER_BOX`.
    profile : {"minjerk", "slow-fast", "fast-slow", "mixed"}
        Human speed profile; "mixed" cycles through the three.
    dt : float
        Time step (s) of the recorded trajectories; the scene's control step.
    max_attempts : int, optional
        Give up after this many candidates (default 3 n + 5) and raise.
    scene : HandoverScene, optional
        Scene to reuse (it is reset for every candidate); default a new one.
    executor : concurrent.futures.Executor, optional
        Process pool to teach and play back the first ``n`` candidates in parallel (each worker
        process uses a scene of its own); the set is the same as without one, byte for byte.

    Returns
    -------
    DemoSet

    Raises
    ------
    UnreachableError
        Fewer than ``n`` candidates passed within ``max_attempts``.
    """
    from handover_sim.errors import UnreachableError
    from handover_sim.sim import human, teacher
    from handover_sim.sim.scene import HandoverScene

    if isinstance(n, bool) or int(n) != n or n < 1:
        raise InvalidInputError(f"n must be an integer >= 1, got {n!r}")
    if isinstance(seed, bool) or int(seed) != seed or seed < 0:
        raise InvalidInputError(f"seed must be an integer >= 0, got {seed!r}")
    n, seed = int(n), int(seed)
    if profile not in _PROFILE_CHOICES:
        raise UnknownNameError("speed profile", profile, _PROFILE_CHOICES)
    lo, hi = (float(v) for v in duration_range)
    if not (np.isfinite(lo) and np.isfinite(hi) and 0 < lo <= hi):
        raise InvalidInputError(f"duration_range must be 0 < low <= high seconds, got {duration_range!r}")
    max_attempts = 3 * n + 5 if max_attempts is None else int(max_attempts)
    from handover_sim.sim.human import HANDOVER_BOX

    box = HANDOVER_BOX if box is None else box
    b = np.array(box, dtype=float)
    if b.shape != (3, 2) or not np.all(np.isfinite(b)) or np.any(b[:, 0] > b[:, 1]):
        raise ShapeError(f"box must be ((xlo, xhi), (ylo, yhi), (zlo, zhi)) with lo <= hi, got {box!r}")
    design = np.random.default_rng(np.random.SeedSequence([seed, 2**31]))
    durations = np.linspace(lo, hi, n)[design.permutation(n)]
    perm_xyz = np.array([design.permutation(n) for _ in range(3)])  # (3, n) cell index per axis
    t0 = time.perf_counter()
    scene = HandoverScene() if scene is None else scene
    if abs(float(dt) - float(scene.control_dt)) > 1e-12:
        raise InvalidInputError(f"dt must equal the scene's control step {scene.control_dt}, got {dt!r}")
    cup_offset = teacher.cup_offset_world(scene)
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=n, desc="demos", unit="demo")
    kept: list[Demonstration] = []
    rejected: list[dict] = []
    i = 0
    tries_in_slot = 0

    def candidate(i: int, j: int, replacement: bool):
        """Candidate i's motion for slot j (a replacement: anywhere in the box) and its seed."""
        prof = profile if profile != "mixed" else human.PROFILES[j % len(human.PROFILES)]
        cell = b[:, :1] + (b[:, 1:] - b[:, :1]) * (perm_xyz[:, j:j + 1] + np.array([[0.0, 1.0]])) / n
        if replacement:  # a replacement may come from anywhere in the box (the cell may be unreachable)
            cell = b
        s = _demo_seed(seed, i)
        return s, human.sample_motion(s, duration_range=(durations[j], durations[j]),
                                      box=cell, profile=prof, cup_offset=cup_offset)

    try:
        if executor is not None and n > 1:
            # every candidate i < n fills slot i unless an earlier one was rejected: run those at
            # once, keep them up to the first rejection, and go on one by one from there (the
            # results are those of the loop below: each candidate's teaching and playback depend
            # on its motion alone)
            seeds, futs = [], []
            for k in range(min(n, max_attempts)):
                s, motion = candidate(k, k, False)
                seeds.append(s)
                futs.append(executor.submit(_teach_and_play, motion, dt, s))
            try:
                for k, fut in enumerate(futs):
                    item = fut.result()
                    i = k + 1
                    if isinstance(item, dict):
                        rejected.append({"seed": seeds[k], **item})
                        tries_in_slot = 1
                        break
                    kept.append(item)
                    if bar is not None:
                        bar.update(1)
                        bar.set_postfix(rejected=len(rejected))
            finally:
                for fut in futs:
                    fut.cancel()
        while len(kept) < n:
            if i >= max_attempts:
                raise UnreachableError(
                    f"only {len(kept)} of {n} demonstrations passed after {i} candidates; "
                    f"rejections: {[r['reason'] for r in rejected]}")
            j = len(kept)  # the next slot to fill: a replacement redraws within the same slot
            s, motion = candidate(i, j, tries_in_slot > 0)
            i += 1
            tries_in_slot += 1
            item = _teach_and_play(motion, dt, s, scene)
            if isinstance(item, dict):
                rejected.append({"seed": s, **item})
                continue
            kept.append(item)
            tries_in_slot = 0
            if bar is not None:
                bar.update(1)
                bar.set_postfix(rejected=len(rejected))
    finally:
        if bar is not None:
            bar.close()
    config = {"n": n, "seed": seed, "duration_range": [lo, hi], "box": b.tolist(),
              "profile": profile, "dt": float(dt), "candidates": i,
              "velocity_limits": np.asarray(scene.velocity_limits, float).tolist(),
              "joint_range": np.asarray(scene.joint_range, float).tolist()}
    ds = DemoSet(kept, scene_version=teacher.scene_version(scene), rejected=rejected, config=config)
    ds.elapsed_s = time.perf_counter() - t0
    return ds


class EnsuredDemos(NamedTuple):
    """Result of :func:`ensure_demos`."""

    path: Path
    #: True if a new set was made (and saved at ``path``), False if the file was reused.
    made: bool
    #: Why a new set was made ("" if reused): no file, unreadable, or which provenance fields differ.
    reason: str


def ensure_demos(path: str | os.PathLike, *, n: int = 22, seed: int = 0, progress: bool = True,
                 scene: Any = None, executor: Any = None) -> EnsuredDemos:
    """Reuse the demo set at ``path`` only if it was made by this code with these settings; else make it.

    The file is reused when its :attr:`DemoSet.provenance` equals ``(n, seed, GENERATOR_VERSION,
    the current scene version)``. Otherwise (no file, a corrupt or foreign file, or any field
    different) a new set is made and saved atomically over it: the old file stays untouched until
    the new one is complete.

    Parameters
    ----------
    path : path-like
        The cache file (.npz).
    n, seed : int
        As for :func:`make_demos`.
    progress : bool
        Progress bar while making a set.
    scene : HandoverScene, optional
        Scene to use for the scene version and for making the set (default a new one).
    executor : concurrent.futures.Executor, optional
        Process pool for making the set (see :func:`make_demos`).

    Returns
    -------
    EnsuredDemos
    """
    from handover_sim.sim import teacher
    from handover_sim.sim.scene import HandoverScene

    path = Path(path)
    scene = HandoverScene() if scene is None else scene
    want = {"n": int(n), "seed": int(seed), "generator_version": GENERATOR_VERSION,
            "scene_version": teacher.scene_version(scene)}
    if not path.exists():
        reason = f"no demo set at {path}"
    else:
        try:
            have = DemoSet.load(path).provenance
        except FileFormatError as e:
            reason = f"{path} is not a usable demo set ({e})"
        else:
            diff = [f"{k} {have[k]!r} (wanted {want[k]!r})" for k in want if have.get(k) != want[k]]
            if not diff:
                return EnsuredDemos(path, False, "")
            reason = f"{path} was made with " + ", ".join(diff)
    make_demos(n=n, seed=seed, progress=progress, scene=scene, executor=executor).save(path)
    return EnsuredDemos(path, True, reason)
