"""The seeded mutation battery of :mod:`tests.fuzz`: no traceback, no hang, bounded memory.

Every mutated scenario file must give exit status 0, 1 or 2 from ``formflight check``
(and from a brief ``formflight run`` on some of the valid ones), within a per-case time
bound that holds on a loaded 2-core machine, in a process whose peak memory stays bounded.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: A case that takes longer is a hang (the slowest here, a 2,001-drone random graph
#: with per-drone random plants, takes some 10 s on a quiet core).
CASE_S = 60.0
#: The whole process, numba and all: a blow-up of one case shows here.
PEAK_MIB = 1500


@pytest.mark.parametrize("seed", [0, 1])
def test_mutation_battery(tmp_path, seed):
    env = {**os.environ, "MPLBACKEND": "Agg"}
    proc = subprocess.run(
        [sys.executable, "-m", "tests.fuzz", "--seed", str(seed), "--cases", "150",
         "--dir", str(tmp_path)],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=1200,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    lines = [json.loads(x) for x in proc.stdout.splitlines()]
    peak = lines.pop()["peak_rss_mib"]
    assert len(lines) == 150
    problems = [
        f"{r['id']}: check {r['check']} run {r.get('run')}\n"
        f"{r['traceback'] or r.get('run_traceback')}"
        for r in lines
        if r["traceback"] or r.get("run_traceback") or r["check"] not in (0, 1, 2)
        or r.get("run", 0) not in (0, 1, 2)
    ]  # fmt: skip
    assert not problems, "\n".join(problems)  # the cases' files are kept in tmp_path
    slow = [(r["id"], round(r["seconds"], 1)) for r in lines if r["seconds"] > CASE_S]
    assert not slow, slow
    assert peak < PEAK_MIB, peak
    # the battery exercises all three outcomes, and some runs
    assert {r["check"] for r in lines} == {0, 1, 2}
    assert any("run" in r for r in lines)
