"""Unreliable links between the drones: the network model and its per-link decisions.

numpy only, beside ``core``: :mod:`~formflight.network.model` is what a ``[network]``
table says (loss, delay, send rate, switching graphs, dropouts, event trigger, hold);
:mod:`~formflight.network.links` makes every per-message decision from
``(seed, sender, receiver, message index)`` alone, so that the sampled engine and a
receiver in another process (the distributed runtime) decide alike.
"""

from .links import LinkBank as LinkBank
from .links import LinkChannel as LinkChannel
from .links import message_bytes as message_bytes
from .links import stream_seed as stream_seed
from .model import HOLDS as HOLDS
from .model import Delay as Delay
from .model import Dropout as Dropout
from .model import Loss as Loss
from .model import NetworkModel as NetworkModel
from .model import Switching as Switching
from .model import Trigger as Trigger
from .switching import graph_sequence as graph_sequence
from .switching import joint_reachability as joint_reachability
from .switching import switch_tick as switch_tick
