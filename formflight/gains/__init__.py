"""The one owner of the drones' gains: the reference or compiled backend, chosen once
(:func:`solver_for`), with its Riccati caches and the one retry policy."""

from .chord import ChordCare as ChordCare
from .retry import restart_once as restart_once
from .solver import CompiledGains as CompiledGains
from .solver import GainSolver as GainSolver
from .solver import ReferenceGains as ReferenceGains
from .solver import RiccatiMethod as RiccatiMethod
from .solver import solver_for as solver_for
