"""What the machine itself allows right now (not part of the library API).

On a shared VM the cores' speed drifts by tens of per cent over minutes, and one core may
run slower than the other while both are busy (measured on the 2-core development VM:
the same loop took 4.6 s or 7.5 s alone, 4.9 s and 7.0 s side by side). A threaded
benchmark's ratio is then bounded by the machine, not only by the code: :func:`ceiling`
measures that bound beside the benchmark's runs.
"""

from __future__ import annotations

import os
import platform
import subprocess
import sys
from pathlib import Path

#: a pure-Python loop that prints its own wall time (the interpreter's start-up excluded)
_LOOP = (
    "import time\n"
    "t = time.perf_counter()\n"
    "s = 0\n"
    "for i in range({n}):\n"
    "    s += i * i\n"
    "print(time.perf_counter() - t)\n"
)


def _loops(copies: int, n: int) -> list[float]:
    """Wall seconds of ``copies`` processes running the loop at once."""
    procs = [
        subprocess.Popen([sys.executable, "-c", _LOOP.format(n=n)], stdout=subprocess.PIPE)
        for _ in range(copies)
    ]
    return [float(p.communicate()[0]) for p in procs]


def ceiling(cores: int, n: int = 5_000_000) -> float:
    """How many times one core's throughput ``cores`` busy cores give now: a loop's wall
    time alone over its time with ``cores`` copies running at once, summed over the
    copies (work taken as threads finish, like ``engines.threads.over_ranges``, gets
    that much at best; ``cores`` where every core runs at full speed beside the others).
    CPU-bound and cache-resident, so memory-bandwidth contention is not in it. Dirty
    pages are written out first and the loop alone is the faster of two runs: the kernel's
    writeback of a run's results file would slow it and lift the figure above ``cores``.
    ~1.5 s."""
    if cores <= 1:
        return 1.0
    os.sync()
    alone = min(_loops(1, n)[0], _loops(1, n)[0])
    return sum(alone / t for t in _loops(cores, n))


def load() -> str:
    """The 1-minute load average as ``/proc/loadavg`` writes it."""
    return Path("/proc/loadavg").read_text().split()[0]


def header(duration: float, rate: float) -> str:
    """The first line of a swarm benchmark: the machine, the flight and the load before."""
    return (
        f"# {platform.node()}: {os.cpu_count()} CPUs, Python {platform.python_version()}, "
        f"{duration:g} s at {rate:g} Hz, load before {load()}"
    )
