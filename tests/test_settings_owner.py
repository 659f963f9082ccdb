"""SimulationSettings owns the settings: the file schema and the CLI options derive from it."""

import typing
from pathlib import Path

import click
import pytest

from formflight.cli import main
from formflight.errors import ScenarioError
from formflight.scenario import INTEGRATORS, SimulationSettings
from formflight.scenario.schema import SimulationModel
from formflight.scenario.settings import IntegratorMethod, setting_fields

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def _options(command: str) -> dict[str, click.Option]:
    cmd = main.get_command(None, command)
    assert cmd is not None
    return {p.name: p for p in cmd.params if isinstance(p, click.Option) and p.name}


@pytest.mark.parametrize("command", ["paper", "run"])
def test_every_setting_is_an_option_with_its_choices(command):
    options = _options(command)
    for f in setting_fields():
        opt = options[f.name]
        assert opt.help == f.setting.flag_help and opt.default is None
        if f.switch:
            assert opt.is_flag and opt.secondary_opts == ["--no-" + f.name.replace("_", "-")]
        elif f.choices is None:
            assert opt.type is click.FLOAT
        else:
            assert isinstance(opt.type, click.Choice) and tuple(opt.type.choices) == f.choices
    assert tuple(options["method"].type.choices) == INTEGRATORS == typing.get_args(IntegratorMethod)


def test_the_file_table_has_every_setting():
    fields = SimulationModel.model_fields
    assert list(fields) == [f.name for f in setting_fields()]
    for f in setting_fields():
        assert fields[f.name].description == f.setting.doc
        assert fields[f.name].is_required() == f.setting.in_file
        if not f.setting.in_file:
            assert fields[f.name].default == f.default == getattr(SimulationSettings(), f.name)


@pytest.mark.parametrize(
    ("kwargs", "words"),
    [
        ({"method": "Euler"}, "unknown 'Euler'; use one of 'DOP853', 'RK45'"),
        ({"gain_tolerance": -1.0}, "must be a finite number >= 0, got -1"),
        ({"rate_hz": 0.0}, "must be a finite number > 0, got 0"),
        ({"rtol": "x"}, "must be a number, got 'x'"),
    ],
)
def test_the_python_api_uses_the_same_bounds(kwargs, words):
    with pytest.raises(ScenarioError, match=words):
        SimulationSettings(**kwargs)


def test_a_sampled_file_needs_no_integrator_settings(tmp_path):
    """rtol, atol and method are the continuous mode's (the sampled mode integrates the
    plant exactly): a file may leave them out, and gets the defaults."""
    from formflight.scenario import load_scenario

    lossy = load_scenario(EXAMPLES / "lossy-paper.toml")  # has none of them
    assert lossy.simulation.mode == "sampled"
    s = lossy.simulation
    assert (s.rtol, s.atol, s.method) == (1e-8, 1e-10, "DOP853")
    text = (EXAMPLES / "paper.toml").read_text()
    lines = [line for line in text.splitlines() if not line.startswith(("rtol", "atol"))]
    bare = tmp_path / "bare.toml"
    bare.write_text("\n".join(lines) + "\n")
    assert load_scenario(bare).simulation == load_scenario(EXAMPLES / "paper.toml").simulation
