"""The drone process's allocation-free compiled tick against the numpy reference law."""

from __future__ import annotations

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from formflight.core.controller import control
from formflight.core.graph import local_innovation
from formflight.core.law import controller_model, controller_tick
from formflight.gains import solver_for
from formflight.kernels import DroneLaw
from formflight.runtime.compiled_tick import CompiledTick

PHI = 4


@given(
    seed=st.integers(0, 2**32 - 1),
    k=st.integers(0, 4),
    heard_leader=st.booleans(),
    silent=st.integers(0, 4),
)
def test_compiled_tick_is_the_reference_law(seed: int, k: int, heard_leader: bool, silent: int):
    """u and the advanced (alpha, zeta, z) equal core.law's within rounding, for random
    states, neighbours (some never heard), leader heard or not, and one or more periods."""
    rng = np.random.default_rng(seed)
    w = rng.uniform(0.1, 2.0, k)
    lw = float(rng.uniform(0.1, 2.0)) if heard_leader else 0.0
    degree = float(w.sum() + lw) or 1.0
    law = DroneLaw(
        degree, float(rng.uniform(0.5, 2)), float(rng.uniform(1, 10)), rng.normal(size=3)
    )
    alpha = np.array([1.0, 0.0, 0.09, 0.0]) + rng.normal(0, 0.1, PHI)
    zeta, z = rng.normal(size=(PHI, 3)), rng.normal(size=(3, PHI + 1))
    p, v = rng.normal(size=3), rng.normal(size=3)
    solver = solver_for(np.eye(3) * -2.0, np.eye(3), np.asarray(1.0), "fast")
    L, K = solver(alpha)
    dt = 0.01 * int(rng.integers(1, 4))
    model = controller_model(alpha, L, K, law.degree, law.mu_zeta, dt)
    heard: list[tuple[np.ndarray, np.ndarray] | None] = [
        None if r < silent else (rng.normal(size=PHI), rng.normal(size=3)) for r in range(k)
    ]
    lead = (lw, rng.normal(size=PHI), rng.normal(size=3)) if heard_leader else None
    ct = CompiledTick(PHI, w, law)
    ct.load(alpha, zeta, z)
    u = ct.tick(model, p, v, heard, lead, dt).copy()
    # the reference: the consensus sums and the period by core's numpy law
    phat = zeta[0]
    na = np.array([alpha if h is None else h[0] for h in heard]).reshape(k, PHI)
    npos = np.array([phat if h is None else h[1] for h in heard]).reshape(k, 3)
    la, lp = (None, None) if lead is None else lead[1:]
    ia = local_innovation(alpha, na, w, lw, la)
    ip = local_innovation(phat, npos, w, lw, lp)
    u_ref = control(K, p, v, z)
    a_ref, zeta_ref, z_ref = controller_tick(
        model, alpha, zeta, z, p, law.formation, ia, ip, law.degree, law.mu_alpha, dt
    )
    # a few roundings of sums of terms of size |K| |x| (~1e2): far below 1e-9
    scale = 1e-12 * (1 + np.abs(K).sum() * (np.abs(z).max() + np.abs(p).max() + 10))
    np.testing.assert_allclose(u, u_ref, rtol=0, atol=scale)
    np.testing.assert_allclose(ct.alpha, a_ref, rtol=0, atol=1e-13)
    np.testing.assert_allclose(ct.zeta, zeta_ref, rtol=0, atol=scale)
    np.testing.assert_allclose(ct.z, z_ref, rtol=0, atol=scale)
