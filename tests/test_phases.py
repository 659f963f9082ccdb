"""The parts of a command around the flight (issue 29): the stored scenario's length known
once per swarm, the quick end of ``paper``, ``run`` and ``check``, and the progress said
on waits."""

from __future__ import annotations

import io
import json
import logging
import struct
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from formflight.cli import waits
from formflight.cli.logs import command_logging
from formflight.results.dataset import SETTINGS_JSON_MAX, _stored_length
from formflight.scenario import serial
from formflight.scenario.model import Scenario, paper_scenario

ROOT = Path(__file__).resolve().parents[1]


def test_stored_length_bounds_the_json_of_every_settings():
    """``result_bytes``'s stored-scenario length: measured once for scenarios that differ
    in their settings alone, never below any of their JSON's length."""
    sc = paper_scenario(1)
    assert len(json.dumps(sc.to_dict()["simulation"])) < SETTINGS_JSON_MAX
    first = _stored_length(sc)
    for change in (
        {"duration": 123456.789, "sample_interval": 0.123456789},
        {"rtol": 1.2345678901234567e-13, "atol": 1.2345678901234567e-20},
        {"mode": "sampled", "rate_hz": 1000.0},
    ):
        # as the engine and the stream copy the command's scenario: new settings, same parts
        other = replace(sc, simulation=replace(sc.simulation, **change))
        assert _stored_length(other) == first >= len(other.to_json())
    assert _stored_length(sc.with_settings(duration=3.0)) >= len(sc.to_json())


def _same_bits(a: object, b: object) -> bool:
    """Plain data equal, every float to the bit (``-0.0`` is not ``0.0``; ints as floats
    of the same value: the stored edges)."""
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same_bits(a[k], b[k]) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(map(_same_bits, a, b))
    if isinstance(a, float | int) and isinstance(b, float | int) and not isinstance(a, bool):
        return struct.pack("<d", a) == struct.pack("<d", b)
    return a == b


def test_to_json_reads_back_as_to_dict_whatever_its_cache_holds():
    """``Scenario.to_json`` (the swarm's entries serialised once for scenarios of the same
    parts, by orjson) reads back as ``to_dict()``, every number to the bit: for new
    settings over the same parts, for parts equal in value but not in sign (``-0.0``), for
    other parts, for scenarios read back from their own JSON; numbers JSON has no text
    for by the standard library's words."""
    sc = paper_scenario(2)
    seen = [sc, sc.with_settings(duration=7.0, mode="sampled")]
    flipped = sc.p_init.copy()
    flipped[0, 0] = -0.0  # drone 1's x: 0.0 in the paper; the same value, another JSON
    flipped[1, 1] = 1.2345678901234567e-300
    seen.append(replace(sc, p_init=flipped))
    seen.append(sc.relabelled(np.array([4, 3, 2, 1, 0])))
    seen.append(Scenario.from_dict(json.loads(seen[2].to_json())))
    seen.append(paper_scenario(1))
    for s in seen + seen[::-1]:
        assert _same_bits(json.loads(s.to_json()), s.to_dict())
    assert '"p_init":[[-0.0,' in seen[2].to_json() and '"p_init":[[0.0,' in sc.to_json()
    assert Scenario.from_dict(json.loads(seen[2].to_json())).p_init[1, 1] == 1.2345678901234567e-300
    # what JSON has no number for goes through the standard library (orjson: null)
    odd = {"a": np.array([[1.0, np.inf]]), "b": [np.nan]}
    assert serial.dumps(odd) == json.dumps({"a": [[1.0, np.inf]], "b": [np.nan]})
    wide = np.broadcast_to(np.eye(3), (2, 3, 3))  # not C-contiguous
    assert json.loads(serial.dumps({"E": wide})) == {"E": wide.tolist()}
    assert serial.loads("[NaN, 1e-07]")[1] == 1e-07 and serial.loads("[1e-7]") == [1e-07]


def test_check_ends_at_once_with_its_status_and_its_output(tmp_path):
    """``formflight check`` through the real command line (its quick exit): the whole
    report on standard output, the status of the report."""
    file = tmp_path / "fragile.toml"
    file.write_text((ROOT / "examples" / "fragile.toml").read_text())
    proc = subprocess.run(
        [sys.executable, "-m", "formflight", "check", str(file), "--json"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    report = json.loads(proc.stdout)
    assert proc.returncode == report["status"] == 1


def test_a_step_is_said_only_once_it_has_taken_its_seconds(monkeypatch, capsys):
    """``Wait(after=...)``: a quick step says nothing; a slow one its notice once it is
    slow, the lines every few seconds and its time; ``-q`` none of them."""
    monkeypatch.setattr(waits, "EVERY_S", 0.1)
    with command_logging(logging.INFO), waits.Wait(stream=io.StringIO(), after=0.3) as wait:
        wait("checking a small file")
        time.sleep(0.05)
    assert capsys.readouterr().err == ""
    with command_logging(logging.INFO), waits.Wait(stream=io.StringIO(), after=0.2) as wait:
        wait("checking a large file (10000 drones)")
        time.sleep(0.6)
    lines = capsys.readouterr().err.splitlines()
    assert lines[0] == "checking a large file (10000 drones)"
    assert lines[1] == "still checking a large file: 0 s so far"
    assert lines[-1] == "checking a large file: done in 1 s"
    with command_logging(logging.WARNING), waits.Wait(stream=io.StringIO(), after=0.1) as wait:
        wait("checking quietly")
        time.sleep(0.3)
    assert capsys.readouterr().err == ""
