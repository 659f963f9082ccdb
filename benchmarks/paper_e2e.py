"""End-to-end time of ``formflight paper``: the whole process, as a user waits for it.

    python benchmarks/paper_e2e.py [--repeat 3] [--before PATH] [--args "..."]

Runs ``python -m formflight -q paper --force --out TMP`` (plus ``--args``) in a fresh
interpreter ``--repeat`` times after one warm-up run (the kernels compiled or loaded from
numba's cache, the files in the page cache) and prints the median and best wall time and
the CPU seconds of the process and the children it reaped. ``--before`` times another
checkout of formflight the same way (its root goes first on ``PYTHONPATH``), the two in
turn (before, after, before, ...), and prints the ratio after / before of each pair: a
before/after on the same machine under the same load.

Then one more run of each tree in a process that times the command's own parts from its
marks (``cli.exits.doing``: each part from one mark to the next): ``import`` (the
interpreter, from the process's start, and the command line's modules), ``open`` (the
output folder's transaction and the modules it needs), ``kernels`` (numba's cache loaded),
``runs`` (the integrations and their files' bytes; with several cores the command's own
run and matplotlib's import beside the children's runs), ``figures``, ``summary``,
``commit``. Each part gets its wall time, the command's CPU seconds and the CPU seconds
of the children reaped during it (the forked runs and figures of ``cli.runs``), and
``critical``: the larger of the two CPU figures, what the part would take on an idle
machine with a core for each process. ``whole`` is the process from outside; the sum of
the parts' ``critical`` is the wall time to expect on an idle machine (on a loaded one the
wall time is the machine's, the CPU seconds are the command's). The load average is
printed with each table: quote it with the figures.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shlex
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: which of the command's marks (by their first word) opens which part
MARKS = {
    "opening": "open",
    "compiling": "kernels",
    "simulating": "runs",
    "drawing": "figures",
    "summarising": "summary",
    "moving": "commit",
}
PARTS = ("import", "open", "kernels", "runs", "figures", "summary", "commit", "exit")


def _env(tree: Path) -> dict[str, str]:
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", MPLBACKEND="Agg")
    env["PYTHONPATH"] = os.pathsep.join([str(tree), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    return env


def _command(args: list[str], out: Path) -> list[str]:
    return ["-q", "paper", *args, "--force", "--out", str(out)]


def _whole(tree: Path, args: list[str], out: Path) -> tuple[float, float]:
    """One whole command: its wall time and CPU seconds (with the children it reaped)."""
    cmd = [sys.executable, "-m", "formflight", *_command(args, out)]
    with tempfile.TemporaryFile() as err:
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, cwd=tree, env=_env(tree), stdout=subprocess.DEVNULL,
                                stderr=err)  # fmt: skip
        _, status, usage = os.wait4(proc.pid, 0)
        wall = time.perf_counter() - t0
        proc.returncode = os.waitstatus_to_exitcode(status)
        if proc.returncode != 0:
            err.seek(0)
            raise SystemExit(f"formflight paper failed ({proc.returncode}):\n"
                             f"{err.read().decode()[-2000:]}")  # fmt: skip
    return wall, usage.ru_utime + usage.ru_stime


def _cpu_children() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def child(started: float, args: list[str]) -> None:
    """The command in this process, its parts timed from its marks; JSON on stdout."""
    import formflight.cli.exits as exits
    import formflight.cli.simulate as simulate

    marks: list[tuple[str, float, float, float]] = [
        ("import", started, 0.0, 0.0),
        ("open", time.time(), time.process_time(), _cpu_children()),
    ]
    said = simulate.doing

    def doing(what: str) -> None:
        part = MARKS.get(what.split()[0], what)
        if part != marks[-1][0]:
            marks.append((part, time.time(), time.process_time(), _cpu_children()))
        said(what)

    simulate.doing = exits.doing = doing
    command = sys.modules["formflight.cli.main"].main  # called as the formflight script
    hard_exit = os._exit

    def end(status: int) -> None:
        marks.append(("exit", time.time(), time.process_time(), _cpu_children()))
        parts: dict[str, list[float]] = {}
        for (part, t, cpu, kids), (_, t1, cpu1, kids1) in zip(marks, marks[1:]):
            wall, cpu, kids = t1 - t, cpu1 - cpu, kids1 - kids
            old = parts.get(part, [0.0, 0.0, 0.0])
            parts[part] = [old[0] + wall, old[1] + cpu, old[2] + kids]
        print(json.dumps({"parts": parts, "ended": marks[-1][1], "status": status}), flush=True)
        hard_exit(status)

    os._exit = end  # the command line's quick exit: the parts, then the end
    sys.argv = ["formflight", *args]
    command()


def _parts(tree: Path, args: list[str], out: Path) -> dict[str, list[float]]:
    """The parts of one command in ``tree`` (see the module's docstring): part -> [wall,
    command CPU, children's CPU]; ``exit`` and ``whole`` measured from outside."""
    started = time.time()
    cmd = [sys.executable, __file__, "--child", repr(started), *_command(args, out)]
    proc = subprocess.run(cmd, cwd=tree, env=_env(tree), capture_output=True, text=True)
    whole = time.time() - started
    if proc.returncode != 0:
        raise SystemExit(f"formflight paper failed ({proc.returncode}):\n{proc.stderr[-2000:]}")
    report = json.loads(proc.stdout.strip().splitlines()[-1])
    parts: dict[str, list[float]] = report["parts"]
    exit_s = started + whole - report["ended"]
    parts["exit"] = [exit_s, 0.0, 0.0]
    parts["whole"] = [whole, 0.0, 0.0]
    return parts


def _load() -> str:
    return "load average {:.2f} {:.2f} {:.2f}".format(*os.getloadavg())


def main() -> None:
    if sys.argv[1:2] == ["--child"]:
        child(float(sys.argv[2]), sys.argv[3:])
        return
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--before", type=Path, help="another checkout of formflight to compare")
    ap.add_argument("--args", default="", help="extra arguments for formflight paper")
    opts = ap.parse_args()
    args = shlex.split(opts.args)
    trees = {"after": ROOT}
    if opts.before is not None:
        trees = {"before": opts.before.resolve(), "after": ROOT}
    with tempfile.TemporaryDirectory(prefix="paper-e2e-") as tmp:
        out = Path(tmp)
        for name, tree in trees.items():  # compile or load the kernels; the page cache
            _whole(tree, args, out / name)
        runs: dict[str, list[tuple[float, float]]] = {name: [] for name in trees}
        for _ in range(opts.repeat):
            for name, tree in trees.items():
                runs[name].append(_whole(tree, args, out / name))
        load = _load()
        parts = {name: _parts(tree, args, out / name) for name, tree in trees.items()}
        load_parts = _load()
    print(f"formflight -q paper {' '.join(args)}: {opts.repeat} runs each, {load}")
    print(f"{'tree':<8}{'wall median':>12}{'wall best':>11}{'cpu median':>12}  path")
    for name, tree in trees.items():
        walls, cpus = zip(*runs[name])
        print(f"{name:<8}{statistics.median(walls):12.2f}{min(walls):11.2f}"
              f"{statistics.median(cpus):12.2f}  {tree}")  # fmt: skip
    if "before" in runs:
        ratios = [a[0] / b[0] for a, b in zip(runs["after"], runs["before"])]
        cpu_ratios = [a[1] / b[1] for a, b in zip(runs["after"], runs["before"])]
        print(f"after / before, pair by pair: wall {', '.join(f'{r:.2f}' for r in ratios)} "
              f"(median {statistics.median(ratios):.2f}); cpu median "
              f"{statistics.median(cpu_ratios):.2f}")  # fmt: skip
    print(f"\nparts of one run each (s), {load_parts}; critical = max(command, children) CPU")
    head = "".join(f"{n + ' ' + c:>17}" for n in trees for c in ("wall", "cpu", "critical"))
    print(f"{'part':<9}{head}")
    totals = {name: [0.0, 0.0] for name in trees}
    for part in (*PARTS, "whole"):
        row = f"{part:<9}"
        for name in trees:
            wall, cpu, kids = parts[name].get(part, [0.0, 0.0, 0.0])
            critical = max(cpu, kids) if part not in ("exit", "whole") else wall
            if part != "whole":
                totals[name][0] += wall
                totals[name][1] += critical
            cpu_text = f"{cpu:.2f}+{kids:.2f}" if kids > 0.005 else f"{cpu:.2f}"
            shown = (f"{wall:17.2f}{'':>17}{'':>17}" if part == "whole"
                     else f"{wall:17.2f}{cpu_text:>17}{critical:17.2f}")  # fmt: skip
            row += shown
        print(row)
    for name in trees:
        wall, critical = totals[name]
        whole = parts[name]["whole"][0]
        print(
            f"{name}: whole / sum of the parts' wall {whole / wall:.2f}; "
            f"sum of the parts' critical CPU {critical:.2f} s (an idle machine's wall)"
        )


if __name__ == "__main__":
    main()
