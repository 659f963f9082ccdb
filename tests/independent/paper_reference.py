"""Independent reference implementation of the paper's control scheme.

Gao, Li, Cai, "Fully Distributed Robust Formation Flying Control of Drones Swarm
Based on Minimal Virtual Leader Information", Drones 2022, 6(10), 266.

Every equation and sign follows the paper (the symbols and equations as docs/theory.md
maps them), re-derived here without using formflight's code.
This module is a plain, slow cross-check for the main simulator: every matrix is built
exactly as the paper writes it (explicit np.kron, full Abar_i, companion matrices), both
Riccati equations are solved at every right-hand-side evaluation with the drone's current
alpha_i, and everything runs in per-drone Python loops. Only numpy and scipy are used.

State orderings (so results compare with other implementations):
  * zeta_i in R^(3 phi) is ordered as in kron(S_i, I3) zeta_i: zeta_i.reshape(phi, 3)
    row k is coefficient k, and phat_i = kron(W, I3) zeta_i = zeta_i[:3].
  * z_i in R^(3 (phi+1)) is ordered axis by axis, as in kron(I3, g_i1):
    z_i.reshape(3, phi + 1) row a is the internal model of axis a.
"""

import numpy as np
from scipy.integrate import solve_ivp
from scipy.linalg import solve_continuous_are

# ---------------------------------------------------------------------------
# Building blocks from the paper
# ---------------------------------------------------------------------------


def companion(c):
    """companion(c) for c = (c_1..c_m): m x m, ones on the superdiagonal, last row
    (-c_m, ..., -c_2, -c_1); characteristic polynomial s^m + c_1 s^(m-1) + ... + c_m."""
    c = np.asarray(c, dtype=float).ravel()
    m = c.size
    M = np.zeros((m, m))
    for k in range(m - 1):
        M[k, k + 1] = 1.0
    M[m - 1, :] = -c[::-1]
    return M


def minimal_polynomial(S0, rtol=1e-9):
    """Minimal polynomial of S0 as (phi, alpha_0).

    Finds the smallest k such that vec(S0^k) lies in the span of vec(I), ..., vec(S0^(k-1))
    (least squares on the vectorised powers; for k minimal the lower powers are linearly
    independent, so the coefficients are unique). Returns phi = k and
    alpha_0 = (a_01, ..., a_0phi) for s^phi + a_01 s^(phi-1) + ... + a_0phi.
    Works for repeated eigenvalues and Jordan blocks (it never looks at eigenvalues).
    """
    S0 = np.asarray(S0, dtype=float)
    q = S0.shape[0]
    assert S0.shape == (q, q)
    powers = [np.eye(q)]
    for k in range(1, q + 1):
        Sk = powers[-1] @ S0
        M = np.column_stack([P.ravel() for P in powers])  # q^2 x k
        target = Sk.ravel()
        scale = max(1.0, np.linalg.norm(target), max(np.linalg.norm(P) for P in powers))
        coef, *_ = np.linalg.lstsq(M, -target, rcond=None)  # S^k + sum_j coef_j S^j = 0
        resid = np.linalg.norm(M @ coef + target)
        if resid <= rtol * scale:
            # s^k + coef_{k-1} s^(k-1) + ... + coef_0  ->  a_0m = coef_{k-m}
            alpha0 = np.array([coef[k - m] for m in range(1, k + 1)])
            # least squares leaves ~1e-17 dust where a coefficient is exactly zero
            # (e.g. the paper's s^4 + omega^2 s^2); snap it so alpha_0 is exact there.
            alpha0[np.abs(alpha0) <= 1e-12 * max(1.0, np.max(np.abs(alpha0)))] = 0.0
            return k, alpha0
        powers.append(Sk)
    raise RuntimeError("minimal polynomial not found (Cayley-Hamilton violated numerically)")


def observer_gain(alpha_i):
    """Section 4: S_i = companion(alpha_i), W = e_1^T, Sigma_i > 0 solving
    Sigma S_i^T + S_i Sigma - Sigma W^T W Sigma + I_phi = 0, L_i = Sigma_i W^T."""
    phi = alpha_i.size
    S_i = companion(alpha_i)
    W = np.zeros((1, phi))
    W[0, 0] = 1.0
    # scipy solves a^T X + X a - X b r^-1 b^T X + q = 0; a = S_i^T, b = W^T gives the paper's equation.
    Sigma = solve_continuous_are(S_i.T, W.T, np.eye(phi), np.eye(1))
    L_i = Sigma @ W.T
    return S_i, W, Sigma, L_i


def observer_riccati_residual(alpha_i):
    S_i, W, Sigma, _ = observer_gain(np.asarray(alpha_i, dtype=float))
    R = Sigma @ S_i.T + S_i @ Sigma - Sigma @ W.T @ W @ Sigma + np.eye(S_i.shape[0])
    return np.max(np.abs(R))


def internal_model(alpha_i):
    """Section 5: g_i1 = companion((alpha_i, 0)), g_02 = e_{phi+1},
    G_i1 = kron(I3, g_i1), G_02 = kron(I3, g_02)."""
    phi = alpha_i.size
    g_i1 = companion(np.concatenate([alpha_i, [0.0]]))
    g_02 = np.zeros((phi + 1, 1))
    g_02[phi, 0] = 1.0
    G_i1 = np.kron(np.eye(3), g_i1)
    G_02 = np.kron(np.eye(3), g_02)
    return G_i1, G_02


def nominal_plant(E_o, Gamma_o):
    """Section 1: A = [[0, I3], [0, E]], B = [[0], [Gamma]], C = [I3, 0]."""
    A = np.block([[np.zeros((3, 3)), np.eye(3)], [np.zeros((3, 3)), E_o]])
    B = np.vstack([np.zeros((3, 3)), Gamma_o])
    C = np.hstack([np.eye(3), np.zeros((3, 3))])
    return A, B, C


def controller_gain(alpha_i, E_o, Gamma_o, kappa_i):
    """Section 6: Abar_i = [[A_i^o, 0], [G_02 C_i, G_i1]], Bbar_i = [[B_i^o], [0]],
    Lambda_i > 0 solving Lambda Abar + Abar^T Lambda - Lambda Bbar Bbar^T Lambda + I_n = 0,
    K_i = -kappa_i Bbar^T Lambda = [K_i1 (3x6), K_i2 (3 x 3(phi+1))]."""
    phi = alpha_i.size
    A, B, C = nominal_plant(E_o, Gamma_o)
    G_i1, G_02 = internal_model(alpha_i)
    nz = 3 * (phi + 1)
    n = 6 + nz
    Abar = np.block([[A, np.zeros((6, nz))], [G_02 @ C, G_i1]])
    Bbar = np.vstack([B, np.zeros((nz, 3))])
    assert Abar.shape == (n, n) and Bbar.shape == (n, 3)
    Lam = solve_continuous_are(Abar, Bbar, np.eye(n), np.eye(3))
    K = -kappa_i * (Bbar.T @ Lam)
    return K[:, :6], K[:, 6:], Abar, Bbar, Lam, K, G_i1, G_02


def controller_riccati_residual(alpha_i, E_o, Gamma_o, kappa_i=1.0):
    _, _, Abar, Bbar, Lam, _, _, _ = controller_gain(
        np.asarray(alpha_i, dtype=float),
        np.asarray(E_o, float),
        np.asarray(Gamma_o, float),
        kappa_i,
    )
    R = Lam @ Abar + Abar.T @ Lam - Lam @ Bbar @ Bbar.T @ Lam + np.eye(Abar.shape[0])
    return np.max(np.abs(R))


# ---------------------------------------------------------------------------
# Closed-loop simulation
# ---------------------------------------------------------------------------


def _layout(q, N, phi):
    """Global state: [r0 (q) | drone 1 | ... | drone N], each drone block
    [p (3), v (3), alpha (phi), zeta (3 phi), z (3 (phi+1))]."""
    nd = 6 + phi + 3 * phi + 3 * (phi + 1)
    offs = {}
    o = 0
    offs["p"] = (o, o + 3)
    o += 3
    offs["v"] = (o, o + 3)
    o += 3
    offs["alpha"] = (o, o + phi)
    o += phi
    offs["zeta"] = (o, o + 3 * phi)
    o += 3 * phi
    offs["z"] = (o, o + 3 * (phi + 1))
    o += 3 * (phi + 1)
    assert o == nd
    return nd, offs


def _unpack(y, q, N, phi):
    nd, offs = _layout(q, N, phi)
    r0 = y[:q]
    drones = []
    for i in range(N):
        base = q + i * nd
        blk = y[base : base + nd]
        drones.append({k: blk[a:b] for k, (a, b) in offs.items()})
    return r0, drones


def _drone_terms(i, drones, p0, alpha0, adjacency, E_nom, Gamma_nom, p_formation, kappa):
    """Observer, internal-model and controller quantities of drone i (0-based index;
    graph node i+1)."""
    N = len(drones)
    d = drones[i]
    node = i + 1
    alpha_i = d["alpha"]
    zeta_i = d["zeta"]
    phi = alpha_i.size

    # Section 4 observer
    S_i, W, Sigma, L_i = observer_gain(alpha_i)
    phat_i = np.kron(W, np.eye(3)) @ zeta_i

    cons_alpha = np.zeros(phi)
    cons_phat = np.zeros(3)
    for j in range(N):
        a_ij = adjacency[node, j + 1]
        if a_ij != 0.0 and j != i:
            cons_alpha = cons_alpha + a_ij * (drones[j]["alpha"] - alpha_i)
            phat_j = np.kron(W, np.eye(3)) @ drones[j]["zeta"]
            cons_phat = cons_phat + a_ij * (phat_j - phat_i)
    a_i0 = adjacency[node, 0]
    if a_i0 != 0.0:
        cons_alpha = cons_alpha + a_i0 * (alpha0 - alpha_i)
        cons_phat = cons_phat + a_i0 * (p0 - phat_i)

    # Section 6 controller (with the section 5 internal model)
    K1, K2, Abar, Bbar, Lam, K, G_i1, G_02 = controller_gain(
        alpha_i, E_nom[i], Gamma_nom[i], kappa[i]
    )
    x_i = np.concatenate([d["p"], d["v"]])
    u_i = K1 @ x_i + K2 @ d["z"]
    ehat_i = d["p"] - phat_i - p_formation[i]

    return {
        "S_i": S_i,
        "L_i": L_i,
        "phat": phat_i,
        "cons_alpha": cons_alpha,
        "cons_phat": cons_phat,
        "u": u_i,
        "ehat": ehat_i,
        "G_i1": G_i1,
        "G_02": G_02,
    }


def simulate_reference(
    S0,
    W0,
    r0,
    adjacency,
    E_nom,
    Gamma_nom,
    E_true,
    Gamma_true,
    p_formation,
    p_init,
    v_init,
    mu_alpha,
    mu_zeta,
    kappa,
    t_eval,
    rtol=1e-10,
    atol=1e-12,
    method="DOP853",
):
    """Simulate the closed loop of the paper (Sections 3-4) and return samples at t_eval.

    adjacency[i, j] = a_ij = weight of edge j -> i on nodes 0 (leader), 1..N; row 0 ignored.
    E_nom, Gamma_nom, E_true, Gamma_true: (N, 3, 3). p_formation, p_init, v_init: (N, 3).
    kappa: (N,). t_eval: increasing, starting at 0.

    Returns dict: t (T,), p, v, e, u, p_hat (T, N, 3), alpha (T, N, phi), p0 (T, 3), nfev.
    """
    S0 = np.asarray(S0, dtype=float)
    W0 = np.asarray(W0, dtype=float)
    r0 = np.asarray(r0, dtype=float).ravel()
    adjacency = np.asarray(adjacency, dtype=float)
    E_nom = np.asarray(E_nom, dtype=float)
    Gamma_nom = np.asarray(Gamma_nom, dtype=float)
    E_true = np.asarray(E_true, dtype=float)
    Gamma_true = np.asarray(Gamma_true, dtype=float)
    p_formation = np.asarray(p_formation, dtype=float)
    p_init = np.asarray(p_init, dtype=float)
    v_init = np.asarray(v_init, dtype=float)
    kappa = np.asarray(kappa, dtype=float).ravel()
    t_eval = np.asarray(t_eval, dtype=float).ravel()
    mu_alpha = float(mu_alpha)
    mu_zeta = float(mu_zeta)

    q = S0.shape[0]
    N = p_init.shape[0]
    assert S0.shape == (q, q) and W0.shape == (3, q) and r0.shape == (q,)
    assert adjacency.shape == (N + 1, N + 1)
    assert E_nom.shape == Gamma_nom.shape == E_true.shape == Gamma_true.shape == (N, 3, 3)
    assert p_formation.shape == v_init.shape == (N, 3) and kappa.shape == (N,)
    assert t_eval[0] == 0.0 and np.all(np.diff(t_eval) > 0)

    phi, alpha0 = minimal_polynomial(S0)
    nd, offs = _layout(q, N, phi)

    # Initial state: leader r0, drones p_init / v_init, all observer and
    # internal-model states zero.
    y0 = np.zeros(q + N * nd)
    y0[:q] = r0
    for i in range(N):
        base = q + i * nd
        y0[base + offs["p"][0] : base + offs["p"][1]] = p_init[i]
        y0[base + offs["v"][0] : base + offs["v"][1]] = v_init[i]

    I3 = np.eye(3)

    def rhs(t, y):
        r0_t, drones = _unpack(y, q, N, phi)
        p0 = W0 @ r0_t
        dy = np.zeros_like(y)
        dy[:q] = S0 @ r0_t  # r0' = S0 r0
        for i in range(N):
            d = drones[i]
            T = _drone_terms(i, drones, p0, alpha0, adjacency, E_nom, Gamma_nom, p_formation, kappa)
            dp = d["v"]  # p' = v
            dv = E_true[i] @ d["v"] + Gamma_true[i] @ T["u"]  # v' = E v + Gamma u (true plant)
            dalpha = mu_alpha * T["cons_alpha"]
            dzeta = np.kron(T["S_i"], I3) @ d["zeta"] + mu_zeta * (
                np.kron(T["L_i"], I3) @ T["cons_phat"]
            )
            dz = T["G_i1"] @ d["z"] + T["G_02"] @ T["ehat"]
            base = q + i * nd
            dy[base + offs["p"][0] : base + offs["p"][1]] = dp
            dy[base + offs["v"][0] : base + offs["v"][1]] = dv
            dy[base + offs["alpha"][0] : base + offs["alpha"][1]] = dalpha
            dy[base + offs["zeta"][0] : base + offs["zeta"][1]] = dzeta
            dy[base + offs["z"][0] : base + offs["z"][1]] = dz
        return dy

    sol = solve_ivp(
        rhs, (t_eval[0], t_eval[-1]), y0, method=method, t_eval=t_eval, rtol=rtol, atol=atol
    )
    if not sol.success:
        raise RuntimeError("solve_ivp failed: " + str(sol.message))

    T_ = t_eval.size
    out = {
        "t": sol.t.copy(),
        "p": np.zeros((T_, N, 3)),
        "v": np.zeros((T_, N, 3)),
        "e": np.zeros((T_, N, 3)),
        "u": np.zeros((T_, N, 3)),
        "p_hat": np.zeros((T_, N, 3)),
        "alpha": np.zeros((T_, N, phi)),
        "p0": np.zeros((T_, 3)),
        "nfev": int(sol.nfev),
    }
    for k in range(T_):
        r0_t, drones = _unpack(sol.y[:, k], q, N, phi)
        p0 = W0 @ r0_t
        out["p0"][k] = p0
        for i in range(N):
            T = _drone_terms(i, drones, p0, alpha0, adjacency, E_nom, Gamma_nom, p_formation, kappa)
            out["p"][k, i] = drones[i]["p"]
            out["v"][k, i] = drones[i]["v"]
            out["e"][k, i] = drones[i]["p"] - p0 - p_formation[i]
            out["u"][k, i] = T["u"]
            out["p_hat"][k, i] = T["phat"]
            out["alpha"][k, i] = drones[i]["alpha"]
    return out


# ---------------------------------------------------------------------------
# The paper scenario (Section 5 of the paper)
# ---------------------------------------------------------------------------


def paper_inputs(gain_set: int) -> dict:
    """Keyword arguments of simulate_reference for the paper scenario, gain set 1, 2 or 3."""
    gains = {1: (0.1, 5.0, 0.5), 2: (1.0, 10.0, 0.5), 3: (1.0, 10.0, 2.0)}
    if gain_set not in gains:
        raise ValueError("gain_set must be 1, 2 or 3")
    mu_alpha, mu_zeta, kap = gains[gain_set]
    N = 5
    omega = 0.3
    S0 = np.zeros((4, 4))
    S0[0:2, 0:2] = [[0.0, 1.0], [0.0, 0.0]]
    S0[2:4, 2:4] = [[0.0, 1.0], [-(omega**2), 0.0]]
    W0 = np.array([[0.0, 0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]])
    r0 = np.array([0.0, 1.0, 0.0, omega])
    adjacency = np.zeros((N + 1, N + 1))
    for j, i in [(0, 1), (1, 2), (1, 3), (2, 3), (2, 4), (3, 5)]:  # edge j -> i
        adjacency[i, j] = 1.0
    E_nom = np.array([-2.0 * np.eye(3) for _ in range(N)])
    Gamma_nom = np.array([np.eye(3) for _ in range(N)])
    E_true = np.array([-2.0 * np.eye(3) + (i + 1) * np.eye(3) for i in range(N)])
    Gamma_true = np.array([np.eye(3) + (i + 1) * np.eye(3) for i in range(N)])
    p_formation = np.array(
        [
            [0.0, 0.0, 0.0],
            [-5.0, -5.0, -1.0],
            [5.0, -5.0, -1.0],
            [-10.0, -10.0, -2.0],
            [10.0, -10.0, -2.0],
        ]
    )
    p_init = np.array(
        [
            [0.0, -10.0, 10.0],
            [0.0, -5.0, 10.0],
            [0.0, 0.0, 10.0],
            [0.0, 5.0, 10.0],
            [0.0, 10.0, 10.0],
        ]
    )
    v_init = np.zeros((N, 3))
    return dict(
        S0=S0,
        W0=W0,
        r0=r0,
        adjacency=adjacency,
        E_nom=E_nom,
        Gamma_nom=Gamma_nom,
        E_true=E_true,
        Gamma_true=Gamma_true,
        p_formation=p_formation,
        p_init=p_init,
        v_init=v_init,
        mu_alpha=mu_alpha,
        mu_zeta=mu_zeta,
        kappa=np.full(N, kap),
        t_eval=np.arange(0.0, 100.0 + 1e-9, 0.05),
    )
