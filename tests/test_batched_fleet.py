"""The batched quadrotor fleet (``[plant] fleet = "batched"``) against the per-vehicle
RotorPy path it mirrors, and numpy's legacy random stream against its compiled mirror
(those two pairs, one step from random states and the stream, run in
``tests/test_pairs.py::test_compiled_mirror_equals_reference``).

Tolerances. With a fixed-step RK4 on both sides (:class:`RotorPyFleet` with
``integrator="RK4"`` drives RotorPy's own ``Multirotor._s_dot_fn`` and ``SE3Control``) the
two paths evaluate the same formulas in a different order, so they differ by rounding
only: at most a few hundred ulps of each quantity per physics step (the SE3 controller,
four derivative evaluations and the update are each a few dozen operations), summed over
the steps since the attitude and motor loops are contracting. ``tol = steps * 256 * eps *
scale`` bounds that; measured errors are 1e-16 .. 1e-15 m (see docs/quadrotors.md).
Against RotorPy's default adaptive RK45 (``solve_ivp``, rtol 1e-3, atol 1e-6 per 2 ms
step) the difference is the two integrators' truncation error, measured over 10 s.
"""

from __future__ import annotations

import importlib

import numba as nb
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from formflight.errors import SimulationError
from formflight.kernels import mt19937 as mt
from formflight.plants import VehicleSpec, WindSpec
from formflight.plants.batched import BatchedFleet, dryden_coefficients
from formflight.plants.fleet import RotorPyFleet

EPS = np.finfo(float).eps
#: every vehicle parameter set RotorPy ships, as the name or the module of a parameter file
SHIPPED = {
    "crazyflie": None,
    "hummingbird": None,
    "crazyflie-brushless": "rotorpy.vehicles.crazyfliebrushless_params",
    "px4-sih-quadx": "rotorpy.vehicles.px4_sihsim_quadx_params",
}
GUST = WindSpec("dryden", velocity=[0.5, 0.0, 0.0], sigma=[0.3, 0.3, 0.1], seed=7)


def _spec(name: str, **kw: object) -> VehicleSpec:
    module = SHIPPED[name]
    if module is None:
        return VehicleSpec(vehicle=name, **kw)  # type: ignore[arg-type]
    params = dict(importlib.import_module(module).quad_params)
    return VehicleSpec(vehicle=f"{name}.toml", params=params, **kw)  # type: ignore[arg-type]


# -- numpy's legacy stream, compiled -------------------------------------------------------
@nb.njit(cache=False)
def _draws(key, pos, has, gauss, i, kinds, scale, out):  # type: ignore[no-untyped-def]
    for k in range(kinds.shape[0]):
        if kinds[k] == 0:
            out[k] = mt.uniform(key, pos, i, -1.0, 1.0)
        else:
            out[k] = mt.normal(key, pos, has, gauss, i, 0.0, scale)


@settings(max_examples=25)
@given(
    seed=st.integers(0, 2**32 - 1),
    kinds=st.lists(st.integers(0, 1), min_size=1, max_size=2000),
    scale=st.floats(0.0, 10.0),
)
def legacy_stream_pair(seed: int, kinds: list, scale: float) -> None:
    """numpy's ``RandomState`` draws and state against :mod:`formflight.kernels.mt19937`."""
    key, pos, has, gauss = mt.streams(np.array([seed, seed + 1]))
    out = np.empty(len(kinds))
    _draws(key, pos, has, gauss, 1, np.array(kinds), scale, out)
    rs = np.random.RandomState(seed + 1)
    ref = [rs.uniform(-1, 1) if k == 0 else rs.normal(scale=scale) for k in kinds]
    assert (out == np.array(ref)).all()  # bit for bit
    mine, theirs = mt.state_of(key, pos, has, gauss, 1), rs.get_state()
    assert (mine[1] == theirs[1]).all() and mine[2:] == theirs[2:]
    untouched = np.random.RandomState(seed).get_state()
    assert (key[0] == untouched[1]).all() and pos[0] == untouched[2]


def test_dryden_coefficients_are_rotorpys() -> None:
    from rotorpy.wind.dryden_utils import DrydenWind

    ref = DrydenWind(0.5, 0, 0, 0.3, 0.3, 0.1, 2.0)
    mine = dryden_coefficients(GUST, 0.002)
    for x, g in enumerate((ref.wx_gust, ref.wy_gust, ref.wz_gust)):
        dt = 0.002
        theirs = (
            1.0 + 2 * g.delta / dt + 4 * g.gamma / dt / dt,
            2.0 - 8 * g.gamma / dt / dt,
            1.0 - 2 * g.delta / dt + 4 * g.gamma / dt / dt,
            g.alpha + 2 * g.beta / dt,
            2 * g.alpha,
            g.alpha - 2 * g.beta / dt,
        )
        assert mine[x].tolist() == list(theirs)


# -- one physics step from random valid states ---------------------------------------------
def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


@settings(max_examples=30)
@given(
    name=st.sampled_from(sorted(SHIPPED)),
    command=st.sampled_from(["cmd_motor_speeds", "cmd_acc"]),
    aero=st.booleans(),
    seed=st.integers(0, 2**31),
)
def quadrotor_step_pair(name: str, command: str, aero: bool, seed: int) -> None:
    """Random attitude, body rates, rotor speeds, velocity, wind and command: the batched
    step and RotorPy's equations through RK4 agree to rounding."""
    rng = np.random.default_rng(seed)
    wind = rng.normal(0.0, 2.0, 3)
    spec = _spec(name, command=command, aero=aero, wind=WindSpec("constant", velocity=wind))
    n, h = 4, spec.physics_step
    p, v = rng.normal(0, 3, (n, 3)), rng.normal(0, 2, (n, 3))
    ref, mine = RotorPyFleet(spec, p, v, h, integrator="RK4"), BatchedFleet(spec, p, v, h)
    lo, hi = spec.params["rotor_speed_min"], spec.params["rotor_speed_max"]
    for i in range(n):
        state = {
            "x": p[i].copy(),
            "v": v[i].copy(),
            "q": _unit(rng.normal(size=4)),
            "w": rng.normal(0.0, 3.0, 3),
            "wind": np.zeros(3),
            "rotor_speeds": rng.uniform(lo, hi, 4),
        }
        ref.states[i] = {k: a.copy() for k, a in state.items()}
        mine.s[i] = np.concatenate([state[k] for k in ("x", "v", "q", "w", "wind", "rotor_speeds")])
    u = rng.normal(0.0, 6.0, (n, 3))
    pa, va, pb, vb = p.copy(), v.copy(), p.copy(), v.copy()
    clipped_ref = ref.advance(0.0, pa, va, u)
    clipped = mine.advance(0.0, pb, vb, u)
    assert (clipped == clipped_ref).all()
    for i in range(n):
        got = mine.state(i)
        for k, want in ref.states[i].items():
            scale = max(1.0, float(np.abs(want).max()))
            assert np.abs(got[k] - want).max() <= 256 * EPS * scale, (k, got[k], want)


# -- whole flights -------------------------------------------------------------------------
def _fly(spec: VehicleSpec, seconds: float, integrator: str = "RK4", n: int = 2) -> dict:
    """Both paths flown ``seconds`` under the same PD law plus a multisine (100 Hz)."""
    dt = 0.01
    rng = np.random.default_rng(3)
    p0, v0 = rng.normal(0, 0.5, (n, 3)), rng.normal(0, 0.3, (n, 3))
    ref = RotorPyFleet(spec, p0, v0, dt, integrator=integrator)  # type: ignore[arg-type]
    mine = BatchedFleet(spec, p0, v0, dt)
    pa, va, pb, vb = p0.copy(), v0.copy(), p0.copy(), v0.copy()
    out = {"p": 0.0, "v": 0.0, "steps": 0, "clipped_differ": 0}
    for k in range(round(seconds / dt)):
        t = k * dt
        wave = np.sin(t * np.array([1.3, 2.1, 0.7]) + np.arange(n)[:, None])
        u = -2.0 * pa - 2.5 * va + 1.5 * wave
        ca, cb = ref.advance(t, pa, va, u), mine.advance(t, pb, vb, u)
        out["clipped_differ"] += int((ca != cb).sum())
        out["p"] = max(out["p"], float(np.abs(pa - pb).max()))
        out["v"] = max(out["v"], float(np.abs(va - vb).max()))
        out["steps"] += ref.n_sub
    out["ref"], out["mine"] = ref, mine
    return out


@pytest.mark.parametrize("name", sorted(SHIPPED))
@pytest.mark.parametrize("wind", [None, "sinusoid", "dryden"])
def test_flights_agree_to_rounding_with_the_same_rk4(name: str, wind: str | None) -> None:
    winds = {
        None: None,
        "sinusoid": WindSpec("sinusoid", amplitude=[1.0, 0.5, 0.2], frequency=[0.5, 1, 2]),
        "dryden": GUST,
    }
    spec = _spec(name, wind=winds[wind])
    got = _fly(spec, 1.0)
    scale = 2.0  # m, m/s: the flights' size
    assert got["p"] <= got["steps"] * 256 * EPS * scale
    assert got["v"] <= got["steps"] * 256 * EPS * scale
    assert got["clipped_differ"] == 0
    ref, mine = got["ref"], got["mine"]
    for i in range(2):  # the same gusts, bit for bit: the streams drew the same numbers
        assert (mine.state(i)["wind"] == ref.states[i]["wind"]).all()
        theirs, ours = ref._rng[i], mine.random_state(i)
        if mine.draws:  # (without gusts or motor noise the draws change nothing: not drawn)
            assert (theirs[1] == ours[1]).all() and theirs[2:] == ours[2:]
    assert (mine.saturation_fraction == ref.saturation_fraction).all()


def test_motor_noise_is_drawn_as_rotorpy_draws_it() -> None:
    params = dict(importlib.import_module(SHIPPED["px4-sih-quadx"]).quad_params)  # type: ignore[arg-type]
    params.update(motor_noise_std=5.0, k_flap=1e-6, k_d=1e-5, k_z=1e-5, k_h=1e-4)
    spec = VehicleSpec(vehicle="noisy.toml", params=params, wind=GUST)
    got = _fly(spec, 0.5)
    assert 0 < got["p"] <= got["steps"] * 256 * EPS * 2.0
    ref, mine = got["ref"], got["mine"]
    assert np.abs(mine.state(0)["rotor_speeds"] - ref.states[0]["rotor_speeds"]).max() < 1e-9


@pytest.mark.slow
@pytest.mark.parametrize("name, bound", [("crazyflie", 1e-8), ("hummingbird", 1e-4)])
def test_ten_seconds_against_rotorpys_adaptive_rk45(name: str, bound: float) -> None:
    """RotorPy's own step (adaptive RK45) against the batched RK4 over a 10 s gusty
    flight: the truncation errors of the two integrators (docs/quadrotors.md)."""
    got = _fly(_spec(name, wind=GUST), 10.0, integrator="RK45", n=1)
    assert got["p"] <= bound


def test_an_unflyable_command_is_a_simulation_error() -> None:
    for fleet in (BatchedFleet, RotorPyFleet):
        plant = fleet(VehicleSpec(), np.zeros((2, 3)), np.zeros((2, 3)), 0.01)
        p, v = np.zeros((2, 3)), np.zeros((2, 3))
        for u in ([0.0, 0.0, -9.81], [3.0, 0.0, -9.81]):
            with pytest.raises(SimulationError, match="no attitude") as info:
                plant.advance(0.5, p, v, np.array([[0.0, 0.0, 0.0], u]))
            assert info.value.drone == 2 and info.value.time == 0.5
