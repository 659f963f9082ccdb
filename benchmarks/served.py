"""The whole command with and without a warm server (``formflight serve``), side by side.

    python benchmarks/served.py [--n 5 1000 10000] [--duration 1] [--repeat 3] [--paper]

Starts a server of its own (a runtime folder of its own), then for each N times
``formflight -q run FILE`` (the scenario file of ``benchmarks/phases.py``: N drones in a
grid, ``--duration`` s sampled at 100 Hz) served and by itself (``FORMFLIGHT_SERVER=0``),
in turn, ``--repeat`` times, and ``--paper`` adds ``formflight -q paper`` (three gain sets,
100 s, both figures). Per row: the medians of the whole command (wall, from the start of
its process to its end), of its flight (the summary table's ``wall s``, summed over its
runs), of the whole minus the flight, and whole / flight; and the median of the pairs'
ratios served / by itself. Each pair runs one after the other, so the ratio holds on a
machine whose speed drifts.
"""

from __future__ import annotations

import argparse
import os
import re
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from phases import scenario_text  # noqa: E402


def flight_seconds(table: str) -> float:
    """The summed ``wall s`` of the summary table's runs (the flights), s: each run's row
    is its name (22 columns) then its values, the closest pair's ``i-j @ t`` one of them,
    the wall time the ninth."""
    lines = table.splitlines()
    head = next(i for i, line in enumerate(lines) if "wall s" in line)
    total = 0.0
    for line in lines[head + 2 :]:
        if not line.strip() or line.startswith("work:"):
            break
        values = re.sub(r"(\S+) @ (\S+)", r"\1@\2", line[23:]).split()
        total += float(values[8])
    return total


def timed(cmd: list[str], env: dict[str, str], cwd: Path) -> tuple[float, float]:
    """The whole command's wall time and its flights' (s)."""
    start = time.perf_counter()
    done = subprocess.run(cmd, env=env, cwd=cwd, capture_output=True, text=True, timeout=1800)
    whole = time.perf_counter() - start
    if done.returncode not in (0, 1, 4):
        sys.exit(f"{' '.join(cmd)} failed ({done.returncode}):\n{done.stderr[-2000:]}")
    return whole, flight_seconds(done.stdout)


def start_server(env: dict[str, str], log: Path) -> subprocess.Popen[bytes]:
    with log.open("w") as err:
        proc = subprocess.Popen(
            [sys.executable, "-m", "formflight", "serve", "--idle", "3600"],
            env=env, stdout=subprocess.DEVNULL, stderr=err,
        )  # fmt: skip
    deadline = time.monotonic() + 600
    while "ready in" not in log.read_text():
        if proc.poll() is not None or time.monotonic() > deadline:
            sys.exit(f"the server did not start:\n{log.read_text()}")
        time.sleep(0.1)
    return proc


def row(name: str, served: list[tuple[float, float]], alone: list[tuple[float, float]]) -> str:
    cells = [f"{name:>10}"]
    for runs in (served, alone):
        whole = statistics.median(w for w, _ in runs)
        flight = statistics.median(f for _, f in runs)
        cells += [f"{whole:8.2f}", f"{flight:8.2f}", f"{whole - flight:8.2f}",
                  f"{whole / max(flight, 1e-9):8.2f}"]  # fmt: skip
    ratio = statistics.median(s[0] / a[0] for s, a in zip(served, alone))
    return " ".join([*cells, f"{ratio:8.2f}"])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, nargs="*", default=[5, 1000, 10_000])
    ap.add_argument("--duration", type=float, default=1.0, help="s of flight")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--paper", action="store_true", help="also formflight paper")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="ff-", dir="/tmp") as tmp:
        folder = Path(tmp)
        env = {k: v for k, v in os.environ.items() if k != "FORMFLIGHT_SERVER"}
        env.update(XDG_RUNTIME_DIR=str(folder), MPLBACKEND="Agg")
        alone_env = {**env, "FORMFLIGHT_SERVER": "0"}
        server = start_server(env, folder / "server.log")
        ready = re.search(r"ready in ([\d.]+) s", (folder / "server.log").read_text())
        took = ready.group(1) if ready else "?"
        load = os.getloadavg()[0]
        print(f"server ready in {took} s; {os.cpu_count()} CPUs, load {load:.2f}; "
              f"medians of {args.repeat} pairs (s)", flush=True)  # fmt: skip
        head = ["", "served", "flight", "-flight", "ratio", "alone", "flight", "-flight",
                "ratio", "s/alone"]  # fmt: skip
        print(" ".join(f"{h:>10}" if i == 0 else f"{h:>8}" for i, h in enumerate(head)))
        try:
            cases: list[tuple[str, list[str]]] = []
            for n in args.n:
                file = folder / f"grid-{n}.toml"
                file.write_text(scenario_text(n, args.duration, 100.0, 0.1))
                cases.append((f"run {n}", ["run", str(file), "--out", "out", "--force"]))
            if args.paper:
                cases.append(("paper", ["paper", "--out", "out", "--force"]))
            for name, cmd in cases:
                full = [sys.executable, "-m", "formflight", "-q", *cmd]
                timed(full, env, folder)  # warm-up: the page cache, the server's first fork
                served, alone = [], []
                for _ in range(args.repeat):
                    served.append(timed(full, env, folder))
                    alone.append(timed(full, alone_env, folder))
                print(row(name, served, alone), flush=True)
        finally:
            server.send_signal(signal.SIGTERM)
            server.wait(timeout=60)
        print(f"load {os.getloadavg()[0]:.2f} at the end")


if __name__ == "__main__":
    main()
