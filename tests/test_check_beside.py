"""``formflight run`` checks its scenario beside the run's set-up (``cli.beside``): a
standing assumption that fails refuses the run before its first tick, nothing written; a
sufficient one is a warning and the run flies; the set-up does not wait for the check."""

import subprocess
import sys
import threading
from pathlib import Path

import pytest
from click.testing import CliRunner

from formflight.cli import main
from formflight.engines import sampled
from formflight.errors import ScenarioError
from formflight.scenario import checks
from formflight.scenario.check_data import Condition

SCENARIO = """\
name = "six in a grid"

[simulation]
duration = 0.2
sample_interval = 0.1
mode = "sampled"
rate_hz = 100

[leader]
name = "paper"

[leader.polynomial]
y = [0.0, 1.0]

[graph]
generator = {{ kind = "knn", k = 3 }}
leader_to = [1, 2]

[formation]
shape = "grid"
spacing = {spacing}
columns = 3

[drones]
count = 6
E_nom = -2.0
Gamma_nom = 1.0
dE = 0.0
dGamma = 0.0
p_init = {{ shape = "grid", spacing = 3.0, columns = 3 }}
v_init = [0.0, 0.0, 0.0]

[gains]
mu_alpha = 1.0
mu_zeta = {mu_zeta}
kappa = 1.0
{more}"""


def scenario(tmp_path: Path, spacing: float = 3.0, mu_zeta: float = 50.0, more: str = "") -> Path:
    path = tmp_path / "six.toml"
    path.write_text(SCENARIO.format(spacing=spacing, mu_zeta=mu_zeta, more=more))
    return path


def ff(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "formflight", *args], capture_output=True, text=True, timeout=300
    )


def test_a_standing_assumption_that_fails_refuses_the_run_and_nothing_is_written(tmp_path):
    """Slots closer than twice the filter's radius: ``check`` calls the file invalid (exit
    2); ``run`` refuses it the same way, naming the condition, and writes nothing."""
    file = scenario(tmp_path, spacing=0.2, more='\n[safety]\nradius = 0.3\nfilter = "barrier"\n')
    checked = ff("check", str(file))
    assert checked.returncode == 2 and "INVALID" in checked.stdout
    out = tmp_path / "out"
    ran = ff("run", str(file), "--out", str(out), "--no-progress")
    assert ran.returncode == 2, ran.stderr
    assert "formation slots apart by twice the safety radius" in ran.stderr
    assert "move the slots apart or lower the radius" in ran.stderr  # the fix
    assert "nothing was run" in ran.stderr and "Traceback" not in ran.stderr
    assert "command line" not in ran.stderr  # the file's own settings: check says the same
    assert not out.exists()


def test_the_check_sees_the_command_line_s_settings(tmp_path):
    """The slots 0.4 m apart are fine for the file (no filter) and for ``check``; ``run``
    given a barrier filter of radius 0.3 m on its command line is refused as the file
    with those settings would be; a file's filter turned off there flies."""
    file = scenario(tmp_path, spacing=0.4)
    assert ff("check", str(file)).returncode in (0, 1)
    out = tmp_path / "out"
    ran = ff("run", str(file), "--out", str(out), "--no-progress", "--safety-filter", "barrier",
             "--safety-radius", "0.3")  # fmt: skip
    assert ran.returncode == 2, ran.stderr
    assert "formation slots apart by twice the safety radius" in ran.stderr
    assert "checked with the command line's settings" in ran.stderr  # not the file's alone
    assert not out.exists()
    filtered = scenario(
        tmp_path, spacing=0.4, more='\n[safety]\nradius = 0.3\nfilter = "barrier"\n'
    )
    assert ff("check", str(filtered)).returncode == 2
    off = ff("run", str(filtered), "--out", str(out), "--no-progress", "--safety-filter", "none")
    assert off.returncode in (0, 4), off.stderr  # flown (0.2 s need not converge)
    assert (out / "six.nc").exists()


def test_a_sufficient_condition_that_fails_is_a_warning_before_the_files(tmp_path):
    file = scenario(tmp_path, mu_zeta=0.01)  # Lemma 1: mu_zeta > 1 / min Re eig(H) fails
    out = tmp_path / "out"
    ran = ff("run", str(file), "--out", str(out), "--no-progress")
    assert ran.returncode == 4, ran.stderr  # flown: 0.2 s does not converge (files written)
    warned = ran.stderr.index("Lemma 1: mu_zeta > 1 / min Re eig(H)")
    assert "convergence is not guaranteed; running anyway" in ran.stderr
    assert warned < ran.stderr.index("wrote ")
    assert (out / "six.nc").exists() and (out / "summary.txt").exists()


@pytest.fixture
def one_thread(monkeypatch):
    """One core: no figures' child is forked from the test's process."""
    monkeypatch.setenv("FORMFLIGHT_THREADS", "1")


def test_the_set_up_goes_on_while_the_check_runs_and_the_first_tick_waits(
    tmp_path, monkeypatch, one_thread
):
    """The check is held until the swarm is set up (the command would hang were the set-up
    behind the check: the check gives up after 60 s and says so); it then reports a
    standing failure, and no tick flies."""
    set_up = threading.Event()
    seen: dict[str, object] = {"ticks": 0}
    real_check, real_init, real_step = checks.check, sampled.SampledSwarm.__init__, None

    def slow_check(spec, **kw):
        seen["set up first"] = set_up.wait(60.0)
        report = real_check(spec, **kw)
        report.conditions.append(Condition("standing", "a made-up assumption", False, "made up"))
        return report

    def init(self, *args, **kwargs):
        real_init(self, *args, **kwargs)
        set_up.set()

    real_step = sampled.SampledSwarm.step

    def step(self):
        seen["ticks"] = int(seen["ticks"]) + 1  # type: ignore[call-overload]
        return real_step(self)

    monkeypatch.setattr(checks, "check", slow_check)
    monkeypatch.setattr(sampled.SampledSwarm, "__init__", init)
    monkeypatch.setattr(sampled.SampledSwarm, "step", step)
    out = tmp_path / "out"
    res = CliRunner().invoke(main, ["run", str(scenario(tmp_path)), "--out", str(out)])
    assert seen["set up first"] is True
    assert res.exit_code == 2, res.output
    assert "a made-up assumption" in res.output and "nothing was run" in res.output
    assert seen["ticks"] == 0
    assert not out.exists() or not any(out.iterdir())


def test_an_error_in_the_check_is_the_command_s(tmp_path, monkeypatch, one_thread):
    def broken(spec, **kw):
        raise ScenarioError("graph", "the check could not be made")

    monkeypatch.setattr(checks, "check", broken)
    out = tmp_path / "out"
    res = CliRunner().invoke(main, ["run", str(scenario(tmp_path)), "--out", str(out)])
    assert res.exit_code == 2
    assert "graph: the check could not be made" in res.output
    assert not out.exists() or not any(out.iterdir())


def test_paper_given_settings_that_break_a_standing_assumption_is_refused(tmp_path):
    """``formflight paper`` checks its built-in scenarios when the command line gives them
    settings: a barrier radius of 4 m on the wedge's slots 7.14 m apart is refused before
    any work (exit 2, the condition and its fix named, nothing written); 3 m flies."""
    out = tmp_path / "out"
    base = ["paper", "--gain-set", "1", "--mode", "sampled", "--duration", "0.5", "--no-progress"]
    refused = ff(*base, "--safety-filter", "barrier", "--safety-radius", "4", "--out", str(out))
    assert refused.returncode == 2, refused.stderr
    assert "paper, gain set 1: formation slots apart by twice the safety radius" in refused.stderr
    assert "7.141 m against 2 x 4 m" in refused.stderr and "lower the radius" in refused.stderr
    assert "checked with the command line's settings" in refused.stderr
    assert "Traceback" not in refused.stderr and not out.exists()
    flown = ff(*base, "--safety-filter", "barrier", "--safety-radius", "3", "--out", str(out))
    assert flown.returncode in (0, 4), flown.stderr  # 0.5 s need not converge
    assert (out / "gain-set-1.nc").exists()
