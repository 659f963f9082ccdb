"""Continuous mode at scale: explicit against implicit integrators on large random swarms.

    python benchmarks/continuous_scale.py [--n 100 1000] [--duration 100]
        [--methods DOP853 Radau BDF] [--rtol 1e-8] [--atol 1e-10] [--sample-interval 1]
        [--repeat 1]

For each swarm size (``benchmarks/_swarms.py::random_sparse_swarm``, the paper's leader,
mean in-degree ~1.5) and each integrator, one run on one thread: wall time, right-hand
sides (nfev), Jacobians (njev, the implicit methods get the analytic frozen-gain one),
LU factorisations (nlu), microseconds per drone and simulated second, and the largest
position difference from the DOP853 run. DOP853 runs again on two threads: the wall-time
ratio, and whether every saved array is the same bit for bit (the swarm is cut into ranges
for threads only from ``engines.threads.PARALLEL_MIN_DRONES`` drones on). Wall times are
the shortest of ``--repeat`` runs.

Stiffness: DOP853 is stepped once more (scipy's ``DOP853`` class, untimed) to record its
accepted and rejected steps and the mean step over the second half of the run, against
``6.39 / rho``: the spectral radius ``rho`` of the frozen-gain Jacobian at the start and at
the end (exact from the per-drone diagonal blocks: the swarm's graph is acyclic, so the
Jacobian is block triangular drone by drone), 6.39 the end of DOP853's stability region on
the negative real axis. A step held near that bound, with many rejections, whatever the
tolerance, is limited by stability (the loop is stiff for DOP853), not by accuracy.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np
import scipy.integrate
import scipy.linalg
import xarray as xr

from benchmarks._swarms import random_sparse_swarm
from formflight.blas import single_threaded
from formflight.engines import simulate
from formflight.engines.continuous import (
    closed_loop_jacobian,
    closed_loop_rhs,
    gain_solver,
    initial_state,
    layout,
)
from formflight.engines.threads import compute_threads
from formflight.scenario.model import Scenario
from formflight.scenario.settings import INTEGRATORS

#: |h lambda| at which DOP853's stability region ends on the negative real axis
DOP853_REAL_BOUNDARY = 6.39
SAVED = ("p", "v", "u", "alpha", "p_hat", "zeta", "z")


def timed(sc: Scenario, threads: int, repeat: int = 1) -> tuple[xr.Dataset, float]:
    """The run's dataset and its shortest wall time (s) of ``repeat`` runs."""
    walls = []
    with compute_threads(threads):
        for _ in range(max(1, repeat)):
            t0 = time.perf_counter()
            ds = simulate(sc)
            walls.append(time.perf_counter() - t0)
    return ds, min(walls)


def final_state(sc: Scenario, ds: xr.Dataset) -> np.ndarray:
    """The ODE state at the last saved sample (the leader's by its exact flow)."""
    T = float(ds["time"].values[-1])
    r0 = scipy.linalg.expm(sc.leader.S0 * T) @ sc.leader.r0
    last = {k: ds[k].values[-1] for k in ("p", "v", "alpha", "zeta", "z")}
    return layout(sc).join(r0, last["p"], last["v"], last["alpha"], last["zeta"], last["z"])


def spectral_radius(sc: Scenario, y: np.ndarray) -> float:
    """``max |lambda|`` of the frozen-gain Jacobian at ``y``, from each drone's diagonal
    block and the leader's (exact for an acyclic graph: the Jacobian is block triangular)."""
    gains = gain_solver(sc, "fast")
    closed_loop_rhs(sc, gains)(0.0, y)
    jac = closed_loop_jacobian(sc, gains)
    assert jac is not None
    J = jac(0.0, y).tocsr()
    lay = layout(sc)
    n, phi = lay.n, lay.phi
    edges = np.cumsum((0, *lay.sizes))
    rho = float(np.abs(np.linalg.eigvals(sc.leader.S0)).max()) if lay.q else 0.0
    for i in range(n):
        idx = np.concatenate(
            [
                edges[1] + 3 * i + np.arange(3),
                edges[2] + 3 * i + np.arange(3),
                edges[3] + phi * i + np.arange(phi),
                edges[4] + 3 * phi * i + np.arange(3 * phi),
                edges[5] + 3 * (phi + 1) * i + np.arange(3 * (phi + 1)),
            ]
        )
        block = J[idx][:, idx].toarray()
        rho = max(rho, float(np.abs(np.linalg.eigvals(block)).max()))
    return rho


def dop853_steps(sc: Scenario) -> tuple[int, int, float]:
    """DOP853's accepted and rejected steps over the run, and its mean step (s) over the
    second half (12 right-hand sides an attempt)."""
    f = closed_loop_rhs(sc, gain_solver(sc, "fast"))
    s = sc.simulation
    solver = scipy.integrate.DOP853(f, 0.0, initial_state(sc), s.duration, rtol=s.rtol, atol=s.atol)
    times = [0.0]
    while solver.status == "running":
        solver.step()
        times.append(solver.t)
    t = np.asarray(times)
    h = np.diff(t)
    tail = h[t[1:] > s.duration / 2]
    accepted = h.size
    return accepted, (solver.nfev - 1) // 12 - accepted, float(tail.mean())


def warm_up(methods: list[str]) -> float:
    """Compile (or load) the kernels the runs use, on a small swarm; seconds taken."""
    t0 = time.perf_counter()
    for method in methods:
        sc = random_sparse_swarm(8, duration=0.2, sample_interval=0.1, method=method)
        simulate(sc)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--n", type=int, nargs="+", default=[100, 1000])
    ap.add_argument("--duration", type=float, default=100.0)
    ap.add_argument("--methods", nargs="+", default=["DOP853", "Radau", "BDF"], choices=INTEGRATORS)
    ap.add_argument("--rtol", type=float, default=1e-8)
    ap.add_argument("--atol", type=float, default=1e-10)
    ap.add_argument("--sample-interval", type=float, default=1.0)
    ap.add_argument("--repeat", type=int, default=1, help="runs per timing (the shortest)")
    args = ap.parse_args()
    methods = ["DOP853", *[m for m in args.methods if m != "DOP853"]]
    load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"load average {load}; rtol {args.rtol:g} atol {args.atol:g}, {args.duration:g} s, "
        f"saved every {args.sample_interval:g} s"
    )
    print(f"compiling (or loading from cache) the kernels: {warm_up(methods):.1f} s", flush=True)
    head = (
        f"{'N':>5} {'method':>7} {'wall s':>8} {'nfev':>7} {'njev':>5} {'nlu':>5} "
        f"{'us/drone-s':>10} {'max|p-p_DOP853| m':>18}"
    )
    print(head)
    print("-" * len(head), flush=True)
    for n in args.n:
        sc = random_sparse_swarm(
            n,
            duration=args.duration,
            sample_interval=args.sample_interval,
            rtol=args.rtol,
            atol=args.atol,
            save_internal=True,
        )
        ref: xr.Dataset | None = None
        for method in methods:
            ds, wall = timed(sc.with_settings(method=method), 1, args.repeat)
            if ref is None:
                ref, ref_wall = ds, wall
            dp = float(np.abs(ds["p"].values - ref["p"].values).max())
            a = ds.attrs
            print(
                f"{n:>5} {method:>7} {wall:>8.2f} {a['nfev']:>7} {a['njev']:>5} {a['nlu']:>5} "
                f"{1e6 * wall / (n * args.duration):>10.1f} {dp:>18.2e}",
                flush=True,
            )
        assert ref is not None
        two, wall2 = timed(sc, 2, args.repeat)
        same = all(np.array_equal(ref[k].values, two[k].values) for k in SAVED) and (
            ref.attrs["nfev"] == two.attrs["nfev"]
        )
        print(
            f"{n:>5} DOP853 on 2 threads: {wall2:.2f} s, 1-thread/2-thread wall "
            f"{ref_wall / wall2:.2f}, {'same bit for bit' if same else 'DIFFERENT'}"
        )
        accepted, rejected, h_tail = dop853_steps(sc)
        rho0 = spectral_radius(sc, initial_state(sc))
        rho1 = spectral_radius(sc, final_state(sc, ref))
        print(
            f"{n:>5} stiffness: DOP853 {accepted} steps + {rejected} rejected, mean step "
            f"{h_tail:.3g} s over the second half; spectral radius of the Jacobian "
            f"{rho0:.3g} /s at t = 0, {rho1:.3g} /s at the end: stability bound "
            f"{DOP853_REAL_BOUNDARY} / rho = {DOP853_REAL_BOUNDARY / max(rho0, rho1):.3g} s",
            flush=True,
        )


if __name__ == "__main__":
    with single_threaded():
        main()
