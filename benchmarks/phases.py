"""Where a whole ``formflight run`` spends its wall time, part by part, at N drones.

    python benchmarks/phases.py [--n 5 1000 10000] [--big] [--duration 1] [--rate 100]
                                [--sample-interval 0.1] [--threads 2]

Each N is one ``formflight run`` in a process of its own (``--child``), of a scenario file
written here: N drones in a grid 3 m apart, each hearing its 4 nearest (``knn``), the
first ten hearing the paper's leader, every drone with its own random ``dE, dGamma``, a
short sampled flight (``--duration`` s at ``--rate`` Hz). The child imports the modules
the command needs, then runs the command itself (``formflight.cli.main`` with ``run FILE
--out DIR``), timing its parts from the command's own marks (``cli.exits.doing``: each
part from one mark to the next) and from hooks on the engine. The parent measures the
whole command, from before it starts the process to the process's end, and prints per N:

``import`` (the interpreter and the modules the command needs), ``compile`` (numba's
cache loaded, or the kernels compiled when cold), ``read`` (the file read and validated),
``check`` (``formflight check``'s pass), ``open`` (the output folder's transaction: its
probes and the disk space it reserves), ``setup`` (the engine's swarm before the first
tick: the first gains, the plant), ``stream`` (the result file opened and closed: its
attributes, its last block), ``flight`` (the ticks, the samples written alongside: the
wall time the result file stores), ``engine`` (the rest of the engine's call), ``figures``
(drawn and saved), ``summary``, ``commit`` (the files moved into place, the summary
printed), ``exit`` (the process's end after the command), ``rest`` (whatever the whole
has beyond these), ``whole``, ``-flight`` (whole minus flight) and ``ratio`` (whole /
flight), ``cpu`` (the user and system CPU seconds of the process, all threads, and of
the children it reaped: steadier than the wall on a shared machine) and the machine's
1-minute load average when the row ended; then the CPU seconds of each part of the same
runs in the command's own process (with two cores or more, the figures of a streamed run
are drawn by the child ``formflight run`` forks at its start, ``cli.runs.figures_primed``:
their CPU is in ``cpu`` only).

``--big`` adds N = 100,000 (a scenario file holds at most ``scenario.schema.MAX_DRONES``
= 10,000 drones: the 100,000 are written into a result file of one tick by
``engines.simulate_sampled`` first, and ``formflight run RESULT.nc`` flies them again,
its ``read`` being that file's stored scenario, its samples every ``--sample-interval``
s as the files' runs). A table row is one run: the ratio's
two terms come from the same process.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

#: the parts of the command, in the order of the table (see the module's docstring)
PARTS = (
    "import",
    "compile",
    "read",
    "check",
    "open",
    "setup",
    "stream",
    "flight",
    "engine",
    "figures",
    "summary",
    "commit",
    "exit",
)
#: which of the command's marks (``cli.exits.doing``, by their first word) opens which part
MARKS = {
    "reading": "read",
    "checking": "check",
    "opening": "open",
    "compiling": "compile",
    "simulating": "engine",
    "drawing": "figures",
    "summarising": "summary",
    "moving": "commit",
}

SCENARIO = """\
name = "grid of {n}"

[simulation]
duration = {duration}
sample_interval = {sample_interval}
mode = "sampled"
rate_hz = {rate}

[leader]
name = "paper"

[leader.polynomial]
y = [0.0, 1.0]

[[leader.sinusoids]]
axis = "z"
amplitude = 1.0
omega = 0.3

[graph]
generator = {{ kind = "knn", k = {k} }}
leader_to = {leader_to}

[formation]
shape = "grid"
spacing = 3.0
columns = {columns}

[drones]
count = {n}
E_nom = -2.0
Gamma_nom = 1.0
dE = {{ distribution = "uniform", low = -0.5, high = 0.5, seed = 7 }}
dGamma = {{ distribution = "uniform", low = -0.3, high = 0.6, seed = 11, structure = "diagonal" }}
p_init = {{ shape = "grid", spacing = 3.0, columns = {columns}, jitter = 1.0, seed = 1 }}
v_init = [0.0, 0.0, 0.0]

[gains]
mu_alpha = 1.0
mu_zeta = 50.0
kappa = 1.0
"""


def scenario_text(n: int, duration: float, rate: float, sample_interval: float) -> str:
    """The benchmark's scenario file for ``n`` drones (see the module's docstring)."""
    return SCENARIO.format(
        n=n,
        duration=duration,
        rate=rate,
        sample_interval=sample_interval,
        k=min(4, n - 1),
        leader_to=list(range(1, min(10, n) + 1)),
        columns=max(1, round(n**0.5)),
    )


def big_result(n: int, folder: Path, rate: float, sample_interval: float) -> Path:
    """A result file of one tick of ``n`` drones (the scenario file's swarm beyond
    ``MAX_DRONES``): its stored scenario is what ``formflight run RESULT.nc`` reads."""
    import numpy as np

    from formflight.blas import single_threaded
    from formflight.core.graph import Graph
    from formflight.engines.sampled import simulate_sampled
    from formflight.scenario import generators as gen
    from formflight.scenario import loads_scenario

    small = loads_scenario(scenario_text(100, 1.0 / rate, rate, 1.0 / rate))
    side = round(n**0.5)
    grid = np.stack(np.meshgrid(np.arange(side), np.arange(-(-n // side))), -1).reshape(-1, 2)
    formation = np.column_stack([3.0 * grid[:n], np.zeros(n)])
    edges = gen.knn(range(1, n + 1), formation, 4) + gen.leader_edges(range(1, 11), 1.0)
    rng = np.random.default_rng(7)
    dE = rng.uniform(-0.5, 0.5, (n, 3, 3))
    dG = rng.uniform(-0.3, 0.6, (n, 3))[:, :, None] * np.eye(3)
    plant = type(small.plant)(
        np.broadcast_to(-2.0 * np.eye(3), (n, 3, 3)), np.broadcast_to(np.eye(3), (n, 3, 3)), dE, dG
    )
    sc = small.__class__(
        leader=small.leader,
        graph=Graph.from_edges(n, edges),
        formation=formation,
        plant=plant,
        p_init=formation + rng.uniform(-1.0, 1.0, (n, 3)),
        v_init=np.zeros((n, 3)),
        gains=type(small.gains).of(n, 1.0, 50.0, 1.0),
        simulation=small.simulation,
        name=f"grid of {n}",
    )
    path = folder / f"grid-{n}.nc"
    with single_threaded():
        simulate_sampled(sc, stream_to=path).close()
    return path


def child(file: str, out: str, duration: float, started: float, more: list[str]) -> None:
    """One ``formflight run`` in this process (``more``: its further options), its parts'
    seconds as JSON on stdout."""
    import formflight.cli.exits as exits
    import formflight.cli.simulate as simulate
    import formflight.engines
    import formflight.engines.sampled as sampled
    import formflight.results.dataset as dataset
    import formflight.results.metrics
    import formflight.results.output
    import formflight.results.plotting
    import formflight.results.separation
    import formflight.scenario.checks
    import formflight.scenario.report  # noqa: F401
    from formflight.cli import main as command

    times: dict[str, float] = {}
    marks: list[tuple[float, str]] = []
    cpu_marks: list[float] = []  # the process's CPU seconds (all threads) at each mark
    cpu: dict[str, float] = {}
    said = simulate.doing

    def doing(what: str) -> None:
        marks.append((time.time(), MARKS.get(what.split()[0], what)))
        cpu_marks.append(time.process_time())
        said(what)

    def timed(name: str, func):  # type: ignore[no-untyped-def]
        def wrapper(*args, **kwargs):  # type: ignore[no-untyped-def]
            t = time.time()
            try:
                return func(*args, **kwargs)
            finally:
                if marks and marks[-1][1] == "engine":  # not the compile part's warm-up
                    times[name] = times.get(name, 0.0) + time.time() - t

        return wrapper

    flown: list[float] = []
    engine = sampled.simulate_sampled

    def simulate_sampled(*args, **kwargs):  # type: ignore[no-untyped-def]
        ds = engine(*args, **kwargs)
        if marks and marks[-1][1] == "engine":
            flown.append(float(ds.attrs["wall_time_s"]))
        return ds

    simulate.doing = doing
    exits.doing = doing
    sampled.simulate_sampled = simulate_sampled
    sampled.SampledSwarm.__init__ = timed("setup", sampled.SampledSwarm.__init__)
    dataset.NetCDFStream.__init__ = timed("stream", dataset.NetCDFStream.__init__)
    dataset.NetCDFStream.close = timed("stream", dataset.NetCDFStream.close)
    sys.argv = ["formflight", "run", file, "--out", out, "--duration", str(duration), *more]
    t_run = time.time()
    times["import"] = t_run - started  # the interpreter, the modules above, the hooks
    cpu["import"] = time.process_time()
    hard_exit = os._exit

    def report(status: int) -> None:
        """The parts, once the command is done (the command line's own end, as the
        ``formflight`` script has it: ``os._exit`` for ``run``)."""
        t_end = time.time()
        times["status"] = float(status)
        ends = [t for t, _ in marks[1:]] + [t_end]
        for (t, part), end in zip(marks, ends):
            times[part] = times.get(part, 0.0) + end - t
        times["flight"] = sum(flown)
        within = times["flight"] + times.get("setup", 0.0) + times.get("stream", 0.0)
        times["engine"] = times.get("engine", 0.0) - within  # the engine's own rest
        times["read"] = times.get("read", 0.0) + (marks[0][0] - t_run if marks else 0.0)
        times["ended"] = t_end
        cpu_ends = [*cpu_marks[1:], time.process_time()]
        for (_, part), c0, c1 in zip(marks, cpu_marks, cpu_ends):
            cpu[part] = cpu.get(part, 0.0) + c1 - c0
        if cpu_marks:  # the command's start, before its first mark, with its reading
            cpu["read"] = cpu.get("read", 0.0) + cpu_marks[0] - cpu["import"]
        times.update({f"cpu {part}": c for part, c in cpu.items()})
        print(json.dumps(times), flush=True)

    def end(status: int) -> None:
        report(status)
        hard_exit(status)

    os._exit = end  # the command line's quick exit
    try:
        command.main()  # as the formflight script calls it (args from sys.argv)
    except SystemExit as exc:  # a command that ends as Python does
        report(int(exc.code or 0))
        raise


def one(n: int, args: argparse.Namespace, folder: Path) -> dict[str, float]:
    """The parts of one ``formflight run`` of ``n`` drones, and the whole from outside."""
    if n <= 10_000:
        file = folder / f"grid-{n}.toml"
        file.write_text(scenario_text(n, args.duration, args.rate, args.sample_interval))
    else:
        file = big_result(n, folder, args.rate, args.sample_interval)
    env = dict(os.environ, MPLBACKEND="Agg")
    if args.threads:
        env["FORMFLIGHT_THREADS"] = str(args.threads)
    out = folder / f"out-{n}"
    started = time.time()
    cmd = [sys.executable, __file__, "--child", str(file), str(out), str(args.duration)]
    # the result file's stored run samples every tick: the same samples as the files' runs
    more = [] if n <= 10_000 else ["--sample-interval", str(args.sample_interval)]
    with tempfile.TemporaryFile("w+") as err:
        proc = subprocess.Popen(
            [*cmd, repr(started), *more], env=env, stdout=subprocess.PIPE, stderr=err, text=True
        )
        assert proc.stdout is not None
        stdout = proc.stdout.read()
        _, status, usage = os.wait4(proc.pid, 0)
        whole = time.time() - started
        proc.returncode = os.waitstatus_to_exitcode(status)
        err.seek(0)
        if proc.returncode not in (0, 1, 4):  # 1: a sufficient condition fails, 4: diverged
            sys.exit(f"N = {n}: the run failed ({proc.returncode}):\n{err.read()[-3000:]}")
    times = json.loads(stdout.strip().splitlines()[-1])
    times["whole"] = whole
    times["cpu"] = usage.ru_utime + usage.ru_stime
    times["exit"] = started + whole - times.pop("ended")
    times["load"] = os.getloadavg()[0]
    return times


def table(rows: list[tuple[int, dict[str, float]]]) -> str:
    """The parts per N (seconds), the whole and its ratio to the flight."""
    head = ["N", *PARTS, "rest", "whole", "-flight", "ratio", "cpu", "load"]
    lines = [" ".join(f"{h:>8}" for h in head)]
    for n, t in rows:
        known = sum(t.get(p, 0.0) for p in PARTS)
        cells = [f"{n:>8}"] + [f"{t.get(p, 0.0):8.2f}" for p in PARTS]
        cells += [f"{t['whole'] - known:8.2f}", f"{t['whole']:8.2f}"]
        cells += [f"{t['whole'] - t['flight']:8.2f}", f"{t['whole'] / t['flight']:8.2f}"]
        cells += [f"{t['cpu']:8.2f}", f"{t['load']:8.2f}"]
        lines.append(" ".join(cells))
    return "\n".join(lines)


#: the parts whose CPU seconds the child measures (the engine's: set-up, stream, flight and
#: the rest together)
CPU_PARTS = ("import", "compile", "read", "check", "open", "engine", "figures", "summary", "commit")


def cpu_table(rows: list[tuple[int, dict[str, float]]]) -> str:
    """The CPU seconds (the process's, all threads) per part and in all, per N."""
    lines = [" ".join(f"{h:>8}" for h in ("N", *CPU_PARTS, "cpu"))]
    for n, t in rows:
        cells = [f"{n:>8}"] + [f"{t.get(f'cpu {p}', 0.0):8.2f}" for p in CPU_PARTS]
        lines.append(" ".join([*cells, f"{t['cpu']:8.2f}"]))
    return "\n".join(lines)


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "--child":
        file, out, duration, started = sys.argv[2:6]
        child(file, out, float(duration), float(started), sys.argv[6:])
        return
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, nargs="+", default=[5, 1000, 10_000])
    ap.add_argument("--big", action="store_true", help="also N = 100,000 (a result file)")
    ap.add_argument("--duration", type=float, default=1.0, help="s of flight")
    ap.add_argument("--rate", type=float, default=100.0, help="Hz")
    ap.add_argument("--sample-interval", type=float, default=0.1, help="s")
    ap.add_argument("--threads", type=int, default=None, help="FORMFLIGHT_THREADS")
    args = ap.parse_args()
    sizes = list(args.n) + ([100_000] if args.big else [])
    print(
        f"formflight run, parts in seconds (wall); {args.duration:g} s sampled flight at "
        f"{args.rate:g} Hz, samples every {args.sample_interval:g} s; {os.cpu_count()} CPUs",
        flush=True,
    )
    rows = []
    with tempfile.TemporaryDirectory(prefix="formflight-phases-") as tmp:
        for n in sizes:
            rows.append((n, one(n, args, Path(tmp))))
            print(table(rows).splitlines()[-1] if len(rows) > 1 else table(rows), flush=True)
    print("\nCPU seconds of the same runs, per part (the engine: set-up, stream and flight)")
    print(cpu_table(rows))


if __name__ == "__main__":
    main()
