"""Where a sampled tick's time goes: the parts of the per-drone work, per drone.

    python benchmarks/sampled_parts.py [--n 1000] [--ticks 50 500] [--repeat 3]

Flies the random sparse swarm of ``benchmarks/sampled_scale.py`` (one thread) to each tick
of ``--ticks`` and there times, on copies of that tick's state and caches, each part of
the compiled tick for every drone: the refresh scan (``swarm_moved``), the observer
Riccati iteration, the controller Riccati iteration, the exact ZOH model
(``drone_model``), the consensus terms (``swarm_innovations``) and the drones' steps
(``swarm_drones``: control, observer, internal model, plant). CPU time per drone (best of
``--repeat``), so that other work on the machine inflates it less than wall time; the
refresh parts run only for the drones whose gains that tick re-forms, and the table
gives their share (``moved``) and the cost per drone-tick of the whole refresh.
"""

from __future__ import annotations

import argparse
import copy
import os
import platform
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))


def main() -> None:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--n", type=int, default=1000)
    ap.add_argument("--ticks", type=int, nargs="+", default=[50, 500])
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()

    import numba as nb
    import numpy as np
    from _swarms import random_sparse_swarm

    from formflight.engines import warm_up
    from formflight.engines.sampled import SampledSwarm
    from formflight.engines.threads import compute_threads
    from formflight.kernels import SwarmArrays, swarm_drones, swarm_innovations, swarm_moved
    from formflight.kernels.care import care_chord_in
    from formflight.kernels.drone import (
        _augmented_system,
        _axis_system,
        _observer_system,
        drone_model_in,
        gain_work,
    )

    @nb.njit
    def observer(alpha, rows, g, w):  # type: ignore[no-untyped-def]
        o = g.observer
        for i in rows:
            _observer_system(alpha[i], w.A_o, w.G_o, w.Q_o)
            care_chord_in(
                w.A_o, w.G_o, w.Q_o, o.X[i], o.Jinv[i], o.fresh[i], o.pack,
                g.observer_chord, w.observer,
            )  # fmt: skip

    @nb.njit
    def controller(alpha, rows, g, w):  # type: ignore[no-untyped-def]
        c, nom = g.controller, g.nominal
        for i in rows:
            if nom.isotropic:
                _axis_system(alpha[i], nom.e[i], nom.g[i], w.A_c, w.G_c, w.Q_c)
            else:
                _augmented_system(alpha[i], nom.E[i], nom.Gamma[i], w.A_c, w.B_c, w.G_c, w.Q_c)
            care_chord_in(
                w.A_c, w.G_c, w.Q_c, c.X[i], c.Jinv[i], c.fresh[i], c.pack,
                g.controller_chord, w.controller,
            )  # fmt: skip

    @nb.njit
    def model(alpha, rows, L, degree, mu_z, dt, Phi, Gam, w):  # type: ignore[no-untyped-def]
        for i in rows:
            drone_model_in(alpha[i], L[i], degree[i], mu_z[i], dt, Phi[i], Gam[i], w)

    def best(fn, fresh) -> float:  # type: ignore[no-untyped-def]
        """Best CPU seconds of ``fn(*fresh())`` over the repeats (a first call compiles)."""
        fn(*fresh())
        times = []
        for _ in range(args.repeat):
            a = fresh()
            t0 = time.process_time()
            fn(*a)
            times.append(time.process_time() - t0)
        return min(times)

    def measure(sw: SampledSwarm, tick: int) -> str:
        """The table's row at ``tick``."""
        st, md, tk = sw.state, sw.model, sw._ticks  # type: ignore[attr-defined]
        gains = sw.gains.kernel_args()  # type: ignore[attr-defined]
        a = st.alpha.copy()
        moved_idx = np.zeros(n, dtype=np.int64)
        status = np.zeros(n, dtype=np.int64)
        count = swarm_moved(a, sw.tol, md.alpha, moved_idx, status)
        rows = moved_idx[:count].copy()
        w = gain_work(a.shape[1], gains.controller.X.shape[1])
        fixed = tk.fixed
        t_scan = best(swarm_moved, lambda: (a, sw.tol, md.alpha, moved_idx, status))
        t_obs = best(observer, lambda: (a, rows, copy.deepcopy(gains), w))
        t_ctrl = best(controller, lambda: (a, rows, copy.deepcopy(gains), w))
        t_model = best(
            model,
            lambda: (
                a, rows, md.L, fixed.degree, fixed.mu_zeta, fixed.dt,
                md.Phi.copy(), md.Gam.copy(), w,
            ),
        )  # fmt: skip

        def state() -> tuple:
            x = SwarmArrays(*(np.copy(v) for v in (st.p, st.v, st.alpha, st.zeta, st.z)), st.r0)
            return x, fixed, tk.ia.copy(), tk.ip.copy()

        t_inn = best(lambda x, f, ia, ip: swarm_innovations(x, f, ia, ip, 0, n), state)
        t_dr = best(lambda x, f, ia, ip: swarm_drones(x, md, f, ia, ip, tk.u.copy(), 0, n), state)
        per = max(count, 1)
        refresh = (t_obs + t_ctrl + t_model) / n
        return (
            f"{tick:>5} {count / n:>6.3f} {t_scan / n * 1e9:>8.0f} {t_obs / per * 1e6:>11.2f} "
            f"{t_ctrl / per * 1e6:>13.2f} {t_model / per * 1e6:>8.2f} {refresh * 1e6:>21.2f} "
            f"{t_inn / n * 1e9:>8.0f} {t_dr / n * 1e9:>9.0f}"
        )

    n = args.n
    sc = random_sparse_swarm(n, duration=max(args.ticks) / 100 + 1, mode="sampled", rate_hz=100)
    warm_up()
    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"load {os.getloadavg()[0]:.1f}; {n} drones, one thread, CPU time per drone"
    )
    head = (
        f"{'tick':>5} {'moved':>6} {'scan ns':>8} {'observer us':>11} {'controller us':>13} "
        f"{'model us':>8} {'refresh us/drone-tick':>21} {'innov ns':>8} {'drones ns':>9}"
    )
    print(head)
    print("-" * len(head))
    with compute_threads(1):
        sw = SampledSwarm(sc)
        done = 0
        for tick in sorted(args.ticks):
            while done < tick:
                sw.step()
                done += 1
            print(measure(sw, tick), flush=True)


if __name__ == "__main__":
    main()
