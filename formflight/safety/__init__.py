"""The per-drone safety filter: the paper's law proposes a command, the filter disposes.

Each drone, each tick, turns the law's command into the closest command that keeps a
braking barrier against every drone it senses and its actuator limit (a small
least-distance problem), using only its nominal model, its own state and the sensed
drones' positions and velocities. :mod:`.spec` holds the settings, :mod:`.barrier` the
maths and the numpy reference, :mod:`.filter` the one interface the engines call (its
compiled mirror is :mod:`formflight.kernels.safety`); :mod:`.conditioning` what the law's
internal model does while the filter changes its command (``conditioning =
"back_calculation"``; mirror :mod:`formflight.kernels.safety_condition`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ..lazy import lazy_attributes
from .spec import FILTER_KINDS as FILTER_KINDS
from .spec import BarrierFilter as BarrierFilter

if TYPE_CHECKING:
    from .barrier import CHANGED as CHANGED
    from .barrier import FALLBACK as FALLBACK
    from .barrier import KEPT as KEPT
    from .barrier import BarrierParams as BarrierParams
    from .barrier import Outcome as Outcome
    from .filter import SafetyFilter as SafetyFilter

#: imported on first use: the maths load scipy, the filter numba (the settings are all a
#: scenario file needs)
_LAZY = {
    "CHANGED": ".barrier",
    "FALLBACK": ".barrier",
    "KEPT": ".barrier",
    "BarrierParams": ".barrier",
    "Outcome": ".barrier",
    "SafetyFilter": ".filter",
}

__getattr__ = lazy_attributes(__name__, _LAZY, globals())
