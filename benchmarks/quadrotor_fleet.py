"""RotorPy quadrotor fleets at scale: the batched kernel against the per-vehicle path.

    python benchmarks/quadrotor_fleet.py [--n 10 100 1000] [--large] [--flight 60]
                                         [--engine] [--threads 2]

1. **Cost per vehicle-step** (one physics step of one vehicle: wind, SE3 controller, motors,
   rigid body) at each N, measured side by side in this run: the per-vehicle RotorPy path
   (``plants.RotorPyFleet``: RotorPy's ``Multirotor.step``, scipy RK45, and ``SE3Control``;
   flat in N, so a few periods of at most 10 of the N vehicles are timed), RotorPy's own
   batched torch classes on the CPU (``BatchedMultirotor`` with its ``rk4``,
   ``BatchedSE3Control``, ``BatchedDrydenGust``; ``--threads`` torch threads; needs
   torchdiffeq and roma, in the ``test`` extra), the batched fleet
   (``plants.BatchedFleet``) on one thread and on ``--threads`` (the sampled engine's
   ``engines.threads.over_split``), and their ratios. Crazyflies hovering near their slots
   under a PD law at 100 Hz, physics at 500 Hz, Dryden gusts (the crazyflie example's).
   ``--large`` adds N = 10,000.
2. **A whole flight** of 1,000 Crazyflies, ``--flight`` s (60), law at 100 Hz (a PD hover
   law in numpy, all vehicles at once), physics 500 Hz, Dryden gusts, the batched fleet on
   ``--threads``: its wall time against the flight's duration.
3. ``--engine``: ``examples/crazyflie-1000.toml`` through formflight's sampled engine (the
   paper's law, results kept in memory) for ``--flight`` s: the wall time of the run.
4. ``--large``: the memory of 10,000 Crazyflies x 10 s through the sampled engine (the
   example at 10,000 drones; its own process, peak resident set). The vehicles' nominal
   drag model is diagonal but not a multiple of I3, so the gains take the full 21x21
   Riccati path: its per-drone caches (~0.43 MB a drone) are most of that memory.

The machine's own bound for two threads is printed (``_machine.ceiling``): on a shared VM
one core may run slower than the other.
"""

from __future__ import annotations

import argparse
import copy
import gc
import json
import platform
import resource
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

from _machine import ceiling  # noqa: E402

from formflight.blas import single_threaded  # noqa: E402
from formflight.engines.threads import compute_threads, over_split  # noqa: E402
from formflight.plants import BatchedFleet, RotorPyFleet, VehicleSpec, WindSpec  # noqa: E402

RATE, STEP = 100.0, 0.002  # law Hz, physics s
GUST = WindSpec("dryden", velocity=[0.5, 0.0, 0.0], sigma=[0.3, 0.3, 0.1], seed=7)
EXAMPLE = HERE.parent / "examples" / "crazyflie-1000.toml"


def _start(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Slots on a 1.5 m grid, starts jittered about them (m), at rest."""
    cols = int(np.ceil(np.sqrt(n)))
    k = np.arange(n)
    slots = 1.5 * np.column_stack([k % cols, k // cols, np.zeros(n)])
    p = slots + np.random.default_rng(1).uniform(-0.1, 0.1, (n, 3))
    return slots, p, np.zeros((n, 3))


def _pd(p: np.ndarray, v: np.ndarray, slots: np.ndarray) -> np.ndarray:
    return -4.0 * (p - slots) - 3.0 * v


def _per_step(
    fleet: object, slots: np.ndarray, p: np.ndarray, v: np.ndarray, periods: int
) -> float:
    """Seconds per vehicle-step of ``fleet.advance`` over ``periods`` law periods."""
    dt = 1.0 / RATE
    fleet.advance(0.0, p, v, _pd(p, v, slots))  # type: ignore[attr-defined]  # warm
    spent = 0.0
    for k in range(1, periods + 1):
        u = _pd(p, v, slots)
        t0 = time.perf_counter()
        fleet.advance(k * dt, p, v, u)  # type: ignore[attr-defined]
        spent += time.perf_counter() - t0
    return spent / (periods * round(dt / STEP) * p.shape[0])


def _batched(n: int, threads: int, periods: int) -> float:
    spec = VehicleSpec(wind=GUST, fleet="batched")
    slots, p, v = _start(n)
    with compute_threads(threads):
        fleet = BatchedFleet(spec, p, v, 1.0 / RATE, over_split)
        return _per_step(fleet, slots, p, v, periods)


def _rotorpy(n: int, periods: int) -> float:
    spec = VehicleSpec(wind=GUST, fleet="rotorpy")
    slots, p, v = _start(min(n, 10))
    return _per_step(RotorPyFleet(spec, p, v, 1.0 / RATE), slots, p, v, periods)


def _torch(n: int, steps: int, threads: int) -> float:
    """Seconds per vehicle-step of RotorPy's own batched torch classes (``BatchedMultirotor``
    with its ``rk4``, ``BatchedSE3Control``, ``BatchedDrydenGust``) on the CPU, ``threads``
    torch threads; NaN without torch, torchdiffeq and roma (the ``test`` extra)."""
    try:
        import roma  # noqa: F401
        import torch
        import torchdiffeq  # noqa: F401
        from rotorpy.controllers.quadrotor_control import BatchedSE3Control
        from rotorpy.vehicles.multirotor import BatchedMultirotor, BatchedMultirotorParams
        from rotorpy.wind.dryden_winds import BatchedDrydenGust
    except ImportError:
        return float("nan")
    from formflight.plants.vehicle import hover_speed

    torch.set_num_threads(threads)
    dev, d = torch.device("cpu"), torch.float64
    q = VehicleSpec().params
    bp = BatchedMultirotorParams([q] * n, n, dev)
    slots, p, v = (torch.tensor(a, dtype=d) for a in _start(n))
    st = {
        "x": p, "v": v, "q": torch.tensor([[0.0, 0.0, 0.0, 1.0]] * n, dtype=d),
        "w": torch.zeros(n, 3, dtype=d), "wind": torch.zeros(n, 3, dtype=d),
        "rotor_speeds": torch.full((n, 4), hover_speed(q), dtype=d),
    }  # fmt: skip
    body = BatchedMultirotor(bp, n, st, dev, aero=True, integrator="rk4")
    se3 = BatchedSE3Control(bp, n, dev)
    wind = (torch.tensor(np.tile(a, (n, 1)), dtype=d) for a in (GUST.velocity, GUST.sigma))
    gust = BatchedDrydenGust(STEP, *wind, GUST.altitude, dev)
    zero, yaw = torch.zeros(n, 3, dtype=d), torch.zeros(n, dtype=d)
    spent = 0.0
    for k in range(steps + 1):
        t0 = time.perf_counter()
        st["wind"] = gust.update(k * STEP, st["x"])
        u = -4.0 * (st["x"] - slots) - 3.0 * st["v"]
        flat = {"x": st["x"], "x_dot": st["v"], "x_ddot": u, "x_dddot": zero,
                "x_ddddot": zero, "yaw": yaw, "yaw_dot": yaw}  # fmt: skip
        st = body.step(st, se3.update(k * STEP, st, flat), STEP)
        spent += (time.perf_counter() - t0) if k else 0.0  # the first step warms up
    return spent / (steps * n)


def costs(ns: list[int], threads: int) -> None:
    print(f"cost per vehicle-step, us (law {RATE:g} Hz, physics {1 / STEP:g} Hz, Dryden gusts)")
    head = f"{'N':>6} {'RotorPy':>9} {f'torch {threads}t':>9} {'batched 1t':>11} "
    head += f"{f'batched {threads}t':>11} {'ratio 1t':>9} {f'ratio {threads}t':>9} "
    print(head + f"{f'torch/{threads}t':>8} {f'{threads}t/1t':>7}")
    for n in ns:
        ref = _rotorpy(n, 4 if n <= 100 else 2)
        batch = _torch(n, 20 if n <= 100 else 3, threads)
        periods = max(20, min(400, 400_000 // n))
        one, many = _batched(n, 1, periods), _batched(n, threads, periods)
        print(
            f"{n:>6} {ref * 1e6:>9.1f} {batch * 1e6:>9.1f} {one * 1e6:>11.3f} "
            f"{many * 1e6:>11.3f} {ref / one:>9.0f} {ref / many:>9.0f} {batch / many:>8.0f} "
            f"{one / many:>7.2f}"
        )


def flight(n: int, seconds: float, threads: int) -> None:
    spec = VehicleSpec(wind=GUST, fleet="batched")
    slots, p, v = _start(n)
    dt = 1.0 / RATE
    with compute_threads(threads):
        fleet = BatchedFleet(spec, p, v, dt, over_split)
        fleet.advance(0.0, p.copy(), v.copy(), _pd(p, v, slots))  # compile or load
        fleet = BatchedFleet(spec, p, v, dt, over_split)
        t0 = time.perf_counter()
        ticks = round(seconds * RATE)
        for k in range(ticks):
            fleet.advance(k * dt, p, v, _pd(p, v, slots))
        wall = time.perf_counter() - t0
    err = float(np.abs(p - slots).max())
    steps = ticks * round(dt / STEP) * n
    print(
        f"flight: {n} Crazyflies x {seconds:g} s (PD law {RATE:g} Hz in numpy, physics "
        f"{1 / STEP:g} Hz, Dryden gusts, {threads} threads): wall {wall:.2f} s "
        f"({seconds / wall:.1f}x real time), {wall / steps * 1e6:.3f} us per vehicle-step, "
        f"largest |p - slot| at the end {err:.3f} m"
    )


def _example(count: int, seconds: float) -> object:
    from formflight.scenario import parse_document

    doc = tomllib.loads(EXAMPLE.read_text())
    doc = copy.deepcopy(doc)
    if count != doc["drones"]["count"]:
        doc["drones"]["count"] = count
        cols = int(np.ceil(np.sqrt(count / 0.625)))
        doc["formation"]["columns"] = doc["drones"]["p_init"]["columns"] = cols
        doc["graph"]["leader_to"] = list(range(1, cols + 1))
    doc["simulation"]["duration"] = seconds
    return parse_document(doc, source=str(EXAMPLE)).scenario()


def engine(count: int, seconds: float, threads: int) -> dict:
    """The example through the sampled engine: wall time and peak memory of this process."""
    from formflight.engines import simulate, warm_up

    sc = _example(count, seconds)
    warm_up()
    with single_threaded(), compute_threads(threads):
        simulate(_example(100, 0.1))  # the fleet's kernel compiled or loaded
        gc.collect()  # (its swarm's gains and caches gone before the timed run)
        t0 = time.perf_counter()
        ds = simulate(sc)  # type: ignore[arg-type]
        wall = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return {
        "n": count,
        "seconds": seconds,
        "wall": wall,
        "peak_mib": peak,
        "max_e": float(abs(ds.e.isel(time=-1)).max()),
        "sat": float(ds.saturation.max()),
    }


def _engine_row(r: dict, threads: int) -> str:
    return (
        f"engine: {r['n']} Crazyflies x {r['seconds']:g} s (the crazyflie-1000 example, "
        f"{threads} threads): wall {r['wall']:.1f} s ({r['seconds'] / r['wall']:.2f}x real "
        f"time), peak memory {r['peak_mib']:.0f} MiB, final max |e| {r['max_e']:.3g} m, "
        f"largest saturation {r['sat']:.0%}"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--n", type=int, nargs="+", default=[10, 100, 1000])
    ap.add_argument("--large", action="store_true", help="add N = 10,000 and its memory")
    ap.add_argument("--flight", type=float, default=60.0, help="seconds of the flights")
    ap.add_argument("--engine", action="store_true", help="also the example, whole engine")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--one", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--one-seconds", type=float, default=10.0, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.one:  # a child process: one engine run, its figures as JSON
        print(json.dumps(engine(a.one, a.one_seconds, a.threads)))
        return
    print(f"{platform.processor() or platform.machine()}, {time.strftime('%Y-%m-%d')}")
    print(f"two busy cores give {ceiling(2):.2f} cores' worth now (_machine.ceiling)")
    with single_threaded():
        costs(a.n + ([10_000] if a.large else []), a.threads)
        flight(1000, a.flight, a.threads)
    runs = ([(1000, a.flight)] if a.engine else []) + ([(10_000, 10.0)] if a.large else [])
    for n, seconds in runs:
        cmd = [sys.executable, __file__, "--one", str(n), "--one-seconds", str(seconds)]
        cmd += ["--threads", str(a.threads)]
        out = subprocess.run(cmd, capture_output=True, text=True, check=True).stdout
        print(_engine_row(json.loads(out.strip().splitlines()[-1]), a.threads))


if __name__ == "__main__":
    main()
