"""The paper's letter experiments (Ewerton et al., IROS 2015, Sec. IV-A.1, IV-B and IV-C).

Artificially generated 2-D trajectories of the letter "a" (Fig. 2) are used to evaluate

* **IV-A.1 online phase estimation** (:mod:`.phase_estimation`): a ProMP trained by least squares
  with the phase parameter of eq. (1) predicts each test trajectory after observing 1 %, 2 %, ...,
  100 % of it (Fig. 3, 4, 5);
* **IV-B missing data** (:mod:`.missing_data`): a random run of 180 steps is removed from every
  training trajectory; a ProMP trained by EM (eq. 7-10) is compared with one trained by linear
  regression (Fig. 8, 9, 10);
* **IV-C phase parameters** (:mod:`.phase_params`): on data whose speed changes within the
  movement, a model with two phase parameters (eq. 11-18) is compared with a one-parameter model
  after 30 % observed (Fig. 11, RMS mean +- std).

The modules: :mod:`.data` (the generators, independent of the learner), :mod:`.evaluate` (the
observe-and-predict sweep and the scores), :mod:`.common` (seeds, checks, JSON, progress),
one module per study, and :mod:`.suite` (all three in one run). The learning and prediction use
only the public API of :mod:`handover_sim.promp`.

Units and conventions
---------------------
* Positions are in *letter units* (the letter's bowl is about 1 unit across); time in seconds with a
  sampling step ``dt = 0.01 s``, so the paper's durations of 355-1129 steps are 3.54-11.28 s.
* A trajectory of ``T`` rows has row ``k`` at time ``k * dt``; its phase runs ``z_k = k / (T - 1)`` from
  0 to 1, so its phase parameter (eq. 1, Z = 1) is ``alpha = 1 / ((T - 1) dt)`` in 1/s.
* **RMS error** (Fig. 5, 10, IV-C): the prediction mean is evaluated on the *true* time grid of the
  test trajectory (``horizon = T``, rows ``k = 0 .. T-1``), and compared with the noise-free ground
  truth over the *whole* trajectory (observed and unobserved part alike)::

      rms = sqrt( mean_k || mean_pred[k] - y_true[k] ||^2 )      (Euclidean 2-D distance, letter units)

  The JSON files also give ``rms_unobserved``, the same quantity over the unobserved rows only.
"""

from handover_sim.experiments.letters.common import RMS_DEFINITION, SCHEMA_VERSION
from handover_sim.experiments.letters.data import (
    LetterDataConfig, LetterSet, TwoPhaseDataConfig, letter_template, make_letters, make_two_phase_letters,
    remove_random_run, render_letter, two_phase_profile)
from handover_sim.experiments.letters.evaluate import phase_entropy, rms_error
from handover_sim.experiments.letters.missing_data import MissingDataConfig, run_missing_data
from handover_sim.experiments.letters.phase_estimation import PhaseEstimationConfig, run_phase_estimation
from handover_sim.experiments.letters.phase_params import PhaseParamsConfig, run_phase_params
from handover_sim.experiments.letters.suite import format_summary, quick_configs, run_letters

__all__ = [
    "LetterDataConfig",
    "TwoPhaseDataConfig",
    "LetterSet",
    "PhaseEstimationConfig",
    "MissingDataConfig",
    "PhaseParamsConfig",
    "letter_template",
    "render_letter",
    "make_letters",
    "make_two_phase_letters",
    "two_phase_profile",
    "remove_random_run",
    "rms_error",
    "phase_entropy",
    "run_phase_estimation",
    "run_missing_data",
    "run_phase_params",
    "run_letters",
    "quick_configs",
    "format_summary",
    "RMS_DEFINITION",
    "SCHEMA_VERSION",
]
