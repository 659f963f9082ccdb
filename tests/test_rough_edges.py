"""The rough edges a new user hit (issue 14), each tried as a user tries it."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
from click.testing import CliRunner

from formflight.cli import main
from formflight.cli.exits import NOT_CONVERGED
from formflight.results import output
from formflight.results.metrics import convergence_warning
from tests.malformed import mutated, write_doc

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"
QUICK = ["--duration", "0.5", "--no-progress"]
HEAVY = ("scipy", "xarray", "numba", "dask", "distributed", "matplotlib", "pandas", "pydantic")


def python(code: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=timeout
    )


def invoke(*args: str) -> object:
    return CliRunner().invoke(main, list(args))


# -- 9. a light command line ----------------------------------------------------------------


@pytest.mark.parametrize("module", ["formflight", "formflight.cli.main"])
def test_importing_the_package_or_the_command_line_loads_no_heavy_library(module):
    code = f"import sys, {module}; print(sorted(m for m in {HEAVY!r} if m in sys.modules))"
    r = python(code)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]"


def test_help_of_a_command_loads_no_heavy_library():
    code = (
        "import sys\nfrom click.testing import CliRunner\nfrom formflight.cli.main import main\n"
        "r = CliRunner().invoke(main, ['paper', '--help'])\nassert r.exit_code == 0, r.output\n"
        f"print(sorted(m for m in {HEAVY!r} if m in sys.modules))"
    )
    r = python(code)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]"


def test_the_lazy_public_names_are_the_real_ones():
    import formflight as ff
    from formflight.engines import simulate
    from formflight.scenario.model import paper_scenario

    assert ff.simulate is simulate and ff.paper_scenario is paper_scenario
    assert set(ff.__all__) <= set(dir(ff))
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        ff.nope  # noqa: B018


# -- 2. one output policy -------------------------------------------------------------------


def test_run_never_replaces_the_results_of_paper_without_force(tmp_path):
    out = tmp_path / "results"
    first = invoke("paper", "--gain-set", "1", "--out", str(out), *QUICK)
    assert first.exit_code == 0, first.output
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    again = invoke("run", str(EXAMPLES / "paper.toml"), "--out", str(out), *QUICK)
    assert again.exit_code == 2
    assert f"{out} already holds results of an earlier run" in again.output
    assert "--force" in again.output and "--out" in again.output
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before  # untouched
    # the same command again is refused as well: its own earlier results are kept
    same = invoke("paper", "--gain-set", "1", "--out", str(out), *QUICK)
    assert same.exit_code == 2 and "summary.txt" in same.output
    forced = invoke("run", str(EXAMPLES / "paper.toml"), "--out", str(out), "--force", *QUICK)
    assert forced.exit_code == 0, forced.output
    assert (out / "paper.nc").exists()


def test_every_written_file_is_listed(tmp_path):
    res = invoke("paper", "--gain-set", "1", "--out", str(tmp_path / "o"), *QUICK)
    assert res.exit_code == 0, res.output
    wrote = {line.split("/")[-1] for line in res.output.splitlines() if line.startswith("wrote ")}
    assert wrote == {p.name for p in (tmp_path / "o").iterdir() if not p.name.startswith(".")}
    assert "summary.txt" in wrote


# -- 4. options that do not apply -----------------------------------------------------------


@pytest.mark.parametrize(
    ("args", "flag", "mode"),
    [
        (["--rate", "50"], "--rate", "continuous"),
        (["--gain-tolerance", "0"], "--gain-tolerance", "continuous"),
        (["--mode", "sampled", "--rtol", "1e-6"], "--rtol", "sampled"),
        (["--mode", "sampled", "--method", "RK45"], "--method", "sampled"),
    ],
)
def test_an_option_the_mode_ignores_is_refused(tmp_path, args, flag, mode):
    res = invoke("paper", "--out", str(tmp_path / "o"), *QUICK, *args)
    assert res.exit_code == 2
    assert f"error: {flag}: applies to" in res.output and f"this run is {mode}" in res.output
    assert not (tmp_path / "o").exists()  # refused before any work


def test_an_option_that_applies_is_taken(tmp_path):
    res = invoke("paper", "--gain-set", "1", "--out", str(tmp_path / "o"), *QUICK,
                 "--mode", "sampled", "--rate", "40")  # fmt: skip
    assert res.exit_code == 0, res.output


def test_swarm_and_sweep_refuse_options_without_effect(tmp_path):
    swarm = invoke("swarm", "paper", "--restart-after", "1", "--out", str(tmp_path / "s"))
    assert swarm.exit_code == 2 and "--restart-after" in swarm.output and "--kill" in swarm.output
    sweep = invoke("sweep", str(EXAMPLES / "paper.toml"), "--vary", "gains.kappa=1,2",
                   "--scheduler", "tcp://127.0.0.1:1", "--workers", "4")  # fmt: skip
    assert sweep.exit_code == 2 and "--workers" in sweep.output
    both = invoke("check", str(EXAMPLES / "paper.toml"), "--no-margins", "--all-margins")
    assert both.exit_code == 2 and "--all-margins" in both.output


# -- 5. a run that does not converge --------------------------------------------------------


def _errors(norms: np.ndarray) -> xr.Dataset:
    """A dataset with one drone whose |e| follows ``norms`` (along x)."""
    e = np.zeros((norms.size, 1, 3))
    e[:, 0, 0] = norms
    return xr.Dataset({"e": (("time", "drone", "axis"), e)}, attrs={"scenario_name": "s"})


def test_the_convergence_rule():
    t = np.linspace(0, 10, 201)
    assert convergence_warning(_errors(25 * np.exp(-t))) is None  # converges
    assert convergence_warning(_errors(25 * np.exp(-0.01 * t))) is None  # still converging
    assert convergence_warning(_errors(1.5 + 0 * t)) is None  # a bounded lag, not growing
    assert convergence_warning(_errors(1e-3 * (1 + t))) is None  # grows, within the band
    assert convergence_warning(_errors(1 + 0.5 * t)) is None  # a transient's few-fold growth
    grows = convergence_warning(_errors(1 + t**3))
    assert grows is not None and "did not converge" in grows
    assert convergence_warning(_errors(np.where(t < 9, 1.0, np.nan))) is not None


def test_a_diverging_run_warns_and_exits_4(tmp_path):
    res = invoke("run", str(EXAMPLES / "fragile.toml"), "--out", str(tmp_path / "o"),
                 "--duration", "40", "--no-progress")  # fmt: skip
    assert res.exit_code == NOT_CONVERGED == 4, res.output
    assert "the tracking error did not converge" in res.output
    assert (tmp_path / "o" / "fragile.nc").exists()  # written all the same


# -- 6, 7. check --json, whole messages -----------------------------------------------------


def test_check_json_on_an_invalid_file_prints_the_error_as_json(tmp_path):
    doc = mutated(lambda d: d["drones"].update(count="five"))
    path = write_doc(tmp_path, "bad.toml", doc)
    res = subprocess.run([sys.executable, "-m", "formflight", "check", str(path), "--json"],
                         cwd=ROOT, capture_output=True, text=True, timeout=120)  # fmt: skip
    assert res.returncode == 2
    data = json.loads(res.stdout)
    assert data["status"] == 2 and data["error"]["field"] == "drones.count"
    assert data["error"]["message"] and data["error"]["source"].endswith("bad.toml")
    assert "drones.count" in res.stderr  # the line for a person, as before


def test_the_unreachable_message_is_a_whole_sentence(tmp_path):
    doc = mutated(lambda d: d["graph"].update(edges=d["graph"]["edges"][:4]))
    res = invoke("check", str(write_doc(tmp_path, "cut.toml", doc)))
    line = next(x for x in res.output.splitlines() if x.startswith("error:"))
    assert line.endswith("Add an edge from the leader or from a reachable drone to each of them.")


# -- 3. signals and partial files -----------------------------------------------------------

_STREAM = """
import sys
from formflight.engines import simulate_sampled
from formflight.scenario.model import paper_scenario
sc = paper_scenario(1).with_settings(mode="sampled", duration=100000.0, sample_interval=10.0)
simulate_sampled(sc, stream_to=sys.argv[1])
"""


def _parts(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.name.endswith(".part"))


def test_a_partial_file_left_by_a_killed_writer_is_removed_by_the_next(tmp_path):
    target = tmp_path / "big.nc"
    proc = subprocess.Popen([sys.executable, "-c", _STREAM, str(target)], cwd=ROOT)
    try:
        deadline = time.monotonic() + 240
        while not _parts(tmp_path) and time.monotonic() < deadline:
            time.sleep(0.2)
        (part,) = _parts(tmp_path)
        assert part.name.startswith(f".big.nc{output.PART_TAG}")
        assert f"-{proc.pid}-" in part.name
        proc.send_signal(signal.SIGTERM)  # Python's default: killed, nothing cleans up
        assert proc.wait(60) == -signal.SIGTERM
    finally:
        proc.kill()
    assert _parts(tmp_path) == [part]  # left behind
    # formflight's own stale partial files of this target go; a live writer's and a
    # stranger's stay
    live = tmp_path / f".big.nc{output.PART_TAG}{output._host()}-{os.getpid()}-abc.part"
    stranger = tmp_path / ".big.nc.mine.part"
    live.write_bytes(b"")
    stranger.write_bytes(b"")
    with output.AtomicFile(target) as tmp:
        tmp.write_bytes(b"new")
    assert target.read_bytes() == b"new"
    assert _parts(tmp_path) == sorted([live, stranger])


@pytest.mark.parametrize(("sig", "status"), [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_signal_says_what_was_interrupted_and_kept(tmp_path, sig, status):
    out = tmp_path / "res"
    args = ["paper", "--gain-set", "1", "--mode", "sampled", "--duration", "100000",
            "--sample-interval", "10", "--out", str(out)]  # fmt: skip
    proc = subprocess.Popen(
        [sys.executable, "-m", "formflight", *args],
        cwd=ROOT,
        stderr=subprocess.PIPE,
        text=True,
        # SIGINT as ctrl-c raises it, even where this test's parent ignores it (a
        # background job inherits SIGINT ignored, and Python then leaves it so)
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    try:
        assert proc.stderr is not None
        for line in proc.stderr:
            if line.startswith("simulating"):
                break
        time.sleep(1.0)
        proc.send_signal(sig)
        err = proc.stderr.read()
        assert proc.wait(60) == status, err
    finally:
        proc.kill()
    name = signal.Signals(sig).name
    last = err.strip().splitlines()[-1]
    assert last.startswith(f"formflight paper stopped by {name}; nothing was written: {out}")
    assert last.endswith("(interrupted while simulating paper, gain set 1)")
    assert "Aborted!" not in err and "Traceback" not in err
    assert not out.exists()  # the folder the run created is gone again


# -- 1. compiling, said aloud only when the cache is cold -----------------------------------


def test_a_cold_cache_is_recognised_without_compiling(tmp_path):
    code = (
        "import sys; from formflight.engines.compile import cache_is_cold; "
        "print(cache_is_cold(['continuous']), cache_is_cold(['sampled']), "
        "'numba' in sys.modules)"
    )
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)}
    cold = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=120)  # fmt: skip
    assert cold.returncode == 0, cold.stderr
    assert cold.stdout.split() == ["True", "True", "True"]
    assert not list(tmp_path.rglob("*.nbc"))  # nothing was compiled to find out
    warm = python(code)  # the cache the test session warmed up (tests/conftest.py)
    assert warm.stdout.split()[:2] == ["False", "False"], warm.stderr


def test_kernels_compiled_in_this_process_are_not_compiled_again():
    from formflight.engines.compile import cache_is_cold, warm_up

    said: list[str] = []
    warm_up(("continuous", "sampled"), notice=said.append)  # compiled by tests/conftest.py
    assert said == [] and not cache_is_cold()
