"""handover_sim: ProMPs from partially observed movements at different speeds, in a MuJoCo cup handover.

Implements Ewerton et al., "Learning Motor Skills from Partially Observed Movements Executed at
Different Speeds", IROS 2015. `handover_sim.promp` is the ProMP core (numpy + scipy only);
`handover_sim.sim` is the MuJoCo wing; `handover_sim.policy` bridges them.
"""

from handover_sim.errors import HandoverSimError

__version__ = "0.1.0"
__all__ = ["HandoverSimError", "__version__"]
