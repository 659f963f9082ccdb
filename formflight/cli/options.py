"""The simulation options of ``formflight paper`` and ``run``, derived from
:class:`~formflight.scenario.settings.SimulationSettings` (names, help texts, choices)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from ..errors import ScenarioError
from ..scenario.model import SAFETY_RADIUS_HELP, Safety
from ..scenario.settings import setting_fields
from .exits import F

#: What ``--force`` does, in every command that writes files.
FORCE_HELP = "Replace files that are already there instead of refusing to."

#: The order in which ``--help`` lists the settings' options.
_HELP_ORDER = (
    "duration",
    "rtol",
    "atol",
    "sample_interval",
    "method",
    "riccati",
    "mode",
    "rate_hz",
    "gain_tolerance",
    "model_start",
    "save_internal",
    "record_timing",
)


def _setting_options() -> list[Any]:
    by_name = {f.name: f for f in setting_fields()}
    out = []
    for name in _HELP_ORDER:
        f = by_name[name]
        flag = f.setting.flag or "--" + name.replace("_", "-")
        if f.switch:  # --flag / --no-flag; None when neither is given (the file's value)
            flag = f"{flag}/--no-{flag[2:]}"
            out.append(click.option(flag, name, default=None, help=f.setting.flag_help))
            continue
        kind: Any = float if f.choices is None else click.Choice(list(f.choices))
        out.append(click.option(flag, name, type=kind, default=None, help=f.setting.flag_help))
    return out


def _radius(ctx: click.Context, param: click.Parameter, value: float | None) -> float | None:
    """A valid radius (m) or None; a bad one is a usage error (exit status 2)."""
    if value is None:
        return None
    try:
        return Safety(value).radius
    except ScenarioError as exc:
        raise click.BadParameter(exc.message) from None


#: ``--safety-radius R`` (m), for :meth:`~formflight.scenario.model.Scenario.with_safety_radius`
safety_option = click.option(
    "--safety-radius",
    "safety_radius",
    type=float,
    default=None,
    metavar="R",
    callback=_radius,
    help=SAFETY_RADIUS_HELP,
)


#: The barrier filter's flags: option name -> (the ``[safety]`` key, type, help).
FILTER_FLAGS: dict[str, tuple[str, Any, str]] = {
    "safety_filter": (
        "filter",
        click.Choice(["none", "barrier"]),
        "Filter each drone's command to keep the safety radius from the drones it senses "
        "(barrier; sampled mode) or not (none) [default: the scenario's [safety] filter].",
    ),
    "sensing_radius": ("sensing_radius", float, "Barrier: a drone avoids the drones within "
                       "this many m [default: the scenario's [safety] sensing_radius, "
                       "else 5 safety radii]."),
    "barrier_gain": ("gain", float, "Barrier: its gain in 1/s, dh/dt >= -gain h [default: the "
                     "scenario's [safety] gain, else 4]."),
    "braking": ("braking", float, "Barrier: the deceleration it assumes, m/s^2 [default: the "
                "scenario's [safety] braking, else half the smallest u_max, or 2]."),
    "vertical_stretch": ("vertical_stretch", float, "Barrier: the keep-out ellipsoid's height "
                         "in radii (>= 1, for downwash) [default: the scenario's [safety] "
                         "vertical_stretch, else 1]."),
    "accel_margin": ("accel_margin", float, "Barrier: the model error it is kept against, "
                     "m/s^2 [default: the scenario's [safety] accel_margin, else 0]."),
    "max_speed": ("max_speed", str, "Barrier: a speed barrier in m/s, or auto (the largest "
                  "speed at which drones first sensed head on still stop apart) [default: "
                  "the scenario's [safety] max_speed, else none]."),
    "neighbours": ("neighbours", click.Choice(["sensed", "links"]), "Barrier: the "
                   "neighbours' states sensed onboard as they are, or received over the "
                   "[network] links, late or lost [default: the scenario's [safety] "
                   "neighbours, else sensed]."),
    "neighbour_accel": ("neighbour_accel", float, "Barrier over links: the largest "
                        "acceleration a drone assumes of the others, m/s^2 [default: the "
                        "scenario's [safety] neighbour_accel, else twice the largest "
                        "|Gamma_nom| u_max]."),
    "conditioning": ("conditioning", click.Choice(["none", "back_calculation"]), "Barrier: "
                     "the law's internal model while the filter changes its command, "
                     "conditioned by back-calculation or as drones.anti_windup says (none) "
                     "[default: the scenario's [safety] conditioning, else none]."),
}  # fmt: skip


def filter_overrides(kw: dict[str, Any]) -> dict[str, Any]:
    """Take the barrier filter's flags out of ``kw``: the ``[safety]`` keys given."""
    return {
        key: value
        for name, (key, _, _) in FILTER_FLAGS.items()
        if (value := kw.pop(name, None)) is not None
    }


def _filter_options() -> list[Any]:
    return [
        click.option("--" + name.replace("_", "-"), name, type=kind, default=None, help=text)
        for name, (_, kind, text) in FILTER_FLAGS.items()
    ]


def filter_options(func: F) -> F:
    """Add the barrier filter's flags (:data:`FILTER_FLAGS`; take them out of the keyword
    arguments with :func:`filter_overrides`)."""
    for opt in reversed(_filter_options()):
        func = opt(func)
    return func


def settings_options(func: F) -> F:
    """Add one option per simulation setting, ``--safety-radius`` and the filter's flags,
    then ``--out``, ``--force``, ``--no-progress``."""
    options = [
        *_setting_options(),
        safety_option,
        *_filter_options(),
        click.option(
            "--out",
            "out",
            type=click.Path(file_okay=False, path_type=Path),
            default=None,
            help="Output folder [default: results/STEM, STEM the file's name without its "
            "suffix; results/paper for formflight paper].",
        ),
        click.option("--force", is_flag=True, help=FORCE_HELP),
        click.option("--no-progress", is_flag=True, help="Hide the progress bar."),
    ]
    for opt in reversed(options):
        func = opt(func)
    return func


#: The settings that only one mode reads: the other mode would ignore them silently.
#: Sampled mode integrates the plant exactly between ticks (no ODE solver); continuous
#: mode has no controller rate and solves the gains at every evaluation.
ONLY_IN_MODE = {
    "rate_hz": "sampled",
    "gain_tolerance": "sampled",
    "rtol": "continuous",
    "atol": "continuous",
    "method": "continuous",
}


def _flag(name: str) -> str:
    f = next(f for f in setting_fields() if f.name == name)
    return f.setting.flag or "--" + name.replace("_", "-")


def refuse_inapplicable(given: dict[str, Any], mode: str) -> None:
    """Raise a :class:`ScenarioError` naming the first option of ``given`` (settings given
    on the command line) that the run's ``mode`` does not use."""
    for name in given:
        need = ONLY_IN_MODE.get(name)
        if need is not None and need != mode:
            fix = (
                "add --mode sampled"
                if need == "sampled"
                else "drop it (sampled mode integrates the plant exactly, with no ODE solver)"
            )
            raise ScenarioError(
                _flag(name), f"applies to {need} mode only and this run is {mode}; {fix}"
            )


def overrides(**kw: Any) -> dict[str, Any]:
    """The settings given on the command line, for :meth:`Scenario.with_settings`."""
    return {f.name: kw[f.name] for f in setting_fields() if kw.get(f.name) is not None}
