"""The compiled backend (numba): the per-drone law and Riccati iterations, one drone at a time."""

from ._all import BLEW_UP as BLEW_UP
from ._all import OK as OK
from ._all import care_chord_batch as care_chord_batch
from ._all import drone_model as drone_model
from ._all import drone_tick as drone_tick
from ._all import gains_batch as gains_batch
from ._all import packing as packing
from ._all import swarm_advance as swarm_advance
from ._all import swarm_refresh as swarm_refresh
from ._all import swarm_rhs as swarm_rhs
