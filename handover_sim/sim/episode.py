"""One closed-loop handover of a scripted human and a policy: the evaluation's entry point.

:func:`run_episode` runs the handover task (:mod:`handover_sim.sim.task`: the human's script, the
senses, the controller, the release rule and the outcomes) with a :class:`Policy`. The types are
defined in :mod:`handover_sim.sim.task` and re-exported here.
"""

from __future__ import annotations

import numpy as np

from handover_sim.sim.task import (
    OUTCOMES,
    Action,
    EpisodeResult,
    HandoverTask,
    Observation,
    Policy,
    TaskConfig,
    run_task,
)

__all__ = ["Observation", "Action", "Policy", "TaskConfig", "EpisodeResult", "run_episode", "OUTCOMES"]


def run_episode(
    scene,
    motion,
    policy: Policy,
    *,
    config: TaskConfig = TaskConfig(),
    rng: int | np.random.Generator | None = 0,
    controller=None,
    on_step=None,
) -> EpisodeResult:
    """Run one closed-loop handover.

    Parameters
    ----------
    scene : HandoverScene
        The physics scene; it is reset here.
    motion : HumanMotion
        The human's scripted wrist movement (``motion.wrist(t)``, arrival time ``motion.t_end``).
    policy : Policy
        The robot's policy.
    config : TaskConfig
        Noise, occlusion, timing and limit settings.
    rng : int or Generator
        Seed of the observation noise.
    controller : JointTrajectoryController, optional
        Default: from the scene's limits at ``config.velocity_scale`` of the velocity limits.
    on_step : callable, optional
        ``on_step(scene, obs)`` after every physics advance (e.g. to record video frames); it must
        not change the simulation state.

    Returns
    -------
    EpisodeResult
    """
    return run_task(HandoverTask(scene, motion, config=config, controller=controller), policy,
                    rng=rng, on_step=on_step)
