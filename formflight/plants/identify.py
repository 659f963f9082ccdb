"""The nominal model of a RotorPy vehicle identified from a short closed-loop flight.

:func:`identify` flies one vehicle about hover under a gentle PD position loop (natural
frequency :data:`PD_OMEGA`, well below the attitude and motor loops) plus a seeded
random-phase multisine on each axis, records the velocity ``v_k`` and the held command
``u_k`` at the controller rate, and fits the law's model ``v' = E v + Gamma u`` to them.

Both fits are on exact zero-order-hold relations: the fleet holds ``u`` over each
controller period, so for a linear plant ``v_{k+1} = Ad v_k + Bd u_k + c`` holds exactly,
where a continuous fit on finite differences ``(v_{k+1} - v_k) / dt`` carries an ``O(dt)``
bias of its own; ``[[E, Gamma, c], [0, 0, 0]] = logm([[Ad, Bd, c], [0, I, 0], [0, 0, 1]])
/ dt`` then undoes the discretisation. The multisine frequencies are dealt out among the
axes, so the three excitations are nearly uncorrelated and full 3x3 matrices are
identifiable.

What the double integrator cannot express is the lag of the attitude and motor loops
between the command and the acceleration. The reported ``E, Gamma`` are therefore those of
``v' = E v + Gamma w + c`` with ``w_i' = (u_i - w_i) / tau_i``, fitted (nonlinear least
squares on the one-step prediction, through the exact discretisation of that lagged
model) together with the lag ``tau`` per axis. The plain fit ``v' = E v + Gamma u + c`` is
kept beside it (``E_nolag``): it has to absorb the lag, to first order
``u(t - tau) ~ u - tau u'``, and through the PD loop ``u = -kp p - kd v + r`` and the
excitation's own derivative that shows as a positive E and a Gamma below 1 whose size
depends on the excitation's band, not on the vehicle alone. The band, :data:`BAND_HZ`,
ends at 1 Hz: the first-order lag stands in for the attitude loop and the motors (a
higher-order chain), which it matches well below ``1 / (2 pi tau)``.

Deterministic given ``seed`` (RotorPy's own draws are seeded by the fleet).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import ScenarioError
from .choice import vehicle_fleet
from .command_limit import CommandLimit
from .vehicle import G, VehicleSpec, max_acceleration, nominal_model

#: Natural frequency (rad/s) and damping of the stabilising PD position loop.
PD_OMEGA, PD_ZETA = 1.0, 0.7
#: Band of the multisine excitation, Hz: above the PD loop, up to where the lag shows.
BAND_HZ = (0.1, 1.0)
#: Multisine lines (shared out among the three axes).
LINES = 36
#: Largest per-axis excitation peak, m/s^2, and its share of the vehicle's headroom.
MAX_AMPLITUDE, HEADROOM_SHARE = 2.0, 0.2
#: Default flight, s: about 10 s of wall time on one core (RotorPy steps ~1 ms each).
DEFAULT_DURATION = 12.0
#: Fewest samples a fit takes.
MIN_SAMPLES = 200
_AXES = "xyz"


@dataclass(frozen=True, eq=False)
class Identification:
    """What :func:`identify` found for one vehicle; per-axis arrays are (3,) in x, y, z.

    ``E, Gamma`` (3, 3), ``bias`` (3,) m/s^2 and ``tau`` (3,) s: the fit of
    ``v' = E v + Gamma w + bias``, ``w_i' = (u_i - w_i) / tau_i`` (the double integrator
    behind a first-order lag per axis); ``rms`` (m/s^2) and ``r2``: its residual on the
    acceleration ``(v_{k+1} - v_k) / dt`` per axis. ``E_nolag, Gamma_nolag, rms_nolag,
    r2_nolag``: the plain double-integrator fit ``v' = E v + Gamma u + bias``, which has to
    absorb the lag. ``E_nom, Gamma_nom``: the drag-derived
    :func:`~formflight.plants.vehicle.nominal_model`. ``saturation``: fraction of physics
    steps with a motor at a limit (the fit assumes none); ``max_speed``: largest
    |velocity component| flown, m/s.
    """

    vehicle: str
    command: str
    aero: bool
    duration: float
    rate_hz: float
    seed: int
    amplitude: float
    samples: int
    E: np.ndarray
    Gamma: np.ndarray
    bias: np.ndarray
    tau: np.ndarray
    rms: np.ndarray
    r2: np.ndarray
    E_nolag: np.ndarray
    Gamma_nolag: np.ndarray
    rms_nolag: np.ndarray
    r2_nolag: np.ndarray
    E_nom: np.ndarray
    Gamma_nom: np.ndarray
    saturation: float
    max_speed: float
    limit: CommandLimit | None = None  # what the vehicle flies (plants.command_limit)

    @property
    def dE(self) -> np.ndarray:
        """The "true" damping uncertainty the nominal leaves: ``E - E_nom``."""
        return self.E - self.E_nom

    @property
    def dGamma(self) -> np.ndarray:
        """The "true" input-gain uncertainty: ``Gamma - Gamma_nom``."""
        return self.Gamma - self.Gamma_nom

    def to_dict(self) -> dict[str, Any]:
        """Plain data (lists for arrays), as ``formflight identify --json`` prints it."""
        out: dict[str, Any] = {
            k: getattr(self, k)
            for k in ("vehicle", "command", "aero", "duration", "rate_hz", "seed")
        }
        out["amplitude"], out["samples"] = self.amplitude, self.samples
        for k in ("E", "Gamma", "bias", "tau", "rms", "r2"):
            out[k] = getattr(self, k).tolist()
        out["no_lag"] = {
            "E": self.E_nolag.tolist(),
            "Gamma": self.Gamma_nolag.tolist(),
            "rms": self.rms_nolag.tolist(),
            "r2": self.r2_nolag.tolist(),
        }
        out["nominal"] = {"E_nom": self.E_nom.tolist(), "Gamma_nom": self.Gamma_nom.tolist()}
        out["uncertainty"] = {"dE": self.dE.tolist(), "dGamma": self.dGamma.tolist()}
        out["saturation"], out["max_speed"] = self.saturation, self.max_speed
        if self.limit is not None:
            lim = self.limit
            out["command_limit"] = {
                "f_min": lim.f_min, "f_max": lim.f_max, "up": lim.up, "down": lim.down,
                "max_tilt_deg": float(np.rad2deg(lim.max_tilt)), "sideways": lim.sideways,
            }  # fmt: skip
        return out


def excitation(n: int, dt: float, amplitude: float, seed: int) -> np.ndarray:
    """(n, 3) random-phase multisine, peak ``amplitude`` per axis: :data:`LINES`
    log-spaced frequencies across :data:`BAND_HZ`, dealt round-robin to the axes so that
    no two axes share one (their excitations are then nearly uncorrelated)."""
    rng = np.random.default_rng(seed)
    freqs = np.geomspace(BAND_HZ[0], BAND_HZ[1], LINES)
    phases = rng.uniform(0.0, 2.0 * np.pi, LINES)
    t = np.arange(n) * dt
    out = np.zeros((n, 3))
    for j, (f, phase) in enumerate(zip(freqs, phases)):
        out[:, j % 3] += np.sin(2.0 * np.pi * f * t + phase)
    return out * (amplitude / np.abs(out).max(axis=0))


def default_amplitude(params: dict[str, Any]) -> float:
    """Per-axis excitation peak (m/s^2): :data:`MAX_AMPLITUDE`, or less for a vehicle whose
    headroom above hover (:func:`~formflight.plants.vehicle.max_acceleration`) is small."""
    return float(min(MAX_AMPLITUDE, HEADROOM_SHARE * max_acceleration(params)))


def _zoh_fit(v: np.ndarray, u: np.ndarray, dt: float) -> tuple[np.ndarray, ...]:
    """``(E, Gamma, bias, rms, r2)`` of ``v_{k+1} = Ad v_k + Bd u_k + c`` (all axes)."""
    X = np.column_stack([v[:-1], u, np.ones(len(u))])  # (K, 7)
    dv = v[1:] - v[:-1]
    theta, *_ = np.linalg.lstsq(X, dv, rcond=None)  # dv = (Ad - I) v + Bd u + c
    res = dv - X @ theta
    M = np.zeros((7, 7))
    M[:3, :3] = theta[:3].T + np.eye(3)
    M[:3, 3:] = theta[3:].T
    M[3:, 3:] = np.eye(4)
    from scipy.linalg import logm  # scipy is imported by the fit, not by the module

    L = np.real(logm(M)) / dt
    return (L[:3, :3], L[:3, 3:6], L[:3, 6], *_quality(res, dv, dt))


def _quality(res: np.ndarray, dv: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """RMS (m/s^2) and R^2 of the acceleration residual, per column."""
    tot = ((dv - dv.mean(axis=0)) ** 2).sum(axis=0)
    return np.sqrt((res**2).mean(axis=0)) / dt, 1.0 - (res**2).sum(axis=0) / tot


def _lagged(u: np.ndarray, tau: np.ndarray, dt: float) -> np.ndarray:
    """``w_k`` (K, 3) of ``w' = (u - w) / tau`` per axis under the held ``u_k``, from rest."""
    from scipy.signal import lfilter

    w = np.empty_like(u)
    for i in range(u.shape[1]):
        a = np.exp(-dt / tau[i])
        w[:, i] = lfilter([0.0, 1.0 - a], [1.0, -a], u[:, i])
    return w


def _lag_step(
    E: np.ndarray, Gamma: np.ndarray, c: np.ndarray, tau: np.ndarray, dt: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(Ad, Bw, Bu, bc)``: ``v_{k+1} = Ad v_k + Bw w_k + Bu u_k + bc`` exactly, for
    ``v' = E v + Gamma w + c``, ``w' = (u - w) / tau`` with ``u`` held over ``dt``."""
    M = np.zeros((10, 10))
    M[:3, :3], M[:3, 3:6], M[:3, 9] = E, Gamma, c
    M[3:6, 3:6] = -np.diag(1.0 / tau)
    M[3:6, 6:9] = np.diag(1.0 / tau)
    from scipy.linalg import expm

    top = expm(M * dt)[:3]
    return top[:, :3], top[:, 3:6], top[:, 6:9], top[:, 9]


def _lag_fit(v: np.ndarray, u: np.ndarray, dt: float, tau0: np.ndarray) -> tuple[np.ndarray, ...]:
    """``(E, Gamma, bias, tau, rms, r2)`` of the lag model, all axes at once, by nonlinear
    least squares on the one-step prediction of ``v_{k+1}`` (the lag state ``w`` is a
    function of ``u`` and ``tau`` alone, so the residual is an equation error)."""
    dv = v[1:] - v[:-1]

    def unpack(x: np.ndarray) -> tuple[np.ndarray, ...]:
        return x[:9].reshape(3, 3), x[9:18].reshape(3, 3), x[18:21], np.exp(x[21:24])

    def residual(x: np.ndarray) -> np.ndarray:
        E, Gamma, c, tau = unpack(x)
        Ad, Bw, Bu, bc = _lag_step(E, Gamma, c, tau, dt)
        w = _lagged(u, tau, dt)
        pred = v[:-1] @ (Ad - np.eye(3)).T + w @ Bw.T + u @ Bu.T + bc
        return (dv - pred).ravel()

    from scipy.optimize import least_squares

    x0 = np.concatenate([np.zeros(9), np.eye(3).ravel(), np.zeros(3), np.log(tau0)])
    sol = least_squares(residual, x0, method="lm", x_scale="jac")
    E, Gamma, c, tau = unpack(sol.x)
    return (E, Gamma, c, tau, *_quality(sol.fun.reshape(dv.shape), dv, dt))


def _tau_guess(v: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
    """Per axis, the best lag of a coarse grid (each with a linear fit of ``v_{k+1}`` on
    ``v_k, w_k, u_k, 1``): where the nonlinear fit starts."""
    dv = v[1:] - v[:-1]
    ones = np.ones(len(u))
    taus = np.geomspace(dt / 5.0, 1.0, 24)
    out = np.empty(3)
    for i in range(3):
        costs = []
        for tau in taus:
            w = _lagged(u[:, i : i + 1], np.array([tau]), dt)[:, 0]
            X = np.column_stack([v[:-1, i], w, u[:, i], ones])
            theta, *_ = np.linalg.lstsq(X, dv[:, i], rcond=None)
            costs.append(float(((dv[:, i] - X @ theta) ** 2).sum()))
        out[i] = taus[int(np.argmin(costs))]
    return out


def identify(
    spec: VehicleSpec,
    duration: float = DEFAULT_DURATION,
    rate_hz: float = 100.0,
    seed: int = 0,
    amplitude: float | None = None,
    progress: Callable[[float], None] | None = None,
) -> Identification:
    """Fly ``spec``'s vehicle ``duration`` s about hover and identify ``E, Gamma`` and the lag.

    ``rate_hz``: the controller rate (its period a whole number of ``spec.physics_step``);
    ``amplitude``: per-axis peak of the excitation, m/s^2 (default
    :func:`default_amplitude`); ``progress``: called with the seconds flown after each
    second of flight."""
    if not (np.isfinite(rate_hz) and rate_hz > 0):
        raise ScenarioError("rate_hz", f"must be > 0 Hz, got {rate_hz!r}")
    dt = 1.0 / rate_hz
    n = round(duration * rate_hz) if np.isfinite(duration) else 0
    if n < MIN_SAMPLES:
        raise ScenarioError(
            "duration", f"must give at least {MIN_SAMPLES} samples ({MIN_SAMPLES * dt:g} s)"
        )
    amp = default_amplitude(spec.params) if amplitude is None else float(amplitude)
    if not (np.isfinite(amp) and 0 < amp <= max_acceleration(spec.params)):
        raise ScenarioError("amplitude", f"must be in (0, {max_acceleration(spec.params):.3g}]")
    if not 0 <= seed < 2**63:
        raise ScenarioError("seed", f"must be >= 0, got {seed}")
    kp, kd = PD_OMEGA**2, 2.0 * PD_ZETA * PD_OMEGA
    r = excitation(n, dt, amp, seed)
    fleet = vehicle_fleet(spec, np.zeros((1, 3)), np.zeros((1, 3)), dt)
    p, v = np.zeros((1, 3)), np.zeros((1, 3))
    vs, us = np.zeros((n + 1, 3)), np.zeros((n, 3))
    per_second = max(1, round(rate_hz))
    for k in range(n):
        u = -kp * p - kd * v + r[k]
        u[0, 2] = max(u[0, 2], -0.5 * G)  # never ask for less than half the hover thrust
        us[k] = u[0]
        fleet.advance(k * dt, p, v, u)
        vs[k + 1] = v[0]
        if progress is not None and (k + 1) % per_second == 0:
            progress((k + 1) * dt)
    if not np.isfinite(vs).all():
        raise ScenarioError("plant.vehicle", "the identification flight diverged")
    E0, G0, _, rms0, r20 = _zoh_fit(vs, us, dt)
    E, Gamma, bias, tau, rms, r2 = _lag_fit(vs, us, dt, _tau_guess(vs, us, dt))
    E_nom, Gamma_nom = nominal_model(spec.params, spec.aero)
    return Identification(
        vehicle=spec.vehicle,
        command=spec.command,
        aero=spec.aero,
        duration=n * dt,
        rate_hz=float(rate_hz),
        seed=int(seed),
        amplitude=amp,
        samples=n,
        E=E,
        Gamma=Gamma,
        bias=bias,
        tau=tau,
        rms=rms,
        r2=r2,
        E_nolag=E0,
        Gamma_nolag=G0,
        rms_nolag=rms0,
        r2_nolag=r20,
        E_nom=E_nom,
        Gamma_nom=Gamma_nom,
        saturation=float(fleet.saturation_fraction[0]),
        max_speed=float(np.abs(vs).max()),
        limit=CommandLimit.of(spec.params),
    )
