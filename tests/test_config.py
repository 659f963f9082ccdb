"""Scenario files: one schema in TOML and YAML, the paper preset, and every kind of bad input."""

import copy
import dataclasses
import json
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from formflight.core.graph import Graph
from formflight.errors import ScenarioError
from formflight.scenario import (
    json_schema_text,
    load_scenario,
    load_spec,
    loads_scenario,
    parse_document,
    parse_text,
    read_document,
)
from formflight.scenario.model import Scenario, paper_scenario
from formflight.scenario.starter import STARTER_TOML, STARTER_YAML
from tests.malformed import BATTERY, EDGES, _del, _rename, _set

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"
#: the example scenario files (examples/ also holds scripts that use them)
SCENARIOS = sorted(p for p in EXAMPLES.iterdir() if p.suffix in (".toml", ".yaml", ".yml"))
PAPER_TEXT = (EXAMPLES / "paper.toml").read_text()
PAPER = tomllib.loads(PAPER_TEXT)


def assert_same_scenario(a: Scenario, b: Scenario, name: bool = True) -> None:
    """Field by field and array by array, including the derived alpha_0."""

    def walk(x: Any, y: Any, where: str) -> None:
        if dataclasses.is_dataclass(x) and not isinstance(x, type):
            for f in dataclasses.fields(x):
                if f.name == "minpoly" or (f.name == "name" and not name):
                    continue
                walk(getattr(x, f.name), getattr(y, f.name), f"{where}.{f.name}")
        elif isinstance(x, Graph):
            assert x.n_drones == y.n_drones and x.edges == y.edges, where
        elif isinstance(x, np.ndarray):
            assert x.shape == y.shape and x.dtype == y.dtype, where
            assert np.array_equal(x, y), where
        else:
            assert x == y, where

    walk(a, b, "scenario")
    assert np.array_equal(a.leader.alpha0, b.leader.alpha0)
    assert a.phi == b.phi and a.leader.q == b.leader.q


# -- the paper preset --------------------------------------------------------------------


def test_paper_toml_is_exactly_the_preset():
    assert_same_scenario(load_scenario(EXAMPLES / "paper.toml"), paper_scenario(1))


@pytest.mark.parametrize("gain_set", [2, 3])
def test_other_gain_sets(gain_set):
    doc = copy.deepcopy(PAPER)
    doc["gains"] = dict(
        zip(("mu_alpha", "mu_zeta", "kappa"), {2: (1.0, 10.0, 0.5), 3: (1.0, 10.0, 2.0)}[gain_set])
    )
    doc["name"] = f"paper, gain set {gain_set}"
    assert_same_scenario(parse_document(doc).scenario(), paper_scenario(gain_set))


def test_yaml_and_toml_are_one_schema():
    from_yaml = loads_scenario(yaml.safe_dump(PAPER), "yaml")
    assert_same_scenario(from_yaml, paper_scenario(1))
    assert_same_scenario(loads_scenario(STARTER_YAML, "yaml"), paper_scenario(1))


def test_starter_is_the_paper_example():
    assert STARTER_TOML == PAPER_TEXT
    assert_same_scenario(loads_scenario(STARTER_TOML, "toml"), paper_scenario(1))


def test_paper_toml_simulates_like_the_preset():
    from formflight.engines import simulate

    a = simulate(load_scenario(EXAMPLES / "paper.toml").with_settings(duration=1.0))
    b = simulate(paper_scenario(1).with_settings(duration=1.0))
    for var in ("p", "v", "e", "u", "alpha", "p_hat"):
        np.testing.assert_array_equal(a[var].values, b[var].values)


@pytest.mark.parametrize("path", SCENARIOS, ids=lambda p: p.name)
def test_every_example_loads(path):
    sc = load_scenario(path)
    assert sc.n_drones >= 5
    assert sc.name and sc.simulation.duration <= 100


def test_published_schema_is_current():
    committed = (ROOT / "docs" / "scenario.schema.json").read_text()
    assert committed == json_schema_text(), "regenerate: python -m formflight schema"
    schema = json.loads(committed)
    assert set(schema["required"]) == {
        "simulation",
        "leader",
        "graph",
        "formation",
        "drones",
        "gains",
    }
    assert schema["additionalProperties"] is False


# -- value forms ---------------------------------------------------------------------------


def _with(**changes: Any) -> dict[str, Any]:
    doc = copy.deepcopy(PAPER)
    for dotted, value in changes.items():
        node = doc
        keys = dotted.split("__")
        for k in keys[:-1]:
            node = node.setdefault(k, {})
        node[keys[-1]] = value
    return doc


def test_matrix_forms_expand():
    eye = np.eye(3)
    m = [[1.0, 2.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 3.0]]
    spec = parse_document(_with(drones__E_nom=m, drones__dE=[0.0, m, 1.0, 2.0, 3.0]))
    np.testing.assert_array_equal(spec.E_nom, np.broadcast_to(m, (5, 3, 3)))
    np.testing.assert_array_equal(spec.dE[1], m)
    np.testing.assert_array_equal(spec.dE[3], 2.0 * eye)
    spec = parse_document(_with(drones__Gamma_nom=[m] * 5))
    np.testing.assert_array_equal(spec.Gamma_nom, np.broadcast_to(m, (5, 3, 3)))


def test_per_drone_gains_and_vectors():
    spec = parse_document(
        _with(gains__kappa=[0.5, 1.0, 1.5, 2.0, 2.5], drones__v_init=[[1.0, 0.0, 0.0]] * 5)
    )
    np.testing.assert_array_equal(spec.kappa, [0.5, 1.0, 1.5, 2.0, 2.5])
    assert spec.scenario().gains.kappa[4] == 2.5
    np.testing.assert_array_equal(spec.v_init[:, 0], 1.0)


def test_random_uncertainties_are_seeded():
    draw = {"distribution": "normal", "std": 0.1, "seed": 3, "structure": "diagonal"}
    a = parse_document(_with(drones__dE=draw))
    b = parse_document(_with(drones__dE=dict(draw)))
    np.testing.assert_array_equal(a.dE, b.dE)
    assert np.count_nonzero(a.dE[0] - np.diag(np.diag(a.dE[0]))) == 0
    full = parse_document(
        _with(drones__dGamma={"distribution": "uniform", "low": -0.2, "high": 0.1, "seed": 9})
    )
    assert full.dGamma.shape == (5, 3, 3) and np.count_nonzero(full.dGamma[0]) == 9
    assert full.dGamma.min() >= -0.2 and full.dGamma.max() <= 0.1
    scalar = parse_document(
        _with(
            drones__dE={
                "distribution": "uniform",
                "low": 0,
                "high": 1,
                "seed": 1,
                "structure": "scalar",
            }
        )
    )
    assert np.allclose(scalar.dE, scalar.dE[:, :1, :1] * np.eye(3))


def test_explicit_leader_matrices():
    leader = {
        "S0": [[0.0, 1.0], [0.0, 0.0]],
        "W0": [[1.0, 0.0], [0.0, 0.0], [0.0, 0.5]],
        "r0": [0.0, 2.0],
    }
    sc = parse_document(_with(leader=leader)).scenario()
    np.testing.assert_allclose(sc.leader.output(np.array([3.0]))[0], [6.0, 0.0, 1.0])
    assert sc.phi == 2


def test_yaml_reads_exponents_and_rejects_duplicates(tmp_path):
    assert parse_text("a: 1e-8\nb: 2E3\n", "yaml") == {"a": 1e-8, "b": 2000.0}
    with pytest.raises(ScenarioError, match="duplicate key 'a'"):
        parse_text("a: 1\na: 2\n", "yaml", "x.yaml")


def test_default_name_is_the_file_stem(tmp_path):
    doc = copy.deepcopy(PAPER)
    del doc["name"]
    f = tmp_path / "my-flight.yaml"
    f.write_text(yaml.safe_dump(doc))
    assert load_scenario(f).name == "my-flight"
    assert read_document(f)["drones"]["count"] == 5


# -- bad input: the battery (tests/malformed.py) ---------------------------------------------


def _mutated(mutation: Any) -> dict[str, Any]:
    doc = copy.deepcopy(PAPER)
    mutation(doc)
    return doc


@pytest.mark.parametrize(
    ("mutation", "field"), [c[1:] for c in BATTERY], ids=[c[0] for c in BATTERY]
)
def test_battery_is_rejected_naming_the_field(mutation, field):
    doc = _mutated(mutation)
    with pytest.raises(ScenarioError) as info:
        parse_document(doc, "bad.toml").scenario()
    err = info.value
    assert err.field == field, str(err)
    assert str(err).startswith(f"bad.toml: {field}: "), str(err)
    assert len(err.message) > 15


def test_did_you_mean():
    doc = _mutated(_rename("simulation.sample_interval", "sample_intervall"))
    with pytest.raises(ScenarioError, match="did you mean 'sample_interval'"):
        parse_document(doc)
    with pytest.raises(ScenarioError, match="did you mean 'DOP853'"):
        parse_document(_mutated(_set("simulation.method", "dop853")))
    with pytest.raises(ScenarioError, match="did you mean 'ring'"):
        parse_document(_mutated(_set("graph", {"generator": "rings", "leader_to": [1]})))


def test_messages_say_what_is_valid():
    cases = {
        "drones.dE": (_set("drones.dE", [1.0, 2.0]), "one per drone"),
        "graph.edges[3]": (_set("graph.edges[3]", [2, 3, -1.0]), "must be > 0"),
        "graph.edges": (_set("graph.edges", EDGES[:5]), "drone 5"),
        "drones.count": (_del("drones.count"), "number of drones"),
        "simulation.duration": (_set("simulation.duration", "100"), "without quotes"),
    }
    for field, (mutation, words) in cases.items():
        with pytest.raises(ScenarioError, match=words) as info:
            parse_document(_mutated(mutation)).scenario()
        assert info.value.field == field


@pytest.mark.parametrize(
    ("text", "fmt", "field"),
    [
        ("[simulation\nduration = 1", "toml", "TOML syntax"),
        ("a = 1\na = 2\n", "toml", "TOML syntax"),
        ("simulation: [1, 2\n", "yaml", "YAML syntax"),
        ("a: 1\na: 2\n", "yaml", "YAML syntax"),
        ("- 1\n- 2\n", "yaml", "file"),
        ("simulation:\n  duration:\n", "yaml", "simulation.duration"),
        ("1: 2\n", "yaml", "1"),
    ],
)
def test_syntax_errors(text, fmt, field):
    with pytest.raises(ScenarioError) as info:
        parse_text(text, fmt, "f")
    assert info.value.field == field


def test_file_errors(tmp_path):
    with pytest.raises(ScenarioError, match="no such file"):
        load_spec(tmp_path / "absent.toml")
    (tmp_path / "a.json").write_text("{}")
    with pytest.raises(ScenarioError, match="unknown file type"):
        load_spec(tmp_path / "a.json")


# -- fuzz: whatever the document, a ScenarioError or a scenario, never anything else ---------

_JUNK = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-3, 7),
    st.floats(allow_nan=True),
    st.text(max_size=5),
    st.lists(st.integers(-1, 6), max_size=4),
    st.lists(st.lists(st.floats(-5, 5), max_size=4), max_size=6),
    st.dictionaries(
        st.sampled_from(["kind", "shape", "k", "x", "seed"]),
        st.sampled_from(["knn", "grid", 2, 1.5, "ring"]),
        max_size=3,
    ),
)


def _leaves(obj: Any, path: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    out = [path] if path else []
    if isinstance(obj, dict):
        for k, v in obj.items():
            out += _leaves(v, (*path, k))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            out += _leaves(v, (*path, i))
    return out


PATHS = _leaves(PAPER)


@settings(
    max_examples=300, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow]
)
@given(
    st.lists(
        st.tuples(st.sampled_from(PATHS), st.sampled_from(["set", "del"]), _JUNK),
        min_size=1,
        max_size=3,
    )
)
def test_fuzzed_documents_fail_only_with_scenario_errors(edits):
    doc = copy.deepcopy(PAPER)
    for path, op, value in edits:
        node: Any = doc
        try:
            for k in path[:-1]:
                node = node[k]
            if op == "del":
                del node[path[-1]]
            else:
                node[path[-1]] = value
        except (KeyError, IndexError, TypeError):
            continue
    try:
        parse_document(doc, "fuzz.toml").scenario()
    except ScenarioError as exc:
        assert str(exc).startswith("fuzz.toml: ")
