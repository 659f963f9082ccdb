"""The scenario: everything that defines one flight, immutable and validated on construction.

:class:`SimulationSettings` (how to integrate) is the one owner of the settings; the file
schema and the command-line options derive from its fields. :func:`paper_scenario` is the
paper's Section 5.
"""

from __future__ import annotations

import functools
import json
import typing
from dataclasses import dataclass, field, fields, replace
from typing import Any, Literal

import numpy as np

from ..core.assumptions import finite_array
from ..core.graph import Graph, paper_graph
from ..core.leader import Leader, paper_leader
from ..core.plant import Plant
from ..errors import ScenarioError, control_character, quoted
from ..network import NetworkModel
from ..plants import Actuation, VehicleSpec
from ..safety import BarrierFilter
from ..shows.plan import ShowPlan
from .bounds import (
    network_error,
    per_drone_actuation,
    result_size_error,
    safety_error,
    vehicle_error,
)
from .serial import gc_paused, stored_dict, stored_graph, swarm_json
from .show_model import show_dict, show_error, show_from_dict

IntegratorMethod = Literal["DOP853", "RK45", "Radau", "BDF", "LSODA"]
RiccatiPath = Literal["fast", "reference"]
#: the internal model's initial state: zero (the paper), or the one that starts each drone
#: toward its own slot (``core.internal_model.slot_start``)
ModelStart = Literal["zero", "slot"]
Mode = Literal["continuous", "sampled"]
#: scipy ``solve_ivp`` integrators a scenario may name.
INTEGRATORS: tuple[str, ...] = typing.get_args(IntegratorMethod)
#: Bounds on the work one run may ask for, checked before it starts: the horizon (s) and
#: the controller ticks of a sampled run (the size of its results: ``bounds``).
MAX_DURATION = 1e6
MAX_TICKS = 10_000_000
#: Longest name of a run or a leader, in characters (plots and tables show it).
MAX_NAME = 200
#: The integrator's tightest tolerances: scipy raises any rtol below 100 eps (2.2e-14) to
#: it, and with an atol of 1e-300 no step size meets the tolerance where a state crosses 0.
MIN_RTOL = 1e-13
MIN_ATOL = 1e-20


@dataclass(frozen=True)
class Setting:
    """What one field of :class:`SimulationSettings` means to a file and to the command line.

    ``doc`` describes the key of a file's ``[simulation]`` table (the JSON schema shows
    it), ``flag_help`` the command-line option ``flag`` (default ``--field-name``).
    ``minimum`` is a lower bound on a number, strict unless ``inclusive``. ``in_file``:
    a file must give the key (its default serves the Python API only).
    """

    doc: str
    flag_help: str
    flag: str | None = None
    minimum: float | None = None
    inclusive: bool = False
    in_file: bool = False
    #: stored with a result only when not the default (a key added later: the results of
    #: runs that leave it alone stay byte for byte what they were)
    stored_if_set: bool = False


def _meta(**setting: Any) -> dict[str, Setting]:
    return {"setting": Setting(**setting)}


@dataclass(frozen=True)
class SettingField:
    """One field of :class:`SimulationSettings`: name, default, choices (a Literal) and meaning."""

    name: str
    default: Any
    choices: tuple[str, ...] | None
    setting: Setting

    @property
    def switch(self) -> bool:
        """Whether the setting is on or off (a ``bool``: ``--flag/--no-flag``)."""
        return isinstance(self.default, bool)


@functools.cache
def setting_fields() -> tuple[SettingField, ...]:
    """The fields of :class:`SimulationSettings` in order, read by the file schema and the CLI."""
    hints = typing.get_type_hints(SimulationSettings)
    out = []
    for f in fields(SimulationSettings):
        choices = typing.get_args(hints[f.name]) if typing.get_origin(hints[f.name]) else None
        out.append(SettingField(f.name, f.default, choices, f.metadata["setting"]))
    return tuple(out)


def _bounded(name: str, value: Any, setting: Setting) -> float:
    """``value`` as a finite float above ``setting.minimum`` (if any), else an error."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ScenarioError(name, f"must be a number, got {quoted(value)}") from None
    low = setting.minimum
    below = low is not None and (x < low or (x == low and not setting.inclusive))
    if not np.isfinite(x) or below:
        bound = "" if low is None else f" {'>=' if setting.inclusive else '>'} {low:g}"
        raise ScenarioError(name, f"must be a finite number{bound}, got {x:g}")
    return x


@dataclass(frozen=True)
class SimulationSettings:
    """How to integrate: horizon and sampling (s), tolerances, integrator, Riccati path.

    The one owner of the settings: each field's :class:`Setting` (its ``metadata``) gives
    the file schema (:mod:`formflight.scenario.schema`) and the command-line options
    (:mod:`formflight.cli.options`) their descriptions, bounds and choices.
    """

    duration: float = field(
        default=100.0,
        metadata=_meta(
            doc="simulated horizon in s (> 0)",
            flag_help="Simulated horizon in s [default: the scenario's [simulation] duration; "
            "100 s for the paper].",
            minimum=0,
            in_file=True,
        ),
    )
    sample_interval: float = field(
        default=0.05,
        metadata=_meta(
            doc="interval between saved samples in s (> 0)",
            flag_help="Interval between saved samples in s [default: the scenario's "
            "[simulation] sample_interval; 0.05 s for the paper].",
            minimum=0,
            in_file=True,
        ),
    )
    rtol: float = field(
        default=1e-8,
        metadata=_meta(
            doc="continuous mode: relative tolerance of the integrator (>= 1e-13, float64's "
            "reach; default 1e-8)",
            flag_help="Continuous mode: relative tolerance of the integrator, >= 1e-13 "
            "[default: the scenario's [simulation] rtol, else 1e-8].",
            minimum=MIN_RTOL,
            inclusive=True,
        ),
    )
    atol: float = field(
        default=1e-10,
        metadata=_meta(
            doc="continuous mode: absolute tolerance of the integrator (>= 1e-20; default 1e-10)",
            flag_help="Continuous mode: absolute tolerance of the integrator, >= 1e-20 "
            "[default: the scenario's [simulation] atol, else 1e-10].",
            minimum=MIN_ATOL,
            inclusive=True,
        ),
    )
    method: IntegratorMethod = field(
        default="DOP853",
        metadata=_meta(
            doc="scipy solve_ivp integrator",
            flag_help="Continuous mode: the scipy solve_ivp integrator [default: the "
            "scenario's [simulation] method, else DOP853].",
        ),
    )
    riccati: RiccatiPath = field(
        default="fast",
        metadata=_meta(
            doc="Riccati path: 'fast' (batched, structured) or 'reference' (scipy)",
            flag_help="Riccati path: batched and structure-exploiting (fast) or scipy per "
            "drone on the full equation (reference) [default: the scenario's, else fast].",
        ),
    )
    mode: Mode = field(
        default="continuous",
        metadata=_meta(
            doc="continuous closed loop, or sampled-data controllers",
            flag_help="Continuous-time closed loop or the sampled-data (digital) controller "
            "with zero-order hold [default: the scenario's [simulation] mode, else "
            "continuous].",
        ),
    )
    rate_hz: float = field(
        default=100.0,
        metadata=_meta(
            doc="sampled mode: controller rate in Hz (> 0)",
            flag_help="Sampled mode: controller rate in Hz [default: the scenario's "
            "[simulation] rate_hz, else 100].",
            flag="--rate",
            minimum=0,
        ),
    )
    gain_tolerance: float = field(
        default=1e-4,
        metadata=_meta(
            doc="sampled mode: refresh a drone's gains when alpha moved more",
            flag_help="Sampled mode: recompute a drone's gains when its alpha moved more than "
            "this (relative; 0 = on every tick) [default: the scenario's, else 1e-4].",
            minimum=0,
            inclusive=True,
        ),
    )

    model_start: ModelStart = field(
        default="zero",
        metadata=_meta(
            doc="the internal model's initial state: 'zero' (the paper: the law's first "
            "commands pull every drone toward the origin) or 'slot' (toward its own slot)",
            flag_help="The law's internal model starts at zero (the paper: its first "
            "commands pull every drone toward the origin) or where they pull each drone "
            "toward its own slot (slot) [default: the scenario's, else zero].",
            stored_if_set=True,
        ),
    )
    save_internal: bool = field(
        default=False,
        metadata=_meta(
            doc="also store the law's internal states zeta (observer) and z (internal "
            "model) at every sample (not by formflight swarm)",
            flag_help="Also store the law's internal states zeta (observer) and z (internal "
            "model) in the result file [default: the scenario's, else off].",
        ),
    )
    record_timing: bool = field(
        default=False,
        metadata=_meta(
            doc="store the run's wall time (wall_time_s) in the result file, which then "
            "differs between identical runs",
            flag_help="Store the run's wall time in the result file (identical runs then "
            "differ) [default: the scenario's, else off: it is in summary.txt only].",
        ),
    )

    def __post_init__(self) -> None:
        for f in setting_fields():
            name, value = f"simulation.{f.name}", getattr(self, f.name)
            if f.switch:
                if not isinstance(value, bool | np.bool_):
                    raise ScenarioError(name, f"must be true or false, got {quoted(value)}")
                object.__setattr__(self, f.name, bool(value))
            elif f.choices is not None:
                if value not in f.choices:
                    valid = ", ".join(map(repr, f.choices))
                    raise ScenarioError(name, f"unknown {quoted(value)}; use one of {valid}")
            else:
                object.__setattr__(self, f.name, _bounded(name, value, f.setting))
        if self.duration > MAX_DURATION:
            raise ScenarioError(
                "simulation.duration", f"{self.duration:g} s is longer than {MAX_DURATION:g} s"
            )
        if self.sample_interval > self.duration:
            raise ScenarioError(
                "simulation.sample_interval",
                f"{self.sample_interval:g} s is longer than the duration {self.duration:g} s",
            )
        ticks = self.sample_interval * self.rate_hz
        if self.mode == "sampled" and ticks < 1 - 1e-9:
            raise ScenarioError(
                "simulation.rate_hz",
                f"{self.rate_hz:g} Hz is less than one controller tick per sample "
                f"({self.sample_interval:g} s); raise it to at least {1 / self.sample_interval:g}",
            )
        if self.mode == "sampled" and self.duration * self.rate_hz > MAX_TICKS:
            raise ScenarioError(
                "simulation.rate_hz",
                f"{self.rate_hz:g} Hz for {self.duration:g} s is "
                f"{self.duration * self.rate_hz:.3g} controller ticks; a run may have at most "
                f"{MAX_TICKS:,}",
            )
        if self.mode == "sampled" and abs(ticks - round(ticks)) > 1e-9 * max(ticks, 1.0):
            raise ScenarioError(
                "simulation.sample_interval",
                f"{self.sample_interval:g} s is not a whole number of controller periods "
                f"(1/{self.rate_hz:g} s); pick a multiple of {1 / self.rate_hz:g} s",
            )

    @property
    def n_samples(self) -> int:
        """Number of saved samples, ``len(self.times)``, without building them."""
        n = int(np.floor(self.duration / self.sample_interval + 1e-9))
        return n + 1 + int(self.duration - n * self.sample_interval > 1e-9 * self.duration)

    @property
    def times(self) -> np.ndarray:
        """Sample times ``0, dt, 2 dt, ...`` up to and including the duration when it fits."""
        n = int(np.floor(self.duration / self.sample_interval + 1e-9))
        t = np.arange(n + 1) * self.sample_interval
        t[-1] = min(t[-1], self.duration)  # 6 * 0.05 may round to just above 0.3
        if self.duration - t[-1] > 1e-9 * self.duration:
            t = np.append(t, self.duration)
        return t


#: What the safety radius means, to a file (``[safety] radius``) and to the command line
#: (``--safety-radius``); :class:`Safety` owns the setting.
SAFETY_RADIUS_DOC = (
    "safety radius in m (>= 0; 0, the default, checks nothing): a run whose drones come "
    "closer to each other than this warns and exits with status 3"
)
SAFETY_RADIUS_HELP = (
    "Warn and exit with status 3 (after writing every file) when two drones come closer "
    "than R m [default: the scenario's [safety] radius; 0 = no check]."
)


@dataclass(frozen=True)
class Safety:
    """The safety radius in m: two drones closer than it at any sample violate it (0: off);
    ``filter``: the per-drone barrier filter that keeps them apart (None: off, the law's
    commands fly as they are)."""

    radius: float = 0.0
    filter: BarrierFilter | None = None

    def __post_init__(self) -> None:
        object.__setattr__(
            self,
            "radius",
            _bounded("safety.radius", self.radius, Setting("", "", minimum=0, inclusive=True)),
        )
        if self.filter is not None and self.radius <= 0.0:
            raise ScenarioError(
                "safety.radius",
                'the barrier filter (safety.filter = "barrier") keeps drones this far apart: '
                "set a radius > 0 m (or --safety-radius R)",
            )

    def to_dict(self) -> dict[str, Any]:
        """Plain data; the filter's settings beside the radius."""
        return {"radius": self.radius, **({} if self.filter is None else self.filter.to_dict())}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Safety:
        """The safety :meth:`to_dict` describes."""
        return cls(float(d.get("radius", 0.0)), BarrierFilter.from_dict(d))


def _per_drone(name: str, value: Any, n: int) -> np.ndarray:
    """(n,) positive gains from one number for every drone or one per drone."""
    arr = finite_array(name, [value] * n if np.ndim(value) == 0 else value, (n,))
    if np.any(arr <= 0):
        raise ScenarioError(name, f"every value must be > 0, got {arr.tolist()}")
    return arr


@dataclass(frozen=True, eq=False)
class Gains:
    """Observer gains ``mu_alpha, mu_zeta`` and controller gain ``kappa``, each (N,)."""

    mu_alpha: np.ndarray
    mu_zeta: np.ndarray
    kappa: np.ndarray

    @classmethod
    def of(cls, n: int, mu_alpha: object, mu_zeta: object, kappa: object) -> Gains:
        return cls(
            _per_drone("gains.mu_alpha", mu_alpha, n),
            _per_drone("gains.mu_zeta", mu_zeta, n),
            _per_drone("gains.kappa", kappa, n),
        )

    def permuted(self, perm: np.ndarray) -> Gains:
        return Gains(self.mu_alpha[perm], self.mu_zeta[perm], self.kappa[perm])


@dataclass(frozen=True, eq=False)
class Scenario:
    """One flight: leader, graph, formation, drones, gains and integration settings.

    ``formation`` (N, 3) offsets ``p_fi`` in m; ``p_init, v_init`` (N, 3) in m and m/s.
    Observer and internal-model states start at zero, as in the paper.
    """

    leader: Leader
    graph: Graph
    formation: np.ndarray
    plant: Plant
    p_init: np.ndarray
    v_init: np.ndarray
    gains: Gains
    simulation: SimulationSettings = field(default_factory=SimulationSettings)
    name: str = "scenario"
    safety: Safety = field(default_factory=Safety)
    network: NetworkModel | None = None  # unreliable links (sampled mode only)
    #: the drones' actuator limits and the law's anti-windup remedy
    actuation: Actuation = field(default_factory=Actuation)
    #: the true plant: None for the paper's double integrators, else RotorPy vehicles
    vehicle: VehicleSpec | None = None
    #: a show's plan: shapes flown in turn and who takes which slot (None: ``formation``)
    show: ShowPlan | None = None

    def __post_init__(self) -> None:
        n = self.graph.n_drones
        if self.plant.n_drones != n:
            raise ScenarioError(
                "drones", f"{self.plant.n_drones} drones in the plant but {n} in the graph"
            )
        object.__setattr__(
            self, "formation", finite_array("formation.offsets", self.formation, (n, 3))
        )
        object.__setattr__(self, "p_init", finite_array("drones.p_init", self.p_init, (n, 3)))
        object.__setattr__(self, "v_init", finite_array("drones.v_init", self.v_init, (n, 3)))
        for attr in ("mu_alpha", "mu_zeta", "kappa"):
            if getattr(self.gains, attr).shape != (n,):
                raise ScenarioError(f"gains.{attr}", f"needs one value per drone ({n})")
        if len(self.name) > MAX_NAME:
            raise ScenarioError("name", f"is {len(self.name)} characters long; at most {MAX_NAME}")
        for key, text in (("name", self.name), ("leader.name", self.leader.name)):
            bad = control_character(text)
            if bad is not None:
                raise ScenarioError(
                    key, f"contains the control character {bad}; use printable characters"
                )
        err = result_size_error(self.simulation, n, self.leader.phi)
        if err is not None:
            raise err
        if self.network is not None:
            network_error(self.network, self.simulation)
            cut = self.network.link_dropout_error(self.graph.src, self.graph.dst, n)
            if cut is not None:
                raise ScenarioError(f"network.dropouts[{cut[0]}].to", cut[1])
        u_max = self.actuation.u_max
        limited = u_max is not None and bool(np.isfinite(np.asarray(u_max, dtype=float)).all())
        safety_error(self.safety, self.simulation, self.network is not None, limited)
        object.__setattr__(self, "actuation", per_drone_actuation(self.actuation, n))
        if self.vehicle is not None:
            vehicle_error(self.vehicle, self)
        if self.show is not None:
            show_error(self.show, self.formation)

    @property
    def send_ratio(self) -> int:
        """Controller ticks per send slot (1 without a ``[network]`` table)."""
        if self.network is None or self.network.rate_hz is None:
            return 1
        return round(self.simulation.rate_hz / self.network.rate_hz)

    @property
    def n_drones(self) -> int:
        return self.graph.n_drones

    @property
    def phi(self) -> int:
        return self.leader.phi

    def with_settings(self, **changes: Any) -> Scenario:
        """A copy with some :class:`SimulationSettings` fields replaced."""
        return replace(self, simulation=replace(self.simulation, **changes))

    def with_safety_radius(self, radius: float | None) -> Scenario:
        """A copy with the safety radius ``radius`` (m); None keeps the scenario's."""
        return self if radius is None else replace(self, safety=replace(self.safety, radius=radius))

    def with_safety(self, radius: float | None = None, **changes: Any) -> Scenario:
        """A copy with the safety radius ``radius`` (m; None keeps the scenario's) and the
        ``[safety]`` keys ``changes`` (``filter``, ``sensing_radius``, ``gain``, ...)."""
        if radius is None and not changes:
            return self
        d = self.safety.to_dict()
        if radius is not None:
            d["radius"] = radius
        if changes.get("filter") == "none":
            d = {"radius": d["radius"]}
            changes = {k: v for k, v in changes.items() if k == "filter"}
        d.update(changes)
        return replace(self, safety=Safety.from_dict(d))

    def relabelled(self, perm: np.ndarray) -> Scenario:
        """The same flight with drone ``perm[k]`` (0-based) renamed drone ``k``."""
        perm = np.asarray(perm)
        return replace(
            self,
            graph=self.graph.relabel(perm),
            formation=self.formation[perm],
            plant=self.plant.permuted(perm),
            p_init=self.p_init[perm],
            v_init=self.v_init[perm],
            gains=self.gains.permuted(perm),
            actuation=self.actuation.permuted(perm),
            network=None if self.network is None else self.network.permuted(perm, self.n_drones),
            show=None if self.show is None else self.show.permuted(perm),
        )

    def to_dict(self) -> dict[str, Any]:
        """Plain-data description (lists of numbers), stored with every result."""
        with gc_paused():
            return self._described(self._swarm_dict())

    def _swarm_dict(self) -> dict[str, Any]:
        """The entries of :meth:`to_dict` that grow with the swarm."""
        return {
            "graph": {"edges": [list(e) for e in self.graph.edges]},
            "formation": self.formation.tolist(),
            "drones": {
                "E_nom": self.plant.E_nom.tolist(),
                "Gamma_nom": self.plant.Gamma_nom.tolist(),
                "dE": self.plant.dE.tolist(),
                "dGamma": self.plant.dGamma.tolist(),
                "p_init": self.p_init.tolist(),
                "v_init": self.v_init.tolist(),
                **self.actuation.to_dict(),
            },
            "gains": {
                "mu_alpha": self.gains.mu_alpha.tolist(),
                "mu_zeta": self.gains.mu_zeta.tolist(),
                "kappa": self.gains.kappa.tolist(),
            },
        }

    def _described(self, swarm: dict[str, Any]) -> dict[str, Any]:
        """:meth:`to_dict` around the swarm's entries ``swarm`` (:meth:`_swarm_dict`)."""
        return {
            "name": self.name,
            "leader": self.leader.to_dict(),
            **swarm,
            "simulation": {
                f.name: getattr(self.simulation, f.name)
                for f in setting_fields()
                if not f.setting.stored_if_set or getattr(self.simulation, f.name) != f.default
            },
            "safety": self.safety.to_dict(),
            **({} if self.network is None else {"network": self.network.to_dict()}),
            "plant": {"model": "double-integrator"}
            if self.vehicle is None
            else self.vehicle.to_dict(),
            **show_dict(self.show),
        }

    def to_json(self) -> str:
        """``json.dumps(self.to_dict())``, the swarm's entries serialised once for the
        scenarios that share them (a command's, the engine's copy, the stream's: they differ
        in their settings alone; one serialisation of 100,000 drones took 3 s)."""
        swarm = swarm_json(self)
        items = self._described(swarm).items()
        return (
            "{"
            + ", ".join(
                f"{json.dumps(k)}: {swarm[k] if k in swarm else json.dumps(v)}" for k, v in items
            )
            + "}"
        )

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Scenario:
        """The scenario :meth:`to_dict` describes, exactly (``from_dict(s.to_dict())`` flies
        as ``s`` does, bit for bit)."""
        drones, gains, n = d["drones"], d["gains"], len(d["formation"])
        known = {f.name for f in setting_fields()}
        plant = d.get("plant", {"model": "double-integrator"})
        return cls(
            leader=Leader.from_dict(d["leader"]),
            graph=stored_graph(n, d["graph"]["edges"]),
            formation=np.array(d["formation"], dtype=float),
            plant=Plant(*(np.array(drones[k], dtype=float) for k in _PLANT_KEYS)),
            p_init=np.array(drones["p_init"], dtype=float),
            v_init=np.array(drones["v_init"], dtype=float),
            gains=Gains.of(n, *(np.array(gains[k], dtype=float) for k in _GAIN_KEYS)),
            simulation=SimulationSettings(
                **{k: v for k, v in d["simulation"].items() if k in known}
            ),
            name=d["name"],
            safety=Safety.from_dict(d.get("safety", {})),
            network=None if "network" not in d else NetworkModel.from_dict(d["network"]),
            actuation=Actuation.from_dict(drones),
            vehicle=None if plant["model"] != "rotorpy" else VehicleSpec.from_dict(plant),
            show=show_from_dict(d),
        )

    @classmethod
    def from_dataset(cls, ds: Any) -> Scenario:
        """The scenario a result dataset (an ``xarray.Dataset``, or anything with its
        ``attrs``) was flown from, rebuilt from its ``scenario`` attribute."""
        return stored_scenario(ds.attrs)


_PLANT_KEYS = ("E_nom", "Gamma_nom", "dE", "dGamma")
_GAIN_KEYS = ("mu_alpha", "mu_zeta", "kappa")


def stored_scenario(attrs: Any, source: str | None = None, max_q: int | None = None) -> Scenario:
    """:meth:`Scenario.from_dataset` of a result's global attributes ``attrs``; with
    ``max_q``, a stored leader of more states is refused before it is built."""
    d = stored_dict(attrs, source)
    s0 = d.get("leader", {}).get("S0") if isinstance(d.get("leader"), dict) else None
    if max_q is not None and isinstance(s0, list) and len(s0) > max_q:
        raise ScenarioError(
            "leader.S0", f"the stored leader has q = {len(s0)}; at most {max_q}", source
        )
    try:
        with gc_paused():
            return Scenario.from_dict(d)
    except ScenarioError as exc:
        raise ScenarioError(exc.field, exc.message, source) from None
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise ScenarioError(
            "scenario",
            f"the stored scenario cannot be read ({type(exc).__name__}: {exc}); was the file "
            "written by another version of formflight?",
            source,
        ) from None


#: The paper's three gain sets ``(mu_alpha, mu_zeta, kappa)`` of its Section 5.
PAPER_GAIN_SETS: dict[int, tuple[float, float, float]] = {
    1: (0.1, 5.0, 0.5),
    2: (1.0, 10.0, 0.5),
    3: (1.0, 10.0, 2.0),
}


def paper_scenario(gain_set: int = 1) -> Scenario:
    """The paper's Section 5 scenario with gain set 1, 2 or 3."""
    if gain_set not in PAPER_GAIN_SETS:
        raise ScenarioError("gain_set", f"must be 1, 2 or 3, got {gain_set!r}")
    n = 5
    i = np.arange(1, n + 1, dtype=float)
    unc = i[:, None, None] * np.eye(3)  # dE_i = dGamma_i = i I3
    plant = Plant(
        E_nom=np.broadcast_to(-2.0 * np.eye(3), (n, 3, 3)),
        Gamma_nom=np.broadcast_to(np.eye(3), (n, 3, 3)),
        dE=unc,
        dGamma=unc,
    )
    formation = np.array([[0.0, 0, 0], [-5, -5, -1], [5, -5, -1], [-10, -10, -2], [10, -10, -2]])
    p_init = np.array([[0.0, -10, 10], [0, -5, 10], [0, 0, 10], [0, 5, 10], [0, 10, 10]])
    mu_a, mu_z, kappa = PAPER_GAIN_SETS[gain_set]
    return Scenario(
        leader=paper_leader(0.3),
        graph=paper_graph(),
        formation=formation,
        plant=plant,
        p_init=p_init,
        v_init=np.zeros((n, 3)),
        gains=Gains.of(n, mu_a, mu_z, kappa),
        simulation=SimulationSettings(),
        name=f"paper, gain set {gain_set}",
    )
