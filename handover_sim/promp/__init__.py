"""The ProMP core (numpy + scipy only): Sec. III of Ewerton et al., IROS 2015.

Basis and phase (eq. 1, 4, 11), learning by least squares or EM from partial demos (eq. 7-10,
12-18), the observation model of inference calibrated on the demos (calibrate.py), phase posterior
and moment-matched prediction, batch and online (eq. 19-26), save / load; online phase tracking
through speed changes and stops (track.py).
"""

from handover_sim.promp.basis import GaussianBasis
from handover_sim.promp.calibrate import CalibrationWarning, TooFewDemosError
from handover_sim.promp.gaussian import JitterWarning
from handover_sim.promp.infer import OnlinePredictor
from handover_sim.promp.model import PRIOR_SPREAD_WARN, PriorSpreadWarning, ProMP
from handover_sim.promp.phase import AcceleratingPhase, LinearPhase, MultiPhase
from handover_sim.promp.posterior import Prediction
from handover_sim.promp.track import PhaseTracker, TrackPrediction, TrackState

__all__ = ["ProMP", "LinearPhase", "MultiPhase", "AcceleratingPhase", "GaussianBasis", "Prediction", "OnlinePredictor",
           "JitterWarning", "PhaseTracker", "TrackState", "TrackPrediction", "CalibrationWarning",
           "TooFewDemosError", "PriorSpreadWarning", "PRIOR_SPREAD_WARN"]
