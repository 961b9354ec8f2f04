"""The bridge: the ProMP core on one side, the handover task's observations on the other.

- :mod:`~handover_sim.policy.model`: the interaction model (an interaction ProMP in the ``joint`` or
  ``task`` representation and what a policy needs to use it), :func:`fit_interaction_model`;
- :mod:`~handover_sim.policy.phase`: phase estimators (plan once as the paper, continuous, the
  time-aligned oracle, a fixed phase);
- :mod:`~handover_sim.policy.tracking`: the continuous mode with a phase tracker (speed changes, pauses);
- :mod:`~handover_sim.policy.execution`: how a plan row becomes a joint command (the predicted
  joints, or differential IK toward the predicted grasp pose);
- :mod:`~handover_sim.policy.corrections`: small parts that correct the command near the handover;
- :mod:`~handover_sim.policy.policy`: a policy = a phase estimator + a list of corrections,
  :func:`make_policy`.
"""

from handover_sim.policy.corrections import (
    Correction,
    CorrectionContext,
    EarlyAlignment,
    GraspServo,
    TerminalCorrection,
    TouchReflex,
    Waiting,
    default_corrections,
    in_box,
)
from handover_sim.policy.execution import IK_METRICS, Execution, JointExecution, TaskExecution, execution_for
from handover_sim.policy.model import (
    POSE_DIMS,
    POSE_POS_DIMS,
    POSE_ROT_DIMS,
    REPRESENTATIONS,
    ROBOT_DIMS,
    WRIST_DIMS,
    InteractionModel,
    check_representation,
    fit_interaction_model,
    observation_noise_var,
    robot_dims,
    task_trajectory,
)
from handover_sim.policy.phase import (
    Continuous,
    FixedPhase,
    PhaseEstimator,
    PhaseUpdate,
    PlanOnce,
    TimeAligned,
    evidence_per_coord,
)
from handover_sim.policy.policy import (
    POLICY_NAMES,
    Carry,
    GripperRule,
    HandoverPolicy,
    PlanBlend,
    arm_joint_range,
    make_policy,
)
from handover_sim.policy.tracking import Tracking
from handover_sim.policy.wrist import WristHistory, window_length

__all__ = [
    "WRIST_DIMS", "ROBOT_DIMS", "POSE_POS_DIMS", "POSE_ROT_DIMS", "POSE_DIMS", "REPRESENTATIONS",
    "check_representation", "robot_dims", "observation_noise_var", "task_trajectory", "InteractionModel",
    "fit_interaction_model", "Execution", "JointExecution", "TaskExecution", "execution_for", "IK_METRICS",
    "PhaseEstimator", "PhaseUpdate", "PlanOnce", "TimeAligned", "FixedPhase", "Continuous",
    "evidence_per_coord", "Correction", "CorrectionContext", "GraspServo", "TouchReflex", "Waiting",
    "TerminalCorrection", "EarlyAlignment", "default_corrections", "in_box", "POLICY_NAMES",
    "PlanBlend", "GripperRule", "Carry", "HandoverPolicy", "make_policy", "arm_joint_range",
    "WristHistory", "window_length", "Tracking",
]
