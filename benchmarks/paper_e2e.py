"""End-to-end time of ``formflight paper``: the whole process, as a user waits for it.

    python benchmarks/paper_e2e.py [--repeat 3] [--tree PATH] [--args "..."]

Runs ``python -m formflight paper --no-progress --out TMP`` in a fresh interpreter
``--repeat`` times after one warm-up run (the kernels compiled or loaded from numba's
cache, the files in the page cache) and prints the best wall time. Then one more run
under cProfile splits the process into phases (imports, loading the kernels, the
integrations, the datasets, drawing the figures, rendering them to PNG/PDF, the commit):
the profiler slows Python-heavy phases, so the phases are given as seconds under the
profiler and as shares of its total. ``--tree`` times another checkout of formflight
(its root goes first on ``PYTHONPATH``), for a before/after on the same machine.
"""

from __future__ import annotations

import argparse
import os
import pstats
import shlex
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: phase name -> the functions whose cumulative time it is (file suffix, function name)
PHASES = {
    "imports": [("<frozen importlib._bootstrap>", "_find_and_load")],
    "kernels (load)": [("engines/compile.py", "prepare"), ("engines/__init__.py", "warm_up")],
    "integrations": [("engines/continuous.py", "simulate_continuous")],
    "datasets (netCDF)": [("results/output.py", "write_dataset")],
    "figures (draw)": [
        ("results/plotting.py", "plot_errors"),
        ("results/plotting.py", "plot_paths"),
    ],
    "figures (render)": [("results/output.py", "write_figure")],
    "commit": [("results/output.py", "commit")],
}


def _env(tree: Path) -> dict[str, str]:
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
    env["PYTHONPATH"] = os.pathsep.join([str(tree), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    return env


def _run(tree: Path, args: list[str], out: Path, profile: Path | None = None) -> float:
    cmd = [sys.executable]
    if profile is not None:
        cmd += ["-m", "cProfile", "-o", str(profile)]
    cmd += ["-m", "formflight", "paper", *args, "--no-progress", "--out", str(out)]
    t0 = time.perf_counter()
    r = subprocess.run(cmd, cwd=tree, env=_env(tree), capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        raise SystemExit(f"formflight paper failed ({r.returncode}):\n{r.stderr[-2000:]}")
    return wall


def _phases(profile: Path) -> tuple[dict[str, float], float]:
    stats = pstats.Stats(str(profile))
    table = stats.stats  # type: ignore[attr-defined]
    total = max(ct for (_, _, _, ct, _) in table.values())
    out = {}
    for phase, keys in PHASES.items():
        out[phase] = sum(
            ct
            for (path, _, name), (_, _, _, ct, _) in table.items()
            for suffix, fn in keys
            if name == fn and path.endswith(suffix)
        )
    return out, total


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--tree", type=Path, default=ROOT, help="checkout of formflight to time")
    ap.add_argument("--args", default="", help="extra arguments for formflight paper")
    opts = ap.parse_args()
    args = shlex.split(opts.args)
    tree = opts.tree.resolve()
    with tempfile.TemporaryDirectory(prefix="paper-e2e-") as tmp:
        root = Path(tmp)
        _run(tree, args, root / "warm")  # compile or load the kernels; warm the page cache
        walls = [_run(tree, args, root / f"run-{k}") for k in range(opts.repeat)]
        prof = root / "paper.prof"
        profiled = _run(tree, args, root / "profiled", profile=prof)
        phases, total = _phases(prof)
    print(f"formflight paper {' '.join(args)} ({tree})")
    print(f"total wall s, best of {opts.repeat}: {min(walls):.2f} (all: "
          f"{', '.join(f'{w:.2f}' for w in walls)})")  # fmt: skip
    print(f"phases under cProfile (its run: {profiled:.2f} s wall, {total:.2f} s profiled):")
    for phase, seconds in phases.items():
        print(f"  {phase:<20} {seconds:7.2f} s  {100 * seconds / total:5.1f} %")


if __name__ == "__main__":
    main()
