"""Runtime headroom: ``formflight swarm`` with N drone processes at 100 Hz on this machine.

    python benchmarks/swarm_headroom.py [--n 5 12 25] [--duration 60] [--rate 100] [--seed 1]
                                        [--no-fork-server]

For each N the launcher API (:func:`formflight.runtime.flight.run_swarm`, what
``formflight swarm`` runs) flies a random sparse swarm (``_swarms.random_sparse_swarm``:
mean in-degree ~2) with one process per drone plus the leader and the plant, then the
sampled-data engine flies the same scenario. One row per N:

* ``procs``: node processes (N + 2); ``start s``: launch (the call) to the start epoch,
  i.e. the first tick (spawning, imports, kernels, links);
* ``ticks``: ticks per node; ``misses``: the report's deadline misses summed over every
  link (a link's miss: a receiver tick at which the message for that tick had been sent but
  had not arrived, so an older one was used), as a count and as % of link-ticks (every
  link at every tick of its receiver); ``node %``: node-ticks at which at least one input
  missed, % of all node-ticks (drones and plant);
* ``skipped``: ticks drones jumped over after losing the CPU for a whole period;
* ``max dp m``: ``max |p - p_engine|`` over drones and time against the sampled engine;
* ``tick ms``: a drone's tick, from its start to its record (waiting for the state
  message, the law, the log), p50 and p99 over every drone tick;
* ``cpu %``: CPU time of each node process over the flight, % of one core (median and
  max over processes; from ``/proc/<pid>/stat``, sampled every second), and the share of it
  spent on Zenoh's threads (``app``/``rx``/``tx``/``net``/``acc``, by thread name);
* ``RSS MiB``: the largest resident memory of each node process (``VmRSS``, sampled every
  second; forked processes count the pages they share with the fork server in each),
  median and max over processes;
* ``others``: cores busy with other work during the flight (the machine's CPU time from
  ``/proc/stat`` less this process's and its children's), of ``os.cpu_count()``;
* ``load``: ``/proc/loadavg`` (1 min) at the end of the flight (it counts this run's own
  processes too); ``wall s``: the whole call.

Every node process is a child of this one (``--fork-server``: of the fork server, its
child). The machine may be shared: the load column
says how busy it was.
"""

from __future__ import annotations

import argparse
import os
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np

if TYPE_CHECKING:
    from formflight.runtime.report import SwarmRun
    from formflight.scenario.model import Scenario

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

from _machine import header, load  # noqa: E402

#: Zenoh's tokio runtimes name their worker threads ``<runtime>-<i>``.
ZENOH_THREADS = ("app-", "rx-", "tx-", "net-", "acc-")
TICK = os.sysconf("SC_CLK_TCK")


def _cpu_of(pid: int) -> tuple[float, float] | None:
    """(all threads, Zenoh's threads) CPU seconds of process ``pid``, or None if gone."""
    total = zenoh = 0.0
    try:
        for tid in os.listdir(f"/proc/{pid}/task"):
            with open(f"/proc/{pid}/task/{tid}/stat") as fh:
                stat = fh.read()
            name = stat[stat.index("(") + 1 : stat.rindex(")")]
            rest = stat[stat.rindex(")") + 2 :].split()
            s = (int(rest[11]) + int(rest[12])) / TICK  # utime + stime
            total += s
            if name.startswith(ZENOH_THREADS):
                zenoh += s
    except (OSError, ValueError):
        return None
    return total, zenoh


def _rss(pid: int) -> float | None:
    """Resident memory of process ``pid`` (MiB), or None if gone."""
    try:
        with open(f"/proc/{pid}/status") as fh:
            for line in fh:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None


def _busy() -> float:
    """CPU seconds the whole machine has been busy (every state but idle and iowait)."""
    with open("/proc/stat") as fh:
        f = [int(x) for x in fh.readline().split()[1:]]
    return (sum(f[:8]) - f[3] - f[4]) / TICK


def _children(parent: int) -> list[int]:
    out = []
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            with open(f"/proc/{d}/stat") as fh:
                stat = fh.read()
        except OSError:
            continue
        if int(stat[stat.rindex(")") + 2 :].split()[1]) == parent:
            out.append(int(d))
    return out


@dataclass
class Sampler:
    """CPU seconds of every child process, sampled every second until :meth:`stop`."""

    history: dict[int, list[tuple[float, float, float]]] = field(default_factory=dict)
    #: largest resident memory seen of each process (MiB)
    rss: dict[int, float] = field(default_factory=dict)
    #: (time, CPU seconds of the whole machine, of this process)
    machine: list[tuple[float, float, float]] = field(default_factory=list)
    _done: threading.Event = field(default_factory=threading.Event)

    def start(self) -> None:
        threading.Thread(target=self._run, daemon=True).start()

    def _run(self) -> None:
        me = os.getpid()
        while not self._done.wait(1.0):
            now = time.time()
            kids = _children(me)  # and theirs: nodes forked by the fork server
            for pid in [*kids, *(g for k in kids for g in _children(k))]:
                c = _cpu_of(pid)
                if c is not None:
                    self.history.setdefault(pid, []).append((now, *c))
                m = _rss(pid)
                if m is not None:
                    self.rss[pid] = max(m, self.rss.get(pid, 0.0))
            own = os.times()
            self.machine.append((now, _busy(), own.user + own.system))

    def stop(self) -> None:
        self._done.set()

    def others(self, epoch: float) -> float:
        """Cores busy with other work than this run (the machine's CPU time less that of
        this process and its children), on average from ``epoch`` to the last sample."""
        before = [m for m in self.machine if m[0] <= epoch] or self.machine[:1]
        (t0, b0, o0), (t1, b1, o1) = before[-1], self.machine[-1]
        ours = o1 - o0
        for samples in self.history.values():
            old = [x for x in samples if x[0] <= t0]
            new = [x for x in samples if x[0] <= t1]
            if new:
                ours += new[-1][1] - (old[-1][1] if old else 0.0)
        return (b1 - b0 - ours) / max(t1 - t0, 1e-9)

    def usage(self, epoch: float) -> tuple[np.ndarray, float]:
        """CPU % of one core of each process from ``epoch`` on; Zenoh threads' share."""
        pct, tot, zen = [], 0.0, 0.0
        for samples in self.history.values():
            before = [s for s in samples if s[0] <= epoch]
            t0, c0, z0 = before[-1] if before else samples[0]
            t1, c1, z1 = samples[-1]
            if t1 - t0 < 2.0:
                continue  # a process that lived < 2 s of the flight (standby, helper)
            pct.append(100 * (c1 - c0) / (t1 - t0))
            tot += c1 - c0
            zen += z1 - z0
        return np.array(pct), (zen / tot if tot > 0 else float("nan"))


def _leader(run_dir: Path, dt: float) -> tuple[float, np.ndarray]:
    """The start epoch, from the leader's first record (its send for ``t_0``, at phase 0
    of the period before the epoch), and the sequence numbers the leader sent."""
    from formflight.runtime.records import LEADER_DTYPE, read_records

    rec = read_records(run_dir / "leader.0.ticks", LEADER_DTYPE)
    return float(rec["wall"][0] - rec["late"][0]) + dt, rec["seq"][rec["sent"]]


def _startup(run_dir: Path) -> dict[str, float]:
    """Median and max over the node processes of each start-up step (s): ``spawn`` (the
    interpreter and the imports), ``session`` (Zenoh open), ``node`` (the scenario, the
    gains, the kernels from numba's cache), ``links`` (until every link is up)."""
    import json

    steps: dict[str, list[float]] = {}
    for f in run_dir.glob("*.0.json"):
        for k, v in json.loads(f.read_text()).get("startup_s", {}).items():
            steps.setdefault(k, []).append(v)
    out = {}
    for k, v in steps.items():
        out[f"{k} med"], out[f"{k} max"] = float(np.median(v)), float(np.max(v))
    return out


def _node_misses(
    run: SwarmRun, sc: Scenario, leader_sent: np.ndarray
) -> tuple[int, int, int, np.ndarray]:
    """(node-ticks with a miss, node-ticks, link-ticks, clean (N,) bool: drones none of
    whose inputs, control link or upstream drones ever missed, or skipped a tick, so that
    they fly the engine's flight) from the recorded inputs, with the
    report's rule: at tick ``k`` an input misses when the message for ``t_k`` was sent and
    an older one was used (no ``[network]`` table: a drone sends ``t_{k+1}`` and ``u_k`` at
    each tick it runs, the plant every state)."""
    from formflight.runtime.netlayer import in_neighbours

    timing = run.timing
    ticked = {
        i: np.concatenate([inc.ticks["tick"] for inc in incs]) for i, incs in timing.drones.items()
    }
    missed = ticks = links = 0
    dirty = np.zeros(sc.n_drones + 1, dtype=bool)  # 1-based
    for i, incs in timing.drones.items():
        nbs = in_neighbours(sc, i)
        hears = float(sc.graph.leader_weights[i - 1]) > 0
        for inc in incs:
            r = inc.ticks
            k = r["tick"]
            bad = r["state_seq"] < k
            nb = r["nb_seq"].reshape(len(r), -1)
            for col, j in enumerate(nbs):
                bad |= np.isin(k, ticked.get(j, np.zeros(0)) + 1) & (nb[:, col] < k)
            if hears:
                bad |= np.isin(k, leader_sent) & (r["leader_seq"] < k)
            missed += int(bad.sum())
            dirty[i] |= bool(bad.any()) or bool((r["elapsed"] > 1).any()) or len(incs) > 1
            ticks += len(r)
            links += (len(nbs) + 1 + hears) * len(r)
    applied = timing.plant_applied  # (T, N): the plant at tick k applies u for tick k
    k = np.arange(len(applied))
    sent = np.stack(
        [np.isin(k, ticked.get(i, np.zeros(0))) for i in range(1, applied.shape[1] + 1)], 1
    )
    late = sent & (applied < k[:, None])
    missed += int(late.any(axis=1).sum())
    ticks += len(applied)
    links += applied.size
    dirty[1:] |= late.any(axis=0)
    dirty[[i for i in range(1, sc.n_drones + 1) if i not in timing.drones]] = True
    for i in range(1, sc.n_drones + 1):  # the graph is acyclic: upstream first
        dirty[i] |= any(dirty[j] for j in in_neighbours(sc, i))
    return missed, ticks, links, ~dirty[1:]


def one(
    n: int, duration: float, rate: float, seed: int, fork: bool = False, transport: str = "udp"
) -> dict[str, Any]:
    import shutil

    from _swarms import random_sparse_swarm

    from formflight.engines.sampled import simulate_sampled
    from formflight.runtime.flight import run_swarm
    from formflight.runtime.options import SwarmOptions, swarm_settings
    from formflight.runtime.report import SwarmRun, compare_positions

    sc = swarm_settings(random_sparse_swarm(n, seed=seed), duration, rate)
    sampler = Sampler()
    sampler.start()
    t0 = time.time()
    opts = SwarmOptions(
        progress=False, keep_logs=True, fork_server=fork, transport=cast(Any, transport)
    )
    run = run_swarm(sc, os.urandom(32), "generated by the benchmark", opts)
    wall = time.time() - t0
    load_1m = float(load())
    sampler.stop()
    assert isinstance(run, SwarmRun) and run.run_dir is not None  # one machine: the recorder
    epoch, leader_sent = _leader(run.run_dir, 1.0 / rate)
    cpu, zenoh_share = sampler.usage(epoch)
    rss = np.array([sampler.rss[p] for p in sampler.history if p in sampler.rss])
    others = sampler.others(epoch)
    startup = _startup(run.run_dir)
    shutil.rmtree(run.run_dir, ignore_errors=True)
    misses = sum(int(r.deadline_misses or 0) for r in run.links)  # None: never heard
    by_kind: dict[str, int] = {}
    for link in run.links:  # kinds: drone (graph edges), leader, state, control
        by_kind[link.kind] = by_kind.get(link.kind, 0) + int(link.deadline_misses or 0)
    node_missed, node_ticks, link_ticks, clean = _node_misses(run, sc, leader_sent)
    busy = np.concatenate(
        [inc.ticks["busy"] for incs in run.timing.drones.values() for inc in incs]
    )
    engine = simulate_sampled(sc)
    per_drone = compare_positions(run.dataset, engine)
    dp = float(np.nanmax(per_drone))
    dp_clean = float(per_drone[clean].max()) if clean.any() else float("nan")
    return {
        "n": n,
        "transport": transport,
        "procs": n + 2,
        "start": epoch - t0,
        "ticks": round(duration * rate) + 1,
        "misses": misses,
        "miss_pct": 100 * misses / link_ticks,
        "node_pct": 100 * node_missed / node_ticks,
        "skipped": sum(run.skipped.values()),
        "dp": dp,
        "clean": int(clean.sum()),
        "dp_clean": dp_clean,
        "busy50": 1e3 * float(np.median(busy)),
        "busy99": 1e3 * float(np.percentile(busy, 99)),
        "cpu_med": float(np.median(cpu)) if cpu.size else float("nan"),
        "cpu_max": float(cpu.max()) if cpu.size else float("nan"),
        "rss_med": float(np.median(rss)) if rss.size else float("nan"),
        "rss_max": float(rss.max()) if rss.size else float("nan"),
        "zenoh": 100 * zenoh_share,
        "load": load_1m,
        "others": others,
        "wall": wall,
        "faults": len(run.failures),
        "startup": startup,
        "by_kind": by_kind,
    }


def _table(rows: list[dict[str, Any]]) -> str:
    head = (
        "|   N | transport | procs | start s | ticks | misses | miss % | node % | skipped "
        "| max dp m "
        "| tick ms p50/p99 | cpu % med/max | zenoh % | RSS MiB med/max | others | load "
        "| wall s |"
    )
    out = [head, "|" + "|".join("-" * (len(c)) for c in head.split("|")[1:-1]) + "|"]
    for r in rows:
        out.append(
            f"| {r['n']:>3} | {r['transport']:<9} | {r['procs']:>5} | {r['start']:>7.1f} "
            f"| {r['ticks']:>5} "
            f"| {r['misses']:>6} | {r['miss_pct']:>6.3f} | {r['node_pct']:>6.2f} "
            f"| {r['skipped']:>7} | {r['dp']:>8.2g} | {r['busy50']:>7.2f}/{r['busy99']:<7.2f} "
            f"| {r['cpu_med']:>6.1f}/{r['cpu_max']:<6.1f} | {r['zenoh']:>7.0f} "
            f"| {r['rss_med']:>7.0f}/{r['rss_max']:<7.0f} "
            f"| {r['others']:>6.2f} | {r['load']:>4.1f} | {r['wall']:>6.1f} |"
        )
    return "\n".join(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, nargs="+", default=[5, 12, 25])
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--rate", type=float, default=100.0)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument(
        "--fork-server",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="fork the node processes from one warm interpreter (SwarmOptions.fork_server, "
        "formflight swarm's default; --no-fork-server: start each one)",
    )
    ap.add_argument(
        "--transport",
        choices=["udp", "zenoh", "both"],
        default="udp",
        help="how the nodes' messages travel (SwarmOptions.transport); both: a row of each "
        "per N, one after the other",
    )
    args = ap.parse_args()
    print(header(args.duration, args.rate), flush=True)
    from formflight.engines import warm_up

    warm_up()  # compiled once here: the first row's start-up is not a cold cache
    rows = []
    transports = ["zenoh", "udp"] if args.transport == "both" else [args.transport]
    for n, tr in ((n, tr) for n in args.n for tr in transports):
        rows.append(one(n, args.duration, args.rate, args.seed, args.fork_server, tr))
        r = rows[-1]
        if r["faults"]:
            print(f"# N = {n}: {r['faults']} fault(s) (stalls or nodes that stopped)", flush=True)
        print(_table(rows[-1:]).splitlines()[-1], flush=True)
        steps = ", ".join(f"{k} {v:.2f}" for k, v in r["startup"].items())
        print(f"#   N = {n} start-up per process (s): {steps}", flush=True)
        kinds = ", ".join(f"{k} {v}" for k, v in r["by_kind"].items())
        print(f"#   N = {n} misses by link kind: {kinds}", flush=True)
        print(
            f"#   N = {n}: {r['clean']} drones with no miss upstream (inputs, control, "
            f"ticks): max |p - p_engine| {r['dp_clean']:.3g} m",
            flush=True,
        )
    print(_table(rows))


if __name__ == "__main__":
    main()
