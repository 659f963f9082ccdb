"""The ``[swarm]`` table is read through the scenario loader, for TOML and YAML alike."""

import tomllib
from pathlib import Path

import pytest
import yaml

from formflight.errors import ScenarioError
from formflight.runtime import KEY_ENV
from formflight.runtime.inputs import resolve_key
from formflight.scenario import SwarmKey, load_spec, load_swarm_key

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
KEY = "cd" * 20


def _paper_with(swarm: dict[str, str]) -> dict:
    doc = tomllib.loads((EXAMPLES / "paper.toml").read_text())
    doc["swarm"] = swarm
    return doc


def _write(path: Path, doc: dict) -> Path:
    if path.suffix == ".toml":
        lines = [f'{k} = "{v}"' for k, v in doc["swarm"].items()]
        text = (EXAMPLES / "paper.toml").read_text() + "\n[swarm]\n" + "\n".join(lines) + "\n"
    else:
        text = yaml.safe_dump(doc)
    path.write_text(text)
    return path


@pytest.mark.parametrize("suffix", [".toml", ".yaml", ".yml"])
def test_the_file_key_is_used(tmp_path, monkeypatch, suffix):
    monkeypatch.delenv(KEY_ENV, raising=False)
    f = _write(tmp_path / f"s{suffix}", _paper_with({"key": KEY}))
    assert load_spec(f).swarm == SwarmKey(key=KEY)
    assert resolve_key(None, f) == (bytes.fromhex(KEY), "scenario file [swarm] key")


@pytest.mark.parametrize("suffix", [".toml", ".yaml"])
def test_the_file_key_env_is_used(tmp_path, monkeypatch, suffix):
    monkeypatch.delenv(KEY_ENV, raising=False)
    f = _write(tmp_path / f"s{suffix}", _paper_with({"key_env": "MY_SWARM_KEY"}))
    monkeypatch.setenv("MY_SWARM_KEY", "ef" * 16)
    key, where = resolve_key(None, f)
    assert key == bytes.fromhex("ef" * 16) and where == "environment $MY_SWARM_KEY (scenario file)"
    monkeypatch.delenv("MY_SWARM_KEY")
    with pytest.raises(ScenarioError, match=r"\$MY_SWARM_KEY is not set") as info:
        resolve_key(None, f)
    assert info.value.field == "swarm.key_env"


def test_no_swarm_table(tmp_path, monkeypatch):
    monkeypatch.setenv(KEY_ENV, "ab" * 16)
    assert load_swarm_key(EXAMPLES / "multitone-star-chain.yaml") == SwarmKey()
    assert resolve_key(None, EXAMPLES / "paper.toml") == (
        bytes.fromhex("ab" * 16),
        f"environment ${KEY_ENV}",
    )


def test_a_bad_swarm_table_names_its_field(tmp_path):
    f = tmp_path / "s.yaml"
    f.write_text(yaml.safe_dump({"swarm": {"kee": KEY}}))
    with pytest.raises(ScenarioError, match="did you mean 'key'") as info:
        load_swarm_key(f)
    assert info.value.field == "swarm.kee"
