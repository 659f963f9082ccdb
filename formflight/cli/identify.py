"""``formflight identify``: the nominal model of a RotorPy vehicle from a closed-loop flight.

Flies the vehicle about hover (:func:`formflight.plants.identify.identify`), prints the
identified ``E, Gamma`` and lag beside the drag-derived nominal, and a ``[drones]`` snippet
to paste into a scenario file.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

import click
import numpy as np

from ..errors import ScenarioError, quoted
from ..plants import COMMANDS, FLEETS, VEHICLES, VehicleSpec
from ..plants.identify import BAND_HZ, DEFAULT_DURATION, Identification, identify
from .exits import friendly, stoppable

log = logging.getLogger(__name__)

#: Flights longer than this (s of flight) show a progress bar.
_BAR_AFTER = 2.0


def _spec(vehicle: str, command: str, aero: bool, fleet: str = "auto") -> VehicleSpec:
    """The vehicle named, or the RotorPy parameter file at the path ``vehicle``."""
    kw: Any = {"command": command, "aero": aero, "fleet": fleet}
    if vehicle in VEHICLES:
        return VehicleSpec(vehicle=vehicle, **kw)
    from ..scenario.read import read_document

    path = Path(vehicle)
    if not path.is_file():
        raise ScenarioError(
            "plant.vehicle",
            f"{quoted(vehicle)} is neither {' nor '.join(VEHICLES)} nor a parameter file",
        )
    try:
        params = read_document(path)
    except ScenarioError as exc:
        raise ScenarioError("plant.vehicle", f"{path}: {exc.message}") from None
    return VehicleSpec(vehicle=vehicle, params=params, **kw)


def _matrix(m: np.ndarray) -> str:
    rows = ", ".join("[" + ", ".join(f"{x:.4g}" for x in row) + "]" for row in m)
    return f"[{rows}]"


def snippet(r: Identification) -> str:
    """The ``[drones]`` lines of a scenario file that give the law the identified model.

    The diagonals only: the vehicles are symmetric, and the off-diagonal terms the fit
    finds are the size of its own error (the table prints their largest)."""
    E, G = np.diag(np.diag(r.E)), np.diag(np.diag(r.Gamma))
    return "\n".join(
        [
            f"# {r.vehicle} ({r.command}, aero {'on' if r.aero else 'off'}): "
            f"identified by `formflight identify` (seed {r.seed}, {r.duration:g} s)",
            "[drones]",
            f"E_nom = {_matrix(E)}",
            f"Gamma_nom = {_matrix(G)}",
        ]
    )


def _off(m: np.ndarray) -> float:
    return float(np.abs(m - np.diag(np.diag(m))).max())


def format_identification(r: Identification) -> str:
    """The table ``formflight identify`` prints."""
    head = (
        f"{r.vehicle} ({r.command}, aero {'on' if r.aero else 'off'}): {r.duration:g} s about "
        f"hover at {r.rate_hz:g} Hz, seed {r.seed}, excitation {r.amplitude:.3g} m/s^2 peak "
        f"per axis, max speed {r.max_speed:.2f} m/s, motors saturated {100 * r.saturation:.1f}%"
    )
    cols = (
        "axis   E_id      E_drag    dE      Gamma_id  Gamma_0   dGamma  tau [s]  R^2     "
        "rms [m/s^2]"
    )
    lines = [
        head,
        "" if r.limit is None else r.limit.describe(),
        "",
        "fitted: v' = E v + Gamma w + bias, w' = (u - w)/tau per axis; E_drag, Gamma_0: "
        "nominal_model() (rotor drag at hover, I); dE, dGamma: identified - nominal",
        cols,
    ]
    for i, ax in enumerate("xyz"):
        lines.append(
            f"{ax:<6} {r.E[i, i]:<+9.4f} {r.E_nom[i, i]:<+9.4f} {r.dE[i, i]:<+7.3f} "
            f"{r.Gamma[i, i]:<9.4f} {r.Gamma_nom[i, i]:<9.4f} {r.dGamma[i, i]:<+7.3f} "
            f"{r.tau[i]:<8.4f} {r.r2[i]:<7.4f} {r.rms[i]:.4f}"
        )
    lines += [
        f"off-diagonal max |E_ij| {_off(r.E):.3g} 1/s, |Gamma_ij| {_off(r.Gamma):.3g}; "
        f"bias [{', '.join(f'{b:+.3g}' for b in r.bias)}] m/s^2",
        "ignoring the lag (v' = E v + Gamma u): E diag "
        f"[{', '.join(f'{x:+.3f}' for x in np.diag(r.E_nolag))}], Gamma diag "
        f"[{', '.join(f'{x:.3f}' for x in np.diag(r.Gamma_nolag))}], R^2 "
        f"[{', '.join(f'{x:.3f}' for x in r.r2_nolag)}]",
        "",
        snippet(r),
    ]
    return "\n".join(lines)


@click.command("identify")
@click.argument("vehicle")
@click.option(
    "--command",
    type=click.Choice(list(COMMANDS)),
    default="cmd_motor_speeds",
    show_default=True,
    help="How the acceleration command reaches the motors (as [plant] command).",
)
@click.option(
    "--duration",
    type=float,
    default=DEFAULT_DURATION,
    show_default=True,
    help="Seconds of flight (RotorPy takes about 1 ms of wall time per 2 ms step).",
)
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of the excitation.")
@click.option("--no-aero", is_flag=True, help="Fly without RotorPy's aerodynamic drag.")
@click.option(
    "--fleet",
    type=click.Choice(list(FLEETS)),
    default="auto",
    show_default=True,
    help="batched: the compiled RK4 kernel; rotorpy (auto, for one vehicle): RotorPy's step.",
)
@click.option("--json", "as_json", is_flag=True, help="Print the result as JSON.")
@click.option("--no-progress", is_flag=True, help="Hide the progress bar.")
@stoppable
@friendly
def identify_cmd(
    vehicle: str,
    command: str,
    duration: float,
    seed: int,
    no_aero: bool,
    fleet: str,
    as_json: bool,
    no_progress: bool,
) -> None:
    """Identify E_nom, Gamma_nom of the RotorPy VEHICLE from a short closed-loop flight.

    VEHICLE is crazyflie, hummingbird or a file of RotorPy parameters (quad_params keys,
    TOML or YAML). The vehicle hovers under a gentle PD position loop plus a seeded
    multisine excitation; v' = E v + Gamma u, with a first-order lag tau per axis, is fitted
    to the flown velocities and commands. Prints the identified values beside the
    drag-derived nominal and a [drones] snippet for a scenario file.
    """
    spec = _spec(vehicle, command, not no_aero, fleet)
    show = not no_progress and duration > _BAR_AFTER
    bar: Any = None
    if show:
        from tqdm.auto import tqdm

        bar = tqdm(total=duration, unit="s", leave=False, desc="flying", delay=0.5)

    def step(flown: float) -> None:
        bar.update(flown - bar.n)

    try:
        result = identify(spec, duration=duration, seed=seed, progress=step if show else None)
    finally:
        if bar is not None:
            bar.close()
    if as_json:
        out = result.to_dict()
        out["snippet"] = snippet(result)
        click.echo(json.dumps(out, indent=2))
    else:
        click.echo(format_identification(result))
    if duration < 1.0 / BAND_HZ[0]:
        log.warning(
            "%g s is under one period of the slowest excitation (%g s): E is poorly "
            "determined; fly longer for numbers to use",
            duration,
            1.0 / BAND_HZ[0],
        )
    if result.saturation > 0:
        log.warning(
            "the motors were at a limit on %.1f%% of the steps; the fit assumes none",
            100 * result.saturation,
        )
