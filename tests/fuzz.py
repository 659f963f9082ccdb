"""A seeded mutation battery over scenario files, run through the command line in process.

``python -m tests.fuzz --seed S --cases N --dir DIR`` writes N mutated copies of the
example scenarios (text mutations: bytes, numbers, nesting, long strings, truncation;
structural ones: a value replaced, a key dropped or added, YAML aliases) and runs
``formflight check`` on each (and ``formflight run`` for a brief flight on some), printing
one JSON line per case: its id, exit status, whether a traceback escaped, and seconds.
The last line holds the peak resident memory of the process. ``tests/test_fuzz.py``
asserts on them; a failing case is rerun with the same seed and looked at in DIR.
"""

from __future__ import annotations

import argparse
import copy
import json
import random
import re
import resource
import sys
import time
import tomllib
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

import tomli_w
import yaml

ROOT = Path(__file__).resolve().parents[1]
SEEDS = sorted((ROOT / "examples").glob("*.toml")) + sorted((ROOT / "examples").glob("*.yaml"))

#: Numbers that break naive code: beyond float range, beyond int parsing, tiny, negative,
#: non-finite, at and beyond the limits.
NASTY_NUMBERS = [
    "1" + "0" * 400,
    "9" * 4400,
    "-1",
    "0",
    "-0.0",
    "1e-300",
    "1e300",
    "1e400",
    "-1e400",
    "nan",
    "inf",
    "2000",
    "2001",
    "1e12",
    "1000000000001",
    "0x10",
    "1_000",
    "3.5",
    "-7",
]
NASTY_VALUES: list[Any] = [
    -1,
    0,
    1e-300,
    1e300,
    10**30,
    -(10**20),
    True,
    "x",
    "x" * 300,
    "y" * 200_000,
    [],
    {},
    [[]],
    [0] * 5000,
    [[1.0] * 3] * 3000,
    {"a": {"b": {"c": 1}}},
    {"distribution": "uniform", "low": -1, "high": 1, "seed": -5},
    {"kind": "random", "p": 1.0, "seed": 2},
    {"kind": "knn", "k": 100000},
    {"shape": "grid", "jitter": 1e11, "seed": 1},
]


def _nested(depth: int) -> str:
    return "[" * depth + "1" + "]" * depth


def _text_mutations(rng: random.Random, text: str, fmt: str) -> tuple[str, str]:
    """(kind, mutated text) for one text-level mutation of ``text``."""
    kind = rng.choice(["bytes", "number", "nest", "string", "truncate", "lines", "biglist"])
    if kind == "bytes":
        chars = list(text)
        for _ in range(rng.randint(1, 8)):
            chars[rng.randrange(len(chars))] = rng.choice("[]{}\"',=:#-.\n\t0123456789&*!|>e")
        return kind, "".join(chars)
    if kind == "number":
        spans = [m.span() for m in re.finditer(r"(?<![\w.])-?\d[\d.eE+-]*", text)]
        out = text
        for a, b in sorted(rng.sample(spans, min(len(spans), rng.randint(1, 3))), reverse=True):
            out = out[:a] + rng.choice(NASTY_NUMBERS) + out[b:]
        return kind, out
    if kind == "nest":
        spans = [m.span() for m in re.finditer(r"(?<![\w.])-?\d[\d.eE+-]*", text)]
        a, b = rng.choice(spans)
        return kind, text[:a] + _nested(rng.choice([31, 33, 60, 600, 20_000])) + text[b:]
    if kind == "string":
        spans = [m.span() for m in re.finditer(r'"[^"\n]*"', text)]
        if not spans:
            return kind, text + "\nname = " + '"' + "n" * 300_000 + '"\n'
        a, b = rng.choice(spans)
        return kind, text[:a] + '"' + "s" * rng.choice([199, 201, 10_000, 400_000]) + '"' + text[b:]
    if kind == "truncate":
        return kind, text[: rng.randrange(len(text))]
    if kind == "lines":
        lines = text.split("\n")
        i = rng.randrange(len(lines))
        if rng.random() < 0.5:
            del lines[i]
        else:
            lines.insert(rng.randrange(len(lines)), lines[i])
        return kind, "\n".join(lines)
    # biglist: a long list where a number was
    spans = [m.span() for m in re.finditer(r"(?<![\w.])-?\d[\d.eE+-]*", text)]
    a, b = rng.choice(spans)
    n = rng.choice([3000, 100_000, 400_000])
    return kind, text[:a] + "[" + ", ".join(["1"] * n) + "]" + text[b:]


def _paths(doc: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    out = [prefix] if prefix else []
    if isinstance(doc, dict):
        for k, v in doc.items():
            out += _paths(v, (*prefix, k))
    elif isinstance(doc, list):
        for i, v in enumerate(doc[:4]):
            out += _paths(v, (*prefix, i))
    return out


def _at(doc: Any, path: tuple[Any, ...]) -> tuple[Any, Any]:
    for k in path[:-1]:
        doc = doc[k]
    return doc, path[-1]


def _structural(rng: random.Random, doc: dict[str, Any]) -> tuple[str, dict[str, Any]]:
    doc = copy.deepcopy(doc)
    paths = _paths(doc)
    path = rng.choice(paths)
    parent, key = _at(doc, path)
    kind = rng.choice(["value", "drop", "add", "wrap", "count"])
    if kind == "value":
        parent[key] = copy.deepcopy(rng.choice(NASTY_VALUES))
    elif kind == "drop":
        del parent[key]
    elif kind == "add":
        target = parent if isinstance(parent, dict) else doc
        target[rng.choice(["extra", "seed", "k", "nodes", "S0", "jitter"])] = rng.choice(
            NASTY_VALUES
        )
    elif kind == "wrap":
        parent[key] = rng.choice([[parent[key]], {"value": parent[key]}])
    else:
        doc["drones"]["count"] = rng.choice([0, 1, 2, 50, 1999, 2000, 2001, 10**6])
    return kind, doc


def _yaml_with_aliases(rng: random.Random, doc: dict[str, Any]) -> str:
    text = yaml.safe_dump(doc)
    levels, fan = rng.choice([(3, 4), (5, 9), (7, 9), (9, 3), (20, 2)])
    lines = [f"x0: &x0 [{', '.join(['1'] * fan)}]"]
    for k in range(1, levels + 1):
        lines.append(f"x{k}: &x{k} [{', '.join([f'*x{k - 1}'] * fan)}]")
    key = rng.choice(["description", "name", "extra"])
    lines.append(f"{key}: *x{levels}")
    return text + "\n".join(lines) + "\n"


def cases(seed: int, count: int) -> list[tuple[str, str, str]]:
    """``count`` cases ``(id, suffix, text)``, the same for the same ``seed``."""
    rng = random.Random(seed)
    texts = {p: p.read_text() for p in SEEDS}
    docs = {
        p: tomllib.loads(t) if p.suffix == ".toml" else yaml.safe_load(t) for p, t in texts.items()
    }
    out = []
    for k in range(count):
        src = rng.choice(SEEDS)
        fmt = "toml" if src.suffix == ".toml" else "yaml"
        r = rng.random()
        if r < 0.5:
            kind, text = _text_mutations(rng, texts[src], fmt)
            suffix = src.suffix
        elif r < 0.9:
            kind, doc = _structural(rng, docs[src])
            suffix = rng.choice([".toml", ".yaml"])
            try:
                text = tomli_w.dumps(doc) if suffix == ".toml" else yaml.safe_dump(doc)
            except (TypeError, ValueError):
                text, suffix = yaml.safe_dump(doc), ".yaml"
        else:
            kind, text, suffix = "aliases", _yaml_with_aliases(rng, docs[src]), ".yaml"
        out.append((f"{k:04d}-{src.stem}-{kind}", suffix, text))
    return out


def run_case(
    invoke: Callable[[list[str]], Any], path: Path, args: list[str]
) -> tuple[int, str | None]:
    """(exit status, traceback text or None) of ``formflight ARGS`` in process."""
    r = invoke(args)
    if r.exception is not None and not isinstance(r.exception, SystemExit):
        tb = "".join(traceback.format_exception(r.exception))
        return -1, tb[-3000:]
    return r.exit_code, None


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--cases", type=int, default=200)
    ap.add_argument("--dir", type=Path, required=True)
    ap.add_argument("--run-every", type=int, default=8, help="also `run` every k-th valid case")
    a = ap.parse_args(argv)

    from click.testing import CliRunner

    from formflight.blas import single_threaded
    from formflight.cli import main as cli

    runner = CliRunner()
    a.dir.mkdir(parents=True, exist_ok=True)
    valid = 0
    with single_threaded():
        for cid, suffix, text in cases(a.seed, a.cases):
            path = a.dir / f"{cid}{suffix}"
            path.write_text(text)
            t0 = time.perf_counter()
            code, tb = run_case(lambda args: runner.invoke(cli, args), path, ["check", str(path)])
            rec: dict[str, Any] = {"id": cid, "check": code, "seconds": 0.0, "traceback": tb}
            if code in (0, 1):
                valid += 1
                if valid % a.run_every == 1:  # the first valid case, then every k-th
                    out = a.dir / f"{cid}.out"
                    args = [
                        "run",
                        str(path),
                        "--duration",
                        "0.5",
                        "--no-progress",
                        "--out",
                        str(out),
                    ]
                    rec["run"], rec["run_traceback"] = run_case(
                        lambda args: runner.invoke(cli, args), path, args
                    )
            rec["seconds"] = time.perf_counter() - t0
            print(json.dumps(rec), flush=True)
            path.unlink()  # keep the failures' files only (rewritten below)
            if tb is not None or rec.get("run_traceback"):
                path.write_text(text)
    print(json.dumps({"peak_rss_mib": peak_rss_kib() / 1024}), flush=True)


def peak_rss_kib() -> float:
    """This process's own peak resident size, KiB: Linux's ``VmHWM`` of its address space.
    ``ru_maxrss`` is not that: exec keeps the high-water mark of the address space it
    replaces, so a process forked from a large one (pytest after hundreds of tests)
    reports its parent's size."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return float(line.split()[1])
    except OSError:
        pass
    return float(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)


if __name__ == "__main__":
    sys.exit(main())
