"""How to integrate one flight: :class:`SimulationSettings`, the one owner of the
settings (horizon, sampling, tolerances, integrator, controller rate, Riccati path, ...).
The file schema and the command-line options derive from its fields' :class:`Setting`
metadata through :func:`setting_fields`."""

from __future__ import annotations

import functools
import typing
from dataclasses import dataclass, field, fields
from typing import Any, Literal

import numpy as np

from ..errors import ScenarioError, quoted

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


def bounded(name: str, value: Any, setting: Setting) -> float:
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
                object.__setattr__(self, f.name, bounded(name, value, f.setting))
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
