"""The Remark-1 leader builder: minimal exosystems that reproduce their closed-form paths."""

import numpy as np
import pytest
import scipy.integrate
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st

from formflight.core.leader import Leader, paper_leader
from formflight.core.leader_spec import (
    LeaderSpec,
    Sinusoid,
    minimal_realisation,
    polynomial_leader,
    signal_degree,
)
from formflight.errors import ScenarioError

HORIZON = np.linspace(0.0, 60.0, 241)


def _rel_err(leader: Leader, spec: LeaderSpec, t: np.ndarray = HORIZON) -> float:
    ref = spec.evaluate(t)
    return float(np.abs(leader.output(t) - ref).max() / max(np.abs(ref).max(), 1e-300))


def test_paper_path_gives_the_paper_exosystem_exactly():
    spec = LeaderSpec(((), (0.0, 1.0), ()), (Sinusoid.on_axis("z", 1.0, 0.3),))
    built, paper = spec.build(), paper_leader(0.3)
    for name in ("S0", "W0", "r0"):
        assert np.array_equal(getattr(built, name), getattr(paper, name)), name
    assert np.array_equal(built.alpha0, paper.alpha0)
    # s^4 + w^2 s^2
    np.testing.assert_allclose(spec.minimal_polynomial(), [0.0, 0.09, 0.0, 0.0], atol=1e-15)
    assert spec.degree == built.phi == 4


def test_helix_and_polynomial_signals():
    spec = LeaderSpec(
        ((), (), (0.0, 0.5)),
        (Sinusoid(0.1, (20.0, 20.0, 0.0), (np.pi / 2, 0.0, 0.0)),),
    )
    leader = spec.build()
    t = np.array([0.0, 3.0, 17.5])
    expect = np.stack([20 * np.cos(0.1 * t), 20 * np.sin(0.1 * t), 0.5 * t], axis=1)
    np.testing.assert_allclose(leader.output(t), expect, rtol=1e-12, atol=1e-12)
    assert leader.phi == 4
    np.testing.assert_allclose(leader.alpha0, [0.0, 0.01, 0.0, 0.0], atol=1e-15)

    cubic = polynomial_leader(x=[1.0, 2.0, 0.0, -0.5], z=[3.0])
    assert cubic.phi == 4 and cubic.q == 4
    np.testing.assert_array_equal(cubic.alpha0, np.zeros(4))  # minimal polynomial s^4
    np.testing.assert_allclose(
        cubic.output(np.array([2.0]))[0], [1 + 4 - 4.0, 0.0, 3.0], rtol=1e-13
    )


def test_repeated_frequencies_share_one_mode_and_cancel():
    same = LeaderSpec(
        ((), (), ()),
        (Sinusoid.on_axis("x", 1.0, 0.5), Sinusoid.on_axis("y", 2.0, 0.5, 1.0)),
    )
    assert same.build().phi == 2
    tol = LeaderSpec(
        ((), (), ()),
        (Sinusoid.on_axis("x", 1.0, 0.5), Sinusoid.on_axis("x", 1.0, 0.5 * (1 + 1e-12))),
    )
    assert tol.build().phi == 2
    cancel = LeaderSpec(
        ((), (0.0, 1.0), ()),
        (Sinusoid.on_axis("z", 1.0, 0.3), Sinusoid.on_axis("z", -1.0, 0.3)),
    )
    leader = cancel.build()
    assert leader.phi == 2  # the sinusoids cancel: only the ramp is left
    assert _rel_err(leader, cancel) < 1e-12


def test_negative_and_zero_frequencies():
    spec = LeaderSpec(
        ((1.0,), (), ()),
        (
            Sinusoid.on_axis("x", 2.0, -0.4, 0.3),  # = 2 sin(0.4 t + pi - 0.3)
            Sinusoid.on_axis("y", 3.0, 0.0, 0.5),  # the constant 3 sin(0.5)
        ),
    )
    leader = spec.build()
    assert leader.phi == 1 + 2
    assert _rel_err(leader, spec) < 1e-12


def test_zero_path_is_a_constant():
    leader = LeaderSpec().build()
    assert leader.phi == 1 and leader.q == 1
    np.testing.assert_array_equal(leader.output(np.array([0.0, 5.0])), np.zeros((2, 3)))


def test_closed_form_minimal_polynomial_where_the_numerical_one_fails():
    # many widely spread modes: the Krylov construction loses the degree, the builder does not
    spec = LeaderSpec(
        ((0.0, 1.0, 0.3, -0.02, 0.001), (), ()),
        (
            Sinusoid.on_axis("x", 1.0, 0.21),
            Sinusoid.on_axis("y", 1.0, 2.35),
            Sinusoid.on_axis("z", 1.0, 2.63),
        ),
    )
    leader = spec.build()
    assert leader.phi == 5 + 6 == leader.q
    np.testing.assert_allclose(leader.alpha0, spec.minimal_polynomial(), rtol=1e-12)


def test_explicit_leader_rejects_a_wrong_minpoly():
    p = paper_leader()
    with pytest.raises(ScenarioError, match=r"leader\.minpoly"):
        Leader(p.S0, p.W0, p.r0, minpoly=np.array([0.0, 0.0, 0.0]))


def test_minimal_realisation_drops_hidden_states():
    p = paper_leader()
    S = scipy.linalg.block_diag(p.S0, [[0.0, 1.0], [-4.0, 0.0]], [[0.0]])
    W = np.concatenate([p.W0, np.zeros((3, 2)), np.ones((3, 1))], axis=1)  # 2x2 block unseen
    r = np.concatenate([p.r0, [1.0, 0.0], [0.0]])  # last state never excited
    Sm, Wm, rm = minimal_realisation(S, W, r)
    assert Sm.shape == (4, 4)
    big = Leader(S, W, r)
    small = Leader(Sm, Wm, rm)
    np.testing.assert_allclose(small.output(HORIZON), big.output(HORIZON), atol=1e-9)
    assert signal_degree(big) == 4 and big.phi == 6  # s^2 (s^2 + 0.09) (s^2 + 4)


# -- random Remark-1 specs ----------------------------------------------------------------

_coef = st.floats(-5.0, 5.0, allow_nan=False).map(lambda x: 0.0 if abs(x) < 1e-3 else x)
_poly = st.lists(_coef, min_size=0, max_size=5).map(tuple)
_freq_grid = [0.05 * k for k in range(1, 61)]  # 0.05 .. 3 rad/s, well separated


@st.composite
def leader_specs(draw):
    poly = (draw(_poly), draw(_poly), draw(_poly))
    freqs = draw(st.lists(st.sampled_from(_freq_grid), min_size=0, max_size=3))
    sins = []
    for w in freqs:
        if draw(st.booleans()):
            sins.append(
                Sinusoid.on_axis(
                    draw(st.sampled_from("xyz")),
                    draw(st.floats(0.1, 10.0)) * draw(st.sampled_from([-1.0, 1.0])),
                    w * draw(st.sampled_from([-1.0, 1.0])),
                    draw(st.floats(-np.pi, np.pi)),
                )
            )
        else:
            amp = tuple(draw(st.floats(0.1, 10.0)) for _ in range(3))
            ph = tuple(draw(st.floats(-np.pi, np.pi)) for _ in range(3))
            sins.append(Sinusoid(w, amp, ph))  # type: ignore[arg-type]
    return LeaderSpec(poly, tuple(sins))


def _expected_minpoly(spec: LeaderSpec) -> np.ndarray:
    """``s^(d+1) prod_w (s^2 + w^2)``, computed here independently of the builder."""
    degree = max((k for c in spec.polynomial for k, x in enumerate(c) if x != 0), default=-1)
    phasors: dict[float, np.ndarray] = {}
    for s in spec.sinusoids:
        # A sin(w t + ph) is the imaginary part of A exp(i ph) exp(i w t); a negative w
        # flips the sign of the whole phasor's conjugate: A sin(-w t + ph) = -A sin(w t - ph)
        amp, ph = np.asarray(s.amplitude), np.asarray(s.phase)
        phasor = amp * np.exp(1j * ph) if s.omega > 0 else -amp * np.exp(-1j * ph)
        w = round(abs(s.omega), 9)
        phasors[w] = phasors.get(w, 0) + phasor
    live = [w for w, p in phasors.items() if np.abs(p).max() > 1e-9]
    if degree < 0 and not live:
        return np.zeros(1)  # the zero path counts as a constant: minimal polynomial s
    poly = np.concatenate([[1.0], np.zeros(degree + 1)])
    for w in live:
        poly = np.convolve(poly, [1.0, 0.0, w * w])
    return poly[1:]


@settings(max_examples=150, deadline=None, derandomize=True)
@given(leader_specs())
def test_random_specs_reproduce_their_signal_with_the_right_degree(spec):
    leader = spec.build()
    assert _rel_err(leader, spec) < 1e-9
    expected = _expected_minpoly(spec)
    assert leader.phi == expected.shape[0] == spec.degree
    np.testing.assert_allclose(leader.alpha0, expected, rtol=1e-9, atol=1e-12)
    assert leader.q == leader.phi  # minimal: one state per degree
    if leader.phi > 1 or np.abs(leader.W0).max() > 0:
        assert signal_degree(leader) == leader.phi  # nothing unobservable or unexcited


@settings(max_examples=40, deadline=None, derandomize=True)
@given(leader_specs())
def test_built_exosystem_integrates_to_the_signal(spec):
    """The exosystem ODE itself (not just expm) reproduces the closed form over the horizon."""
    leader = spec.build()
    t = np.linspace(0.0, 30.0, 31)
    sol = scipy.integrate.solve_ivp(
        lambda _t, r: leader.S0 @ r,
        (0.0, 30.0),
        leader.r0,
        t_eval=t,
        rtol=1e-12,
        atol=1e-12,
        method="DOP853",
    )
    ref = spec.evaluate(t)
    scale = max(np.abs(ref).max(), 1.0)
    assert np.abs(sol.y.T @ leader.W0.T - ref).max() / scale < 1e-8
