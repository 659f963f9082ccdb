"""Hostile scenario files: each is refused with one line and exit 2, quickly, before work.

The cases an attack run found (numbers beyond float range, deep nesting, negative seeds,
YAML alias bombs, files of megabytes, huge leader matrices, values that pass validation
but cannot run, error lines that echo their input) and the limits that answer them.
"""

import math
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest
import yaml
from click.testing import CliRunner

from formflight.cli import main
from formflight.errors import MAX_MESSAGE, ScenarioError, quoted, shorten
from formflight.scenario import load_spec, paper_scenario, parse_text
from formflight.scenario.bounds import MAX_RESULT_BYTES, STORED_PER_DRONE, result_bytes
from formflight.scenario.read import MAX_DEPTH, MAX_FILE_BYTES, MAX_VALUES
from formflight.scenario.schema import MAX_Q
from formflight.scenario.settings import MAX_TICKS
from tests.malformed import write_doc

ROOT = Path(__file__).resolve().parents[1]
PAPER_TEXT = (ROOT / "examples" / "paper.toml").read_text()
PAPER = tomllib.loads(PAPER_TEXT)
#: Generous for a loaded 2-core machine: each of these is refused in well under a second.
QUICK_S = 10.0


def _cli(*args: str) -> tuple[int, str, float]:
    """``formflight ARGS`` in process: (exit status, output, seconds); fails on a traceback."""
    t0 = time.perf_counter()
    r = CliRunner().invoke(main, list(args))
    dt = time.perf_counter() - t0
    if r.exception is not None and not isinstance(r.exception, SystemExit):
        raise AssertionError(f"traceback for {args}: {r.exception!r}") from r.exception
    return r.exit_code, r.output, dt


def _refused(path: Path, field: str | tuple[str, ...], *more: str) -> str:
    """Check ``path``: exit 2, one line naming ``field`` (or one of several), quickly."""
    code, out, dt = _cli("check", str(path), *more)
    assert code == 2, out
    lines = [ln for ln in out.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1 and len(out.strip().splitlines()) == 1, out[:2000]
    fields = (field,) if isinstance(field, str) else field
    assert any(f"{path}: {f}" in lines[0] for f in fields), lines[0][:500]
    assert dt < QUICK_S, f"{path.name}: {dt:.1f} s"
    return lines[0]


def _paper(tmp_path: Path, name: str, change=None) -> Path:
    doc = tomllib.loads(PAPER_TEXT)
    if change is not None:
        change(doc)
    return write_doc(tmp_path, name, doc)


# -- numbers, nesting, seeds --------------------------------------------------------------


@pytest.mark.parametrize("suffix", [".toml", ".yaml"])
def test_integer_beyond_float_range(tmp_path, suffix):
    big = "1" + "0" * 400
    path = tmp_path / f"big{suffix}"
    if suffix == ".toml":
        path.write_text(PAPER_TEXT.replace("mu_alpha = 0.1", f"mu_alpha = {big}"))
    else:
        path.write_text(yaml.safe_dump(PAPER).replace("mu_alpha: 0.1", f"mu_alpha: {big}"))
    line = _refused(path, "gains.mu_alpha")
    assert "401 digits" in line and "too large" in line


@pytest.mark.parametrize("suffix", [".toml", ".yaml"])
def test_integer_beyond_pythons_conversion_limit(tmp_path, suffix):
    path = tmp_path / f"huge{suffix}"
    sep = " = " if suffix == ".toml" else ": "
    path.write_text(f"x{sep}1{'0' * 5000}\n")
    assert "too long to read" in _refused(path, "file")


@pytest.mark.parametrize("depth", [40, 450, 5000])
@pytest.mark.parametrize("suffix", [".toml", ".yaml"])
def test_deep_nesting(tmp_path, suffix, depth):
    path = tmp_path / f"deep{suffix}"
    sep = " = " if suffix == ".toml" else ": "
    path.write_text(PAPER_TEXT.split("[simulation]")[0] if suffix == ".toml" else "")
    with path.open("a") as fh:
        fh.write(f"extra{sep}{'[' * depth}1{']' * depth}\n")
    # formflight refuses it ("file", or naming the path "extra[0][0]..."), or the parser
    # does first (libyaml 0.2.5 of PyYAML 6.0.5 stops at 1000 levels: "YAML syntax")
    line = _refused(path, ("file", "extra[0]", "YAML syntax"))
    assert "nested more than" in line or "nesting depth" in line


def test_nesting_at_the_limit_is_a_schema_error_not_a_depth_error(tmp_path):
    path = tmp_path / "ok.yaml"
    d = MAX_DEPTH - 2
    path.write_text(yaml.safe_dump(PAPER) + f"extra: {'[' * d}1{']' * d}\n")
    assert "unknown key 'extra'" in _refused(path, "extra")


@pytest.mark.parametrize(
    "where",
    [
        ("drones", "dE", {"distribution": "uniform", "low": -0.5, "high": 0.5, "seed": -1}),
        ("graph", "generator", {"kind": "random", "p": 0.3, "seed": -3}),
        ("drones", "p_init", {"shape": "grid", "jitter": 1.0, "seed": -7}),
    ],
    ids=["dE", "random graph", "jitter"],
)
def test_negative_seeds(tmp_path, where):
    table, key, value = where

    def change(doc):
        doc[table][key] = value
        if table == "graph":
            doc["graph"].pop("edges")
            doc["graph"]["leader_to"] = [1]

    line = _refused(_paper(tmp_path, "seed.toml", change), f"{table}.{key}.seed")
    assert ">= 0" in line


# -- YAML aliases, file sizes -------------------------------------------------------------


def _alias_bomb(levels: int, fan: int = 9) -> str:
    lines = [f"a0: &a0 [{', '.join(['1'] * fan)}]"]
    for k in range(1, levels + 1):
        lines.append(f"a{k}: &a{k} [{', '.join([f'*a{k - 1}'] * fan)}]")
    lines.append(f"name: *a{levels}")
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize("levels", [7, 12])
def test_yaml_alias_bomb(tmp_path, levels):
    path = tmp_path / "bomb.yaml"
    path.write_text(_alias_bomb(levels))
    assert path.stat().st_size < 1000
    assert f"more than {MAX_VALUES:,} values" in _refused(path, "file")


def test_yaml_aliases_within_budget_are_read(tmp_path):
    doc = parse_text("m: &m [1, 2, 3]\nrows: [*m, *m, *m]\n", "yaml")
    assert doc["rows"] == [[1, 2, 3]] * 3


def test_yaml_alias_cycle(tmp_path):
    path = tmp_path / "cycle.yaml"
    path.write_text("a: &a [1, *a]\n")
    assert "cycle" in _refused(path, "file")


def test_file_size_checked_before_reading(tmp_path):
    path = tmp_path / "huge.yaml"
    with path.open("wb") as fh:  # 1 GB, sparse: refused from its size, never read
        fh.truncate(1 << 30)
    line = _refused(path, "file")
    assert "1,073,741,824 bytes" in line and f"{MAX_FILE_BYTES:,}" in line


def test_big_yaml_refused(tmp_path):
    path = tmp_path / "big.yaml"
    path.write_text("x: [" + ", ".join(["0.5"] * 500_000) + "]\n")  # 2.5 MB
    _refused(path, "file")


def test_an_endless_device_is_not_read(tmp_path):
    """A link to /dev/zero (size 0, never ends) is refused as not a regular file before
    it is opened; a regular file is read at most ``MAX_FILE_BYTES + 1`` bytes."""
    link = tmp_path / "zero.toml"
    link.symlink_to("/dev/zero")
    assert "not a regular file" in _refused(link, "file")


def test_file_at_the_size_limit_is_read_in_bounded_time(tmp_path):
    path = tmp_path / "long.yaml"
    filler = "# " + "x" * 97 + "\n"
    body = yaml.safe_dump(PAPER)
    path.write_text(body + filler * ((MAX_FILE_BYTES - len(body)) // len(filler)))
    assert path.stat().st_size <= MAX_FILE_BYTES
    code, out, dt = _cli("check", str(path))
    assert code == 0, out
    assert dt < 3 * QUICK_S


# -- leader size, run budgets, names ------------------------------------------------------


def test_explicit_leader_limited(tmp_path):
    q = 200
    rng = np.random.default_rng(0)

    def change(doc):
        del doc["leader"]["polynomial"], doc["leader"]["sinusoids"]
        doc["leader"]["S0"] = rng.standard_normal((q, q)).round(3).tolist()
        doc["leader"]["W0"] = np.zeros((3, q)).tolist()
        doc["leader"]["r0"] = np.ones(q).tolist()

    line = _refused(_paper(tmp_path, "s0.toml", change), "leader.S0")
    assert f"at most q = {MAX_Q}" in line


def _rotations(q: int, modes: int) -> np.ndarray:
    """(q, q): ``modes`` distinct rotations 0.1, 0.2, ... rad/s, then a nilpotent chain."""
    S0 = np.zeros((q, q))
    for k in range(modes):
        S0[2 * k, 2 * k + 1], S0[2 * k + 1, 2 * k] = 0.1 * (k + 1), -0.1 * (k + 1)
    for k in range(2 * modes, q - 1):
        S0[k, k + 1] = 1.0
    return S0


def _explicit(S0: np.ndarray):
    q = S0.shape[0]

    def change(doc):
        del doc["leader"]["polynomial"], doc["leader"]["sinusoids"]
        doc["leader"].update(S0=S0.tolist(), W0=np.eye(3, q).tolist(), r0=np.ones(q).tolist())

    return change


def test_explicit_leader_at_the_limit_is_checked_in_bounded_time(tmp_path):
    # q = 48 states: 24 copies of one rotation (phi = 2), and 12 distinct ones (phi = 24)
    R = np.array([[0.0, 0.3], [-0.3, 0.0]])
    for S0, phi in ((np.kron(np.eye(MAX_Q // 2), R), 2), (_rotations(24, 12), 24)):
        code, out, dt = _cli("check", str(_paper(tmp_path, "q.toml", _explicit(S0))))
        assert code in (0, 1) and f"phi = {phi}, q = {S0.shape[0]}" in out, out
        assert dt < 3 * QUICK_S


@pytest.mark.parametrize("q, modes", [(48, 24), (30, 2), (28, 14)])
def test_explicit_leader_whose_minimal_polynomial_is_out_of_reach(tmp_path, q, modes):
    # the Krylov construction would stop at degree 31 / 26 / 26: alpha_0 silently wrong
    path = _paper(tmp_path, "q.toml", _explicit(_rotations(q, modes)))
    assert "cannot be computed accurately" in _refused(path, "leader.S0")


@pytest.mark.parametrize("q, modes", [(24, 12), (20, 4), (13, 0), (16, 2)])
def test_explicit_leaders_within_reach_keep_their_degree(tmp_path, q, modes):
    code, out, _ = _cli("check", str(_paper(tmp_path, "q.toml", _explicit(_rotations(q, modes)))))
    assert code in (0, 1) and f"phi = {q}, q = {q}" in out, out


@pytest.mark.parametrize(
    "key, value, field",
    [
        ("sample_interval", 1e-12, "simulation.sample_interval"),
        ("duration", 1e300, "simulation.duration"),
    ],
)
def test_runs_that_would_not_fit_are_refused(tmp_path, key, value, field):
    path = _paper(tmp_path, "p.toml", lambda d: d["simulation"].__setitem__(key, value))
    _refused(path, field)
    code, out, _ = _cli("run", str(path), "--out", str(tmp_path / "out"))
    assert code == 2 and f"{field}: " in out
    assert not (tmp_path / "out").exists()


def test_command_line_override_is_bounded_too(tmp_path):
    code, out, dt = _cli(
        "run", str(ROOT / "examples/paper.toml"), "--sample-interval", "1e-12", "--out",
        str(tmp_path / "o"),
    )  # fmt: skip
    assert code == 2 and "simulation.sample_interval: " in out and "GiB" in out
    assert dt < QUICK_S and not (tmp_path / "o").exists()


def test_slow_controller_rate_refused(tmp_path):
    def change(doc):
        doc["simulation"].update(mode="sampled", rate_hz=1e-300)

    assert "less than one controller tick" in _refused(_paper(tmp_path, "r.toml", change),
                                                       "simulation.rate_hz")  # fmt: skip


def test_too_many_ticks_refused(tmp_path):
    def change(doc):
        doc["simulation"].update(mode="sampled", rate_hz=1e6, duration=1e3, sample_interval=1.0)

    assert f"{MAX_TICKS:,}" in _refused(_paper(tmp_path, "t.toml", change), "simulation.rate_hz")


def test_long_name_refused(tmp_path):
    path = _paper(tmp_path, "n.toml", lambda d: d.__setitem__("name", "x" * 300_000))
    line = _refused(path, "name")
    assert "300000 characters" in line and len(line) < 1000
    with pytest.raises(ScenarioError, match="name"):
        paper_scenario(1).__class__(**{**paper_scenario(1).__dict__, "name": "y" * 201})


def test_result_size_estimate_matches_the_dataset():
    from formflight.engines import simulate

    sc = paper_scenario(1).with_settings(duration=1.0)
    ds = simulate(sc, progress=False)
    # the samples (the run's structure, edge_source, formation_offset, ..., is not counted)
    per_drone = [v for v in ds.data_vars.values() if {"time", "drone"} <= set(v.dims)]
    stored = sum(int(np.prod(v.shape)) for v in per_drone) + ds["p0"].size
    assert stored * 8 == result_bytes(sc.simulation, sc.n_drones, sc.phi)  # the data exactly
    assert STORED_PER_DRONE == sum(v.sizes.get("axis", 0) for v in per_drone)
    inner = simulate(sc.with_settings(save_internal=True), progress=False)
    extra = inner["zeta"].size + inner["z"].size
    settings = sc.with_settings(save_internal=True).simulation
    assert (stored + extra) * 8 == result_bytes(settings, sc.n_drones, sc.phi)
    assert result_bytes(sc.simulation, 2000, 45) < MAX_RESULT_BYTES  # the paper's horizon


# -- error lines are bounded --------------------------------------------------------------


def test_error_lines_do_not_echo_their_input(tmp_path):
    key = "k" * 900_000
    path = tmp_path / "key.toml"
    path.write_text(PAPER_TEXT.replace("[simulation]", f"{key} = 1\n\n[simulation]"))
    line = _refused(path, "k" * 200 + "...")
    assert len(line) < 2 * MAX_MESSAGE


def test_long_string_values_are_quoted_in_part(tmp_path):
    path = _paper(tmp_path, "s.toml", lambda d: d["simulation"].__setitem__("method", "R" * 10**5))
    line = _refused(path, "simulation.method")
    assert "more characters" in line and len(line) < 1000


def test_shorten_and_quoted():
    assert shorten("abc", 5) == "abc"
    assert shorten("a" * 10, 4) == "aaaa... (6 more characters)"
    assert quoted(10**400) == "an integer of about 401 digits"
    assert quoted(10**5000).endswith("5001 digits")  # beyond Python's str() limit
    assert quoted(2.5) == "2.5" and quoted(True) == "True"
    assert math.isinf(float(quoted(math.inf)))


def test_load_spec_error_carries_the_shortened_source(tmp_path):
    path = tmp_path / ("d" * 150) / ("f" * 150 + ".toml")
    path.parent.mkdir()
    path.write_text("[simulation\n")
    with pytest.raises(ScenarioError) as info:
        load_spec(path)
    assert len(str(info.value)) < 1000 and "more characters" in str(info.value)


# -- what the file is, what a name may hold, graphs, result files -----------------------------


def test_only_regular_files_are_read(tmp_path):
    """A FIFO (which would block the reading forever) and a folder are refused, one line,
    exit 2, before anything opens them: by ``check`` and ``run`` (scenario or result),
    ``report`` and ``animate``."""
    import os

    for name in ("pipe.toml", "pipe.nc"):
        fifo = tmp_path / name
        os.mkfifo(fifo)
        _refused(fifo, "file")
        code, out, dt = _cli("run", str(fifo), "--out", str(tmp_path / "o"))
        assert code == 2 and "not a regular file" in out and dt < QUICK_S, out
    for command, out_name in (("report", "r.html"), ("animate", "a.gif")):
        code, out, dt = _cli(command, str(tmp_path / "pipe.nc"), "--out", str(tmp_path / out_name))
        assert code == 2 and "not a regular file" in out and dt < QUICK_S, out
    from formflight.scenario import load_spec

    folder = tmp_path / "folder.toml"
    folder.mkdir()
    with pytest.raises(ScenarioError, match="folder"):
        load_spec(folder)


@pytest.mark.parametrize(
    "name", ["paper\x00x", "\x1b]0;title\x07", "a\rforged line", "bell\x07", "c1\x9b"]
)
def test_names_with_control_characters_are_refused(tmp_path, name):
    """A NUL (which the result file cannot store) or a terminal control sequence in the
    run's or the leader's name: one line naming the field, the character escaped."""

    def run_name(doc):
        doc["name"] = name

    def leader_name(doc):
        doc["leader"]["name"] = name

    for field, change in (("name", run_name), ("leader.name", leader_name)):
        line = _refused(_paper(tmp_path, "bad.toml", change), field)
        assert "control character U+" in line
        assert all(ch.isprintable() for ch in line), repr(line)


@pytest.mark.parametrize(
    ("generator", "field"),
    [({"kind": "random", "p": 1.0, "seed": 1}, "graph.generator.p"),
     ({"kind": "knn", "k": 9999}, "graph.generator.k")],
)  # fmt: skip
def test_a_graph_is_bounded_before_its_edges_are_made(tmp_path, generator, field):
    """10,000 drones and a generator that would make 1e8 edges (a 3 KB file): refused from
    its parameters in bounded time, naming the parameter, before any edge is made."""
    import tracemalloc

    from formflight.scenario.schema import MAX_EDGES

    def change(doc):
        eye, zero = np.eye(3).tolist(), np.zeros((3, 3)).tolist()
        doc["drones"] = {
            "E_nom": (-np.eye(3)).tolist(), "Gamma_nom": eye, "dE": zero, "dGamma": zero,
            "count": 10_000, "p_init": [0.0, 0.0, 0.0], "v_init": [0.0, 0.0, 0.0],
        }  # fmt: skip
        doc["graph"] = {"generator": generator, "leader_to": [1]}
        doc["formation"] = {"shape": "grid", "spacing": 2.0}

    path = _paper(tmp_path, "dense.toml", change)
    tracemalloc.start()
    line = _refused(path, field)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert f"{MAX_EDGES:,}" in line
    assert peak < 500e6, peak  # far from the 1e8 edges' gigabytes


def _result(tmp_path: Path) -> Path:
    """A real result file of a short paper run."""
    code, out, _ = _cli(
        "run", str(ROOT / "examples" / "paper.toml"), "--duration", "1", "--out",
        str(tmp_path / "r"), "--no-progress",
    )  # fmt: skip
    assert code == 0, out
    (nc,) = (tmp_path / "r").glob("*.nc")
    return nc


def _restored(nc: Path, dest: Path, scenario: str) -> Path:
    """``nc`` with its stored scenario replaced by ``scenario`` (JSON text)."""
    import shutil

    import h5netcdf

    shutil.copy(nc, dest)
    with h5netcdf.File(dest, "a") as f:
        f.attrs["scenario"] = scenario
    return dest


def test_a_result_file_is_held_to_the_scenario_limits(tmp_path):
    """The stored scenario of a ``.nc`` given to ``check``: nested JSON (which would raise
    RecursionError) and a leader beyond ``MAX_Q`` are refused with one line; a damaged
    file too."""
    import json

    nc = _result(tmp_path)
    import h5netcdf

    with h5netcdf.File(nc, "r") as f:
        text = f.attrs["scenario"]
    doc = json.loads(text)
    deep = text[:-1] + ', "deep": ' + "[" * 100_000 + "]" * 100_000 + "}"  # valid JSON
    line = _refused(_restored(nc, tmp_path / "deep.nc", deep), "scenario")
    assert "nested" in line
    code, out, _ = _cli("report", str(tmp_path / "deep.nc"), "--out", str(tmp_path / "r.html"))
    assert code == 2 and "nested" in out and len(out.strip().splitlines()) == 1, out
    big = {**doc, "leader": {**doc["leader"], "S0": [[0.0] * 100] * 100}}
    _refused(_restored(nc, tmp_path / "big.nc", json.dumps(big)), "leader.S0")
    damaged = tmp_path / "damaged.nc"
    data = bytearray(nc.read_bytes())
    data[len(data) // 3 : len(data) // 3 + 4096] = b"\xff" * 4096
    damaged.write_bytes(bytes(data))
    code, out, _ = _cli("check", str(damaged))
    assert code == 2 and out.startswith("error:") and len(out.strip().splitlines()) == 1, out


@pytest.mark.parametrize(
    ("dwell", "duration", "words"),
    [(1e-9, 20.0, "shorter than one controller period"), (0.01, 20_000.0, "switches; at most")],
)
def test_random_switching_is_bounded_before_its_sequence_is_made(tmp_path, dwell, duration, words):
    """A random ``[network.switching]`` faster than the controller ticks, or with more
    switches than ``MAX_SWITCHES``, is refused naming ``dwell`` (it was "out of memory")."""

    def change(doc):
        doc["simulation"].update(mode="sampled", duration=duration)
        doc["network"] = {
            "loss": 0.1,
            "switching": {
                "kind": "random", "dwell": dwell,
                "graphs": [[[0, 1], [1, 2], [1, 3], [2, 4], [3, 5]],
                           [[0, 1], [1, 2], [2, 3], [3, 4], [4, 5]]],
            },
        }  # fmt: skip

    line = _refused(_paper(tmp_path, "switch.toml", change), "network.switching.dwell")
    assert words in line
    code, out, dt = _cli("run", str(tmp_path / "switch.toml"), "--out", str(tmp_path / "o"))
    assert code == 2 and "network.switching.dwell" in out and dt < QUICK_S, out


@pytest.mark.parametrize(("key", "value"), [("rtol", 1e-300), ("atol", 1e-300)])
def test_tolerances_float64_cannot_meet_are_refused(tmp_path, key, value):
    """``rtol = 1e-300`` (and atol) passed ``check`` and then failed in ``run`` with an
    IndexError; now both refuse it naming the key and its floor."""
    path = _paper(tmp_path, "tol.toml", lambda d: d["simulation"].__setitem__(key, value))
    line = _refused(path, f"simulation.{key}")
    assert "must be >=" in line
    code, out, _ = _cli("run", str(path), "--out", str(tmp_path / "o"))
    assert code == 2 and f"simulation.{key}" in out, out


def test_an_integrator_that_fails_at_once_is_a_named_error():
    """A solver failing before its first output time (no sample at all) is a
    SimulationError at t = 0, not an IndexError."""
    from unittest import mock

    import scipy.integrate

    from formflight.engines import simulate
    from formflight.errors import SimulationError

    class Failed:
        status, message, t, y = -1, "Required step size is less than spacing", np.zeros(0), None

    sc = paper_scenario(1).with_settings(duration=1.0)
    with mock.patch.object(scipy.integrate, "solve_ivp", return_value=Failed()):
        with pytest.raises(SimulationError, match="integrator failed") as info:
            simulate(sc)
    assert "t = 0" in str(info.value) or info.value.time == 0.0


def test_error_lines_escape_control_characters_of_paths(tmp_path):
    """A file name with an escape sequence and a carriage return reaches the terminal
    escaped (``\\x1b``, ``\\r``), in the process's real stderr."""
    import subprocess
    import sys

    name = "x\x1b]0;title\x07y\rforged.toml"
    run = subprocess.run(
        [sys.executable, "-m", "formflight", "check", str(tmp_path / name)],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert run.returncode == 2
    assert "\x1b" not in run.stderr and "\r" not in run.stderr and "\x07" not in run.stderr
    assert "x\\x1b]0;title\\x07y\\rforged.toml" in run.stderr
