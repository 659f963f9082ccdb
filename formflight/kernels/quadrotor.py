"""A fleet of RotorPy quadrotors in one compiled loop (numba): the batched mirror of
:class:`formflight.plants.RotorPyFleet` (RotorPy's ``Multirotor`` and ``SE3Control``).

Each vehicle is one row of ``s`` (N, 16 + R), RotorPy's packed state: position (m),
velocity (m/s), attitude quaternion ``[i, j, k, w]``, body rates (rad/s), wind (m/s), R
rotor speeds (rad/s). :func:`fleet_advance` flies vehicles ``lo <= i < hi`` over one
controller period: per physics step ``h`` the wind (constant, sinusoid or Dryden gusts
drawn from the vehicle's own numpy-legacy stream, :mod:`.mt19937`), the SE3 attitude
controller turning the held acceleration command into motor speeds, then one classical RK4
step of RotorPy's rigid body, rotor thrust and drag, parasitic drag, translational lift,
flapping moments and first-order motors (``Multirotor._s_dot_fn``), the quaternion
renormalised, the motor noise drawn and the rotor speeds clipped, as ``Multirotor.step``
does. Vehicles are independent and each writes only its own rows: disjoint ranges may run
in parallel threads, the numbers those of one thread bit for bit.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from . import mt19937 as mt
from ._args import Arr

_jit = nb.njit(cache=True, nogil=True)
_inline = nb.njit(cache=True, nogil=True, inline="always")

#: the parameter vector ``prm``: indices of each entry
(MASS, G, TAU, SPEED_MIN, SPEED_MAX, K_ETA, K_M, K_D, K_Z, K_H, K_FLAP, C_DX, C_DY, C_DZ,
 NOISE, KP_ATT, KD_ATT, AERO) = range(18)  # fmt: skip
#: the inertia ``J`` (row-major, 9 entries) and its inverse follow
J0 = 18
JINV0 = J0 + 9
PARAMS = JINV0 + 9
#: wind kinds (``wind_kind``)
NO_WIND, CONSTANT, SINUSOID, DRYDEN = 0, 1, 2, 3
#: per-vehicle outcome (``status``)
OK, NO_ATTITUDE = 0, 1
#: RotorPy's packed state: where each part starts
X, V, Q, W, WIND, ROTORS = 0, 3, 6, 10, 13, 16


@_inline
def _clip(x: float, lo: float, hi: float) -> float:
    """``np.clip`` of one value (NaN stays NaN)."""
    if x < lo:
        return lo
    if x > hi:
        return hi
    return x


@_inline
def _rotation(q0: float, q1: float, q2: float, q3: float) -> tuple:
    """The rotation matrix (row-major 9-tuple) of the quaternion ``[i, j, k, w]``,
    normalised first (as scipy's ``Rotation.from_quat`` does)."""
    n = np.sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)
    x, y, z, w = q0 / n, q1 / n, q2 / n, q3 / n
    xx, yy, zz, ww = x * x, y * y, z * z, w * w
    xy, zw, xz, yw, yz, xw = x * y, z * w, x * z, y * w, y * z, x * w
    return (
        xx - yy - zz + ww, 2.0 * (xy - zw), 2.0 * (xz + yw),
        2.0 * (xy + zw), -xx + yy - zz + ww, 2.0 * (yz - xw),
        2.0 * (xz - yw), 2.0 * (yz + xw), -xx - yy + zz + ww,
    )  # fmt: skip


@_inline
def _se3(y: Arr, u0: float, u1: float, u2: float, prm: Arr, alloc: Arr, cmd: Arr) -> bool:
    """RotorPy's SE3 controller (position and velocity errors zero, yaw 0) asked for the
    acceleration ``u`` (m/s^2) from state ``y``: motor speeds into ``cmd`` (R,) rad/s,
    before limits. False where no attitude gives that force (zero, or along x)."""
    m = prm[MASS]
    fx, fy, fz = m * u0, m * u1, m * (u2 + prm[G])
    r = _rotation(y[Q], y[Q + 1], y[Q + 2], y[Q + 3])
    thrust = fx * r[2] + fy * r[5] + fz * r[8]
    nf = np.sqrt(fx * fx + fy * fy + fz * fz)
    if not (nf > 0.0 and nf < np.inf):
        return False
    b3x, b3y, b3z = fx / nf, fy / nf, fz / nf
    # b2 = b3 x c1 with c1 = (1, 0, 0) (yaw 0), normalised; b1 = b2 x b3
    nc = np.sqrt(b3z * b3z + b3y * b3y)
    if not nc > 0.0:
        return False
    b2x, b2y, b2z = 0.0, b3z / nc, -b3y / nc
    b1x = b2y * b3z - b2z * b3y
    b1y = b2z * b3x - b2x * b3z
    b1z = b2x * b3y - b2y * b3x
    # att_err = vee(0.5 (R_des^T R - R^T R_des)), R_des = [b1 b2 b3] in columns
    s12 = 0.5 * ((b2x * r[2] + b2y * r[5] + b2z * r[8]) - (r[1] * b3x + r[4] * b3y + r[7] * b3z))
    s02 = 0.5 * ((b1x * r[2] + b1y * r[5] + b1z * r[8]) - (r[0] * b3x + r[3] * b3y + r[6] * b3z))
    s01 = 0.5 * ((b1x * r[1] + b1y * r[4] + b1z * r[7]) - (r[0] * b2x + r[3] * b2y + r[6] * b2z))
    e0, e1, e2 = -s12, s02, -s01
    w0, w1, w2 = y[W], y[W + 1], y[W + 2]
    kp, kd = prm[KP_ATT], prm[KD_ATT]
    a0, a1, a2 = -kp * e0 - kd * w0, -kp * e1 - kd * w1, -kp * e2 - kd * w2
    j = prm[J0:JINV0]
    jw0 = j[0] * w0 + j[1] * w1 + j[2] * w2
    jw1 = j[3] * w0 + j[4] * w1 + j[5] * w2
    jw2 = j[6] * w0 + j[7] * w1 + j[8] * w2
    m0 = j[0] * a0 + j[1] * a1 + j[2] * a2 + (w1 * jw2 - w2 * jw1)
    m1 = j[3] * a0 + j[4] * a1 + j[5] * a2 + (w2 * jw0 - w0 * jw2)
    m2 = j[6] * a0 + j[7] * a1 + j[8] * a2 + (w0 * jw1 - w1 * jw0)
    k_eta = prm[K_ETA]
    for k in range(cmd.shape[0]):
        f = alloc[k, 0] * thrust + alloc[k, 1] * m0 + alloc[k, 2] * m1 + alloc[k, 3] * m2
        c = f / k_eta
        cmd[k] = np.sign(c) * np.sqrt(np.abs(c))
    return True


@_inline
def _deriv(y: Arr, cmd: Arr, prm: Arr, geom: Arr, dirs: Arr, k: Arr) -> None:
    """RotorPy's ``_s_dot_fn``: ``k`` (16 + R,) the derivative of the packed state ``y``
    under the (clipped) motor command ``cmd`` (R,); the wind's derivative is zero."""
    r = _rotation(y[Q], y[Q + 1], y[Q + 2], y[Q + 3])
    q0, q1, q2, q3 = y[Q], y[Q + 1], y[Q + 2], y[Q + 3]
    w0, w1, w2 = y[W], y[W + 1], y[W + 2]
    for x in range(3):
        k[X + x] = y[V + x]
        k[WIND + x] = 0.0
    k[Q] = 0.5 * (q3 * w0 - q2 * w1 + q1 * w2)
    k[Q + 1] = 0.5 * (q2 * w0 + q3 * w1 - q0 * w2)
    k[Q + 2] = 0.5 * (-q1 * w0 + q0 * w1 + q3 * w2)
    k[Q + 3] = 0.5 * (-q0 * w0 - q1 * w1 - q2 * w2)
    # airspeed in the body frame: R^T (v - wind)
    d0, d1, d2 = y[V] - y[WIND], y[V + 1] - y[WIND + 1], y[V + 2] - y[WIND + 2]
    a0 = r[0] * d0 + r[3] * d1 + r[6] * d2
    a1 = r[1] * d0 + r[4] * d1 + r[7] * d2
    a2 = r[2] * d0 + r[5] * d1 + r[8] * d2
    aero = prm[AERO] != 0.0
    k_eta, k_m, k_d, k_z, k_h, k_flap = (
        prm[K_ETA], prm[K_M], prm[K_D], prm[K_Z], prm[K_H], prm[K_FLAP]
    )  # fmt: skip
    tau = prm[TAU]
    f0 = f1 = f2 = 0.0  # body force, N
    m0 = m1 = m2 = 0.0  # body moment, N m
    for j in range(cmd.shape[0]):
        om = y[ROTORS + j]
        k[ROTORS + j] = (1.0 / tau) * (cmd[j] - om)
        g0, g1, g2 = geom[j, 0], geom[j, 1], geom[j, 2]
        # the rotor hub's airspeed: body airspeed + w x r_j
        l0 = a0 + (w1 * g2 - w2 * g1)
        l1 = a1 + (w2 * g0 - w0 * g2)
        l2 = a2 + (w0 * g1 - w1 * g0)
        t2 = k_eta * om * om
        h0 = h1 = h2 = 0.0
        if aero:
            t2 += k_h * (l0 * l0 + l1 * l1)
            h0, h1, h2 = -om * (k_d * l0), -om * (k_d * l1), -om * (k_z * l2)
            # flapping moment -k_flap om (l x e3)
            m0 += -k_flap * om * l1
            m1 += k_flap * om * l0
        p0, p1, p2 = h0, h1, t2 + h2
        f0 += p0
        f1 += p1
        f2 += p2
        m0 += g1 * p2 - g2 * p1
        m1 += g2 * p0 - g0 * p2
        m2 += g0 * p1 - g1 * p0 + dirs[j] * (k_m * om * om)
    if aero:
        na = np.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
        f0 += -na * (prm[C_DX] * a0)
        f1 += -na * (prm[C_DY] * a1)
        f2 += -na * (prm[C_DZ] * a2)
    mass = prm[MASS]
    k[V] = (r[0] * f0 + r[1] * f1 + r[2] * f2) / mass
    k[V + 1] = (r[3] * f0 + r[4] * f1 + r[5] * f2) / mass
    k[V + 2] = (-mass * prm[G] + (r[6] * f0 + r[7] * f1 + r[8] * f2)) / mass
    jm = prm[J0:JINV0]
    ji = prm[JINV0:PARAMS]
    jw0 = jm[0] * w0 + jm[1] * w1 + jm[2] * w2
    jw1 = jm[3] * w0 + jm[4] * w1 + jm[5] * w2
    jw2 = jm[6] * w0 + jm[7] * w1 + jm[8] * w2
    n0 = m0 - (w1 * jw2 - w2 * jw1)
    n1 = m1 - (w2 * jw0 - w0 * jw2)
    n2 = m2 - (w0 * jw1 - w1 * jw0)
    k[W] = ji[0] * n0 + ji[1] * n1 + ji[2] * n2
    k[W + 1] = ji[3] * n0 + ji[4] * n1 + ji[5] * n2
    k[W + 2] = ji[6] * n0 + ji[7] * n1 + ji[8] * n2


@_inline
def _wind(
    s: Arr, i: int, t: float, kind: int, wind: Arr, gust: Arr, coef: Arr,
    key: Arr, pos: Arr,
) -> None:  # fmt: skip
    """Vehicle ``i``'s wind at ``t`` into its state: ``wind`` (4, 3) the mean (or
    constant) velocity, sinusoid amplitude, frequency (Hz) and phase (s); Dryden: the
    filters' past inputs and outputs ``gust`` (N, 3, 4) and coefficients ``coef`` (3, 6)
    (RotorPy's ``GustModelBase.run``, one uniform draw per axis in x, y, z order)."""
    for x in range(3):
        if kind == CONSTANT:
            s[i, WIND + x] = wind[0, x]
        elif kind == SINUSOID:
            s[i, WIND + x] = wind[1, x] * np.sin(2.0 * np.pi * wind[2, x] * (t + wind[3, x]))
        elif kind == DRYDEN:
            c = coef[x]
            g = gust[i, x]
            uk = mt.uniform(key, pos, i, -1.0, 1.0)
            yk = (c[3] * uk + c[4] * g[0] + c[5] * g[1] - c[1] * g[2] - c[2] * g[3]) / c[0]
            g[1], g[0], g[3], g[2] = g[0], uk, g[2], yk
            s[i, WIND + x] = wind[0, x] + yk
        else:
            s[i, WIND + x] = 0.0


@_jit
def fleet_advance(
    s: Arr, u: Arr, t0: float, h: float, n_sub: int, prm: Arr, geom: Arr, dirs: Arr,
    alloc: Arr, kind: int, wind: Arr, gust: Arr, coef: Arr, draws: bool,
    key: Arr, pos: Arr, has_gauss: Arr, gauss: Arr,
    clipped: Arr, saturated: Arr, status: Arr, lo: int, hi: int,
) -> None:  # fmt: skip
    """Vehicles ``lo <= i < hi`` of ``s`` (N, 16 + R) flown ``n_sub`` physics steps of
    ``h`` s from ``t0`` s under the held commands ``u`` (N, 3) m/s^2, in place.

    ``prm`` (PARAMS,) the vehicle (:data:`MASS` ...), ``geom`` (R, 3) rotor positions (m),
    ``dirs`` (R,) their directions, ``alloc`` (R, 4) thrust and moments to rotor forces;
    ``kind``, ``wind``, ``gust``, ``coef``: see :func:`_wind`; ``draws``: the motor noise
    is drawn (RotorPy draws it every step, also at zero spread); ``key`` .. ``gauss``: the
    vehicles' streams (:mod:`.mt19937`). Out: ``clipped`` (N,) whether a motor command was
    outside ``[speed_min, speed_max]``, ``saturated`` (N,) += the steps it was,
    ``status`` (N,) :data:`OK` or :data:`NO_ATTITUDE` (the vehicle stops there).
    """
    nr = geom.shape[0]
    dim = ROTORS + nr
    cmd = np.empty(nr)
    y = np.empty(dim)
    k = np.empty(dim)
    acc = np.empty(dim)
    lo_w, hi_w, spread = prm[SPEED_MIN], prm[SPEED_MAX], np.abs(prm[NOISE])
    for i in range(lo, hi):
        clipped[i] = False
        status[i] = OK
        row = s[i]
        for step in range(n_sub):
            t = t0 + step * h
            _wind(s, i, t, kind, wind, gust, coef, key, pos)
            if not _se3(row, u[i, 0], u[i, 1], u[i, 2], prm, alloc, cmd):
                status[i] = NO_ATTITUDE
                break
            hit = False
            for j in range(nr):
                c = cmd[j]
                if not (c >= lo_w and c <= hi_w):
                    hit = True
                cmd[j] = _clip(c, lo_w, hi_w)
            if hit:
                clipped[i] = True
                saturated[i] += 1
            # classical RK4: y0 + h/6 (k1 + 2 k2 + 2 k3 + k4)
            _deriv(row, cmd, prm, geom, dirs, k)
            for d in range(dim):
                acc[d] = k[d]
                y[d] = row[d] + (h / 2.0) * k[d]
            _deriv(y, cmd, prm, geom, dirs, k)
            for d in range(dim):
                acc[d] += 2.0 * k[d]
                y[d] = row[d] + (h / 2.0) * k[d]
            _deriv(y, cmd, prm, geom, dirs, k)
            for d in range(dim):
                acc[d] += 2.0 * k[d]
                y[d] = row[d] + h * k[d]
            _deriv(y, cmd, prm, geom, dirs, k)
            for d in range(dim):
                row[d] = row[d] + (h / 6.0) * (acc[d] + k[d])
            nq = np.sqrt(row[Q] ** 2 + row[Q + 1] ** 2 + row[Q + 2] ** 2 + row[Q + 3] ** 2)
            for d in range(Q, Q + 4):
                row[d] = row[d] / nq
            for j in range(nr):
                om = row[ROTORS + j]
                if draws:
                    om += mt.normal(key, pos, has_gauss, gauss, i, 0.0, spread)
                row[ROTORS + j] = _clip(om, lo_w, hi_w)
