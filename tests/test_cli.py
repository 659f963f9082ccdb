"""The command line, end to end, as a user runs it."""

import subprocess
import sys
from pathlib import Path

import pytest

from formflight.results.output import load_dataset


def ff(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "formflight", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=300,
    )


@pytest.mark.parametrize("cmd", [[], ["paper"]])
def test_help_is_complete(cmd):
    out = ff(*cmd, "--help")
    assert out.returncode == 0
    assert "Usage" in out.stdout
    if cmd == ["paper"]:
        for opt in ("--out", "--gain-set", "--rtol", "--atol", "--duration", "--mode", "--rate"):
            assert opt in out.stdout


def test_help_lists_each_command_with_its_whole_summary():
    """``formflight --help``: every command, its first sentence whole (no "..."), in the
    order of a first use; the summaries are the commands' own, and listing them imports
    no command (numpy would double the time of ``--help``)."""
    import click

    from formflight.cli.main import COMMANDS, main

    out = ff("--help").stdout
    listed = out.split("Commands:")[1]
    assert "..." not in listed
    names = [line.split()[0] for line in listed.splitlines() if line[:3].strip().isalpha()]
    assert names == list(COMMANDS)
    assert names[:6] == ["paper", "init", "check", "run", "report", "animate"]
    for name, (_, _, summary) in COMMANDS.items():
        command = main.get_command(click.Context(main), name)
        assert command is not None and command.get_short_help_str(10_000) == summary
        assert " ".join(summary.split()) in " ".join(listed.split())
    code = "import sys, runpy; sys.argv = ['formflight', '--help']\ntry:\n"
    code += "    runpy.run_module('formflight', run_name='__main__')\nexcept SystemExit:\n"
    code += "    print('numpy' in sys.modules, 'formflight.cli.simulate' in sys.modules)"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.stdout.strip().splitlines()[-1] == "False False", r.stderr


def test_paper_end_to_end_and_overwrite_protection(tmp_path):
    out_dir = tmp_path / "res"
    args = ["paper", "--gain-set", "2", "--duration", "2", "--out", str(out_dir), "--no-progress"]
    run = subprocess.run(  # the imports listed: xarray imported none of dask (0.45 s; its
        # tries at "dask" itself are listed, refused at once)
        [sys.executable, "-X", "importtime", "-m", "formflight", *args],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert run.returncode == 0, run.stderr
    imported = [line.rsplit("|", 1)[-1].strip() for line in run.stderr.splitlines()]
    assert "xarray" in imported and not [m for m in imported if m.startswith("dask.")]
    names = {p.name for p in out_dir.iterdir()}
    for name in (
        "gain-set-2.nc",
        "errors.png",
        "errors.pdf",
        "paths.png",
        "paths.pdf",
        "summary.txt",
    ):
        assert name in names
    assert "paper, gain set 2" in run.stdout and "peak |e|" in run.stdout
    ds = load_dataset(out_dir / "gain-set-2.nc")
    assert ds.sizes["time"] == 41 and ds.attrs["mode"] == "continuous"

    # rerunning over its own earlier results is refused too (they are kept)
    rerun = ff("paper", "--gain-set", "2", "--duration", "2", "--out", str(out_dir))
    assert rerun.returncode == 2 and "results of an earlier run" in rerun.stderr
    # a file the user changed is never overwritten silently
    (out_dir / "summary.txt").write_text("my notes\n")
    again = ff(
        "paper", "--gain-set", "2", "--duration", "2", "--out", str(out_dir), "--no-progress"
    )
    assert again.returncode == 2
    assert "summary.txt" in again.stderr and "--force" in again.stderr
    assert "Traceback" not in again.stderr
    assert (out_dir / "summary.txt").read_text() == "my notes\n"
    forced = ff(
        "paper",
        "--gain-set",
        "2",
        "--duration",
        "2",
        "--out",
        str(out_dir),
        "--no-progress",
        "--force",
    )
    assert forced.returncode == 0


def test_file_not_made_by_formflight_is_protected(tmp_path):
    (tmp_path / "errors.png").write_bytes(b"someone else's figure")
    run = ff("paper", "--gain-set", "1", "--duration", "1", "--out", str(tmp_path), "--no-progress")
    assert run.returncode == 2
    assert (tmp_path / "errors.png").read_bytes() == b"someone else's figure"
    assert not (tmp_path / "gain-set-1.nc").exists()  # refused before any work


@pytest.mark.parametrize(
    ("args", "field"),
    [
        (["--rtol", "-1"], "simulation.rtol"),
        (["--duration", "0"], "simulation.duration"),
        (["--sample-interval", "5", "--duration", "1"], "simulation.sample_interval"),
        (["--mode", "sampled", "--rate", "30"], "simulation.sample_interval"),
    ],
)
def test_bad_options_name_the_field(tmp_path, args, field):
    run = ff("paper", "--gain-set", "1", *args, "--out", str(tmp_path), "--no-progress")
    assert run.returncode == 2
    assert field in run.stderr
    assert "Traceback" not in run.stderr


def test_sampled_mode_from_the_cli(tmp_path):
    """A sampled run without a safety filter or a show imports neither scipy's integrators
    nor its optimisers (0.3 s of a fresh process's imports: the continuous engine's and
    the filters', shows' and checks' that only some runs need), and flies."""
    args = ["paper", "--gain-set", "3", "--mode", "sampled", "--rate", "40", "--duration", "2"]
    run = subprocess.run(
        [sys.executable, "-X", "importtime", "-m", "formflight", *args, "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert run.returncode == 0, run.stderr
    imported = {line.rsplit("|", 1)[-1].strip() for line in run.stderr.splitlines()}
    assert "scipy.linalg" in imported and "xarray" in imported  # the list is the imports'
    assert not {"scipy.integrate", "scipy.optimize"} & imported
    ds = load_dataset(tmp_path / "gain-set-3.nc")
    assert ds.attrs["mode"] == "sampled" and ds.attrs["rate_hz"] == 40.0


@pytest.mark.parametrize(
    "command", [["paper"], ["run", "examples/paper.toml"], ["check", "x.toml"]]
)
def test_a_bad_thread_count_in_the_environment_is_one_line_and_status_2(command, tmp_path):
    """FORMFLIGHT_THREADS that is not a whole number: refused before any work, naming the
    variable and the fix, for every command (no traceback, no figures' child left)."""
    import os

    env = {**os.environ, "FORMFLIGHT_THREADS": "two"}
    root = Path(__file__).resolve().parents[1]
    res = subprocess.run(
        [sys.executable, "-m", "formflight", "-q", *command],
        capture_output=True, text=True, env=env, cwd=root, timeout=120,
    )  # fmt: skip
    assert res.returncode == 2, res.stderr
    assert "FORMFLIGHT_THREADS='two'" in res.stderr and "unset it" in res.stderr
    assert "Traceback" not in res.stderr
