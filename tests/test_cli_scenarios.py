"""``formflight run``, ``check`` and ``init`` on scenario files, as a user runs them."""

import json
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
from click.testing import CliRunner

from formflight.cli import main
from formflight.scenario.starter import STARTER_TOML, starter
from tests.malformed import BATTERY, PAPER, mutated, write_doc

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"
#: the example scenario files (examples/ also holds scripts that use them)
SCENARIOS = sorted(p for p in EXAMPLES.iterdir() if p.suffix in (".toml", ".yaml", ".yml"))
ENV = dict(os.environ)


def cli(*args: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    """``python -m formflight ARGS`` in a fresh interpreter, from the repository root."""
    return subprocess.run(
        [sys.executable, "-m", "formflight", *args],
        cwd=ROOT,
        env=ENV,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


# -- run ----------------------------------------------------------------------------------


def test_run_writes_dataset_figures_and_table(tmp_path):
    out = tmp_path / "out"
    r = cli(
        "run", str(EXAMPLES / "paper.toml"), "--out", str(out), "--duration", "2", "--no-progress"
    )
    assert r.returncode == 0, r.stderr
    names = {p.name for p in out.iterdir()}
    assert {
        "paper.nc",
        "errors.png",
        "errors.pdf",
        "paths.png",
        "paths.pdf",
        "summary.txt",
    } <= names
    assert "paper, gain set 1" in r.stdout and "peak |e|" in r.stdout
    assert "warning" not in r.stderr and "Traceback" not in r.stderr
    from formflight.results.output import load_dataset

    ds = load_dataset(out / "paper.nc")
    assert ds.sizes["drone"] == 5 and float(ds["time"][-1]) == pytest.approx(2.0)


def test_run_warns_on_exit_1_files_and_runs(tmp_path):
    r = cli(
        "run",
        str(EXAMPLES / "fragile.toml"),
        "--out",
        str(tmp_path / "o"),
        "--duration",
        "1",
        "--no-progress",
    )
    assert r.returncode == 0, r.stderr
    assert "warning:" in r.stderr and "NOT Hurwitz for drone 4" in r.stderr
    assert (tmp_path / "o" / "fragile.nc").exists()


def test_run_refuses_exit_2_files_before_simulating(tmp_path):
    doc = mutated(lambda d: d["graph"].update(edges=d["graph"]["edges"][:4]))
    path = write_doc(tmp_path, "broken.toml", doc)
    r = cli("run", str(path), "--out", str(tmp_path / "o"))
    assert r.returncode == 2
    assert "broken.toml: graph.edges: Assumption 1 fails" in r.stderr
    assert "drones 4, 5" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("path", SCENARIOS, ids=lambda p: p.name)
def test_every_example_runs_briefly(path, tmp_path):
    res = CliRunner().invoke(
        main, ["run", str(path), "--out", str(tmp_path), "--duration", "0.5", "--no-progress"]
    )
    assert res.exit_code == 0, res.output
    assert (tmp_path / f"{path.stem}.nc").exists()


# -- check --------------------------------------------------------------------------------


def test_check_exit_statuses(tmp_path):
    ok = cli("check", str(EXAMPLES / "paper.toml"))
    assert ok.returncode == 0 and "Result: all conditions hold (exit 0)" in ok.stdout
    for words in (
        "Assumption 1",
        "rank(Gamma_i^o)",
        "Lemma 1: mu_alpha",
        "Lemma 1: mu_zeta",
        "Hurwitz with the true",
        "margin",
        "phi + 3 = 7",
        "q^2 + 3q + q = 32",
    ):
        assert words in ok.stdout, words
    weak = cli("check", str(EXAMPLES / "fragile.toml"))
    assert weak.returncode == 1 and "exit 1" in weak.stdout
    bad = write_doc(tmp_path, "bad.yaml", mutated(lambda d: d["drones"].update(Gamma_nom=0.0)))
    invalid = cli("check", str(bad))
    assert invalid.returncode == 2
    assert "[FAIL] rank(Gamma_i^o) = 3" in invalid.stdout
    assert "bad.yaml: drones.Gamma_nom: rank(Gamma_i^o) < 3" in invalid.stderr
    assert "Traceback" not in invalid.stderr + invalid.stdout


def test_check_json():
    res = CliRunner().invoke(
        main, ["check", str(EXAMPLES / "helix-ring.toml"), "--json", "--no-margins"]
    )
    assert res.exit_code == 0
    d = json.loads(res.stdout)
    assert d["status"] == 0 and d["n_drones"] == 12 and d["numbers_per_message"] == 7


# -- init ---------------------------------------------------------------------------------


def test_init_writes_the_commented_starter(tmp_path, monkeypatch):
    runner = CliRunner()
    monkeypatch.chdir(tmp_path)
    res = runner.invoke(main, ["init"])
    assert res.exit_code == 0
    text = Path("scenario.toml").read_text()
    # the starter, whose header names the file written and where its results go
    assert text == starter("toml", "scenario.toml") != STARTER_TOML
    header = text.split("\n\n")[0]
    assert "#   formflight check scenario.toml " in header
    assert "paper.toml" not in header and "results/paper" not in header
    assert "formflight report results/scenario/scenario.nc" in text
    assert text.split("\n\n", 1)[1] == STARTER_TOML.split("\n\n", 1)[1]  # the same body
    again = runner.invoke(main, ["init"])
    assert again.exit_code == 2 and "exists" in again.stderr
    assert runner.invoke(main, ["init", "--force"]).exit_code == 0
    assert runner.invoke(main, ["init", "sub/flight.yaml"]).exit_code == 0
    assert Path("sub/flight.yaml").read_text() == starter("yaml", "sub/flight.yaml")
    assert "formflight run sub/flight.yaml " in Path("sub/flight.yaml").read_text()
    assert runner.invoke(main, ["check", "sub/flight.yaml"]).exit_code == 0
    odd = runner.invoke(main, ["init", "x.json"])
    assert odd.exit_code == 2 and "unknown file type" in odd.stderr
    std = runner.invoke(main, ["init", "-"])
    assert std.exit_code == 0 and std.stdout == STARTER_TOML
    assert "#" in STARTER_TOML.splitlines()[0]


def test_schema_command():
    res = CliRunner().invoke(main, ["schema"])
    assert res.exit_code == 0
    assert res.stdout == (ROOT / "docs" / "scenario.schema.json").read_text()


# -- the malformed battery, through the command line ---------------------------------------


@pytest.mark.parametrize(
    ("mutation", "field"), [c[1:] for c in BATTERY], ids=[c[0] for c in BATTERY]
)
def test_battery_through_the_cli(mutation, field, tmp_path):
    path = write_doc(tmp_path, "bad.toml", mutated(mutation))
    runner = CliRunner()
    for command in (["check", str(path)], ["run", str(path), "--out", str(tmp_path / "o")]):
        res = runner.invoke(main, command)
        assert res.exit_code == 2, (command, res.output)
        assert res.exception is None or isinstance(res.exception, SystemExit)
        assert f"bad.toml: {field}: " in res.stderr, res.stderr
        assert "Traceback" not in res.output
    assert not (tmp_path / "o").exists()


#: a representative subset in real subprocesses: exit status, field path, no traceback
SUBSET = [
    ("misspelt-key", ".toml"),
    ("count-float", ".toml"),
    ("dE-nan", ".toml"),
    ("duplicate-edge", ".toml"),
    ("no-spanning-tree", ".toml"),
    ("decaying-leader", ".toml"),
    ("p-init-short", ".yaml"),
    ("kappa-negative", ".yaml"),
]


@pytest.mark.parametrize(("case", "suffix"), SUBSET)
def test_battery_subset_in_a_subprocess(case, suffix, tmp_path):
    ((_, mutation, field),) = [c for c in BATTERY if c[0] == case]
    path = write_doc(tmp_path, f"bad{suffix}", mutated(mutation))
    r = cli("check", str(path), timeout=60)
    assert r.returncode == 2, r.stdout + r.stderr
    assert f"bad{suffix}: {field}: " in r.stderr
    assert "Traceback" not in r.stderr + r.stdout


def test_syntax_error_and_missing_file(tmp_path):
    broken = tmp_path / "broken.toml"
    broken.write_text("[simulation\nduration = 1\n")
    r = cli("check", str(broken))
    assert r.returncode == 2 and "broken.toml: TOML syntax:" in r.stderr
    assert "Traceback" not in r.stderr
    res = CliRunner().invoke(main, ["run", str(tmp_path / "absent.toml")])
    assert res.exit_code == 2 and "no such file" in res.stderr


def test_paper_document_is_unchanged():
    assert tomllib.loads((EXAMPLES / "paper.toml").read_text()) == PAPER
