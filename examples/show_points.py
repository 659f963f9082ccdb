"""Writes ``examples/show-sphere.csv``: the points file ``examples/show.toml`` reads.

    python examples/show_points.py [--count 100] [--radius 9]

A Fibonacci sphere: ``--count`` points spread evenly over a sphere of ``--radius`` m
about the origin (point k at height ``z = 1 - (2k + 1) / N`` of the unit sphere, turned
by the golden angle from the one before), deterministic, one ``x,y,z`` line per point.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

OUT = Path(__file__).with_name("show-sphere.csv")


def sphere(count: int, radius: float) -> np.ndarray:
    """(count, 3) m: the Fibonacci sphere of ``count`` points and ``radius`` m."""
    k = np.arange(count)
    z = 1.0 - (2.0 * k + 1.0) / count
    r = np.sqrt(1.0 - z * z)
    turn = np.pi * (3.0 - np.sqrt(5.0)) * k  # the golden angle, rad
    return radius * np.column_stack([r * np.cos(turn), r * np.sin(turn), z])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--count", type=int, default=100)
    ap.add_argument("--radius", type=float, default=9.0)
    a = ap.parse_args()
    pts = sphere(a.count, a.radius)
    lines = ["x,y,z"] + [f"{x:.6f},{y:.6f},{z:.6f}" for x, y, z in pts]
    OUT.write_text("\n".join(lines) + "\n")
    print(f"{OUT}: {a.count} points on a sphere of {a.radius:g} m")


if __name__ == "__main__":
    main()
