"""The compiled backend (numba), split by what it mirrors: Riccati iterations (``care``),
the per-drone law (``drone``), whole-swarm loops (``swarm``), the continuous loop's
frozen-gain Jacobian (``jacobian``), the closest pair of drones per sample (``separation``);
named arguments (``_args``)."""

from ._args import CareCache as CareCache
from ._args import Chord as Chord
from ._args import ContinuousLoop as ContinuousLoop
from ._args import DroneLaw as DroneLaw
from ._args import DroneState as DroneState
from ._args import GainArgs as GainArgs
from ._args import GainMemo as GainMemo
from ._args import HeldInputs as HeldInputs
from ._args import Neighbours as Neighbours
from ._args import Nominal as Nominal
from ._args import Packing as Packing
from ._args import SampledLoop as SampledLoop
from ._args import SwarmArrays as SwarmArrays
from ._bind import bind as bind
from .care import OK as OK
from .care import RICCATI_FAILED as RICCATI_FAILED
from .care import care_chord as care_chord
from .care import care_chord_batch as care_chord_batch
from .care import packing as packing
from .care import slow_ratio as slow_ratio
from .drone import CONTROLLER_FAILED as CONTROLLER_FAILED
from .drone import OBSERVER_FAILED as OBSERVER_FAILED
from .drone import drone_gains as drone_gains
from .drone import drone_tick as drone_tick
from .drone_zoh import drone_model as drone_model
from .jacobian import jacobian_starts as jacobian_starts
from .jacobian import swarm_jacobian as swarm_jacobian
from .separation import closest_pairs_grid as closest_pairs_grid
from .swarm import BLEW_UP as BLEW_UP
from .swarm import BLOWUP_M as BLOWUP_M
from .swarm import gains_batch as gains_batch
from .swarm import swarm_control as swarm_control
from .swarm import swarm_drones as swarm_drones
from .swarm import swarm_held_innovations as swarm_held_innovations
from .swarm import swarm_innovations as swarm_innovations
from .swarm import swarm_leader as swarm_leader
from .swarm import swarm_moved as swarm_moved
from .swarm import swarm_refresh as swarm_refresh
from .swarm import swarm_rhs as swarm_rhs
