"""Handover demonstration sets: generate (:mod:`.generate`), hold, save and load (:mod:`.dataset`).

The package's public names are re-exported here: ``from handover_sim.demos import DemoSet, make_demos``.
"""

from handover_sim.demos.dataset import (
    FORMAT_NAME,
    GENERATOR_VERSION,
    N_JOINTS,
    SCHEMA_VERSION,
    Demonstration,
    DemoSet,
)
from handover_sim.demos.generate import EnsuredDemos, ensure_demos, make_demos

__all__ = ["Demonstration", "DemoSet", "make_demos", "ensure_demos", "EnsuredDemos", "SCHEMA_VERSION",
           "GENERATOR_VERSION", "FORMAT_NAME", "N_JOINTS"]
