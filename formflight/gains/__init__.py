"""The one owner of the drones' gains: Riccati solves, their caches and retry policy."""

from .chord import ChordCare as ChordCare
from .solver import GainSolver as GainSolver
from .solver import RiccatiMethod as RiccatiMethod
