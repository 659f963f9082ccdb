"""A battery of malformed scenario files derived from ``examples/paper.toml``.

Each case is ``(id, mutation, field)``: the mutation edits a copy of the parsed paper
document in place, and ``field`` is the dotted path the error message must name.
Shared by ``test_config.py`` (in process) and ``test_cli_scenarios.py`` (through the CLI).
"""

import copy
import math
import tomllib
from pathlib import Path
from typing import Any

import tomli_w
import yaml

PAPER = tomllib.loads((Path(__file__).resolve().parents[1] / "examples" / "paper.toml").read_text())


def write_doc(folder: Path, name: str, doc: dict[str, Any]) -> Path:
    """``doc`` written to ``folder/name`` as TOML or YAML by the name's suffix."""
    path = folder / name
    if path.suffix == ".toml":
        path.write_text(tomli_w.dumps(doc))
    else:
        path.write_text(yaml.safe_dump(doc))
    return path


def mutated(mutation: Any) -> dict[str, Any]:
    doc = copy.deepcopy(PAPER)
    mutation(doc)
    return doc


def _set(path: str, value: Any):
    def f(doc: dict[str, Any]) -> None:
        node: Any = doc
        keys = _keys(path)
        for k in keys[:-1]:
            node = node[k]
        node[keys[-1]] = value

    return f


def _del(path: str):
    def f(doc: dict[str, Any]) -> None:
        node: Any = doc
        keys = _keys(path)
        for k in keys[:-1]:
            node = node[k]
        del node[keys[-1]]

    return f


def _rename(path: str, new: str):
    def f(doc: dict[str, Any]) -> None:
        node: Any = doc
        keys = _keys(path)
        for k in keys[:-1]:
            node = node[k]
        node[new] = node.pop(keys[-1])

    return f


def _keys(path: str) -> list[Any]:
    out: list[Any] = []
    for part in path.replace("]", "").split("."):
        name, *idx = part.split("[")
        out.append(name)
        out.extend(int(i) for i in idx)
    return out


EDGES = PAPER["graph"]["edges"]
NAN, INF = math.nan, math.inf

#: (id, mutation of examples/paper.toml, the field path the error must name)
BATTERY: list[tuple[str, Any, str]] = [
    # unknown and misspelt keys
    (
        "misspelt-key",
        _rename("simulation.sample_interval", "sample_intervall"),
        "simulation.sample_intervall",
    ),
    ("misspelt-section", _rename("gains", "gain"), "gain"),
    ("unknown-top-key", _set("extra", 1), "extra"),
    ("unknown-sinusoid-key", _set("leader.sinusoids[0].freq", 0.3), "leader.sinusoids[0].freq"),
    ("unknown-poly-axis", _set("leader.polynomial.w", [1.0]), "leader.polynomial.w"),
    # removed fields
    ("missing-duration", _del("simulation.duration"), "simulation.duration"),
    ("missing-sample-interval", _del("simulation.sample_interval"), "simulation.sample_interval"),
    ("missing-count", _del("drones.count"), "drones.count"),
    ("missing-kappa", _del("gains.kappa"), "gains.kappa"),
    ("missing-dGamma", _del("drones.dGamma"), "drones.dGamma"),
    ("missing-p-init", _del("drones.p_init"), "drones.p_init"),
    ("missing-graph", _del("graph"), "graph"),
    ("missing-edges", _del("graph.edges"), "graph"),
    ("missing-offsets", _del("formation.offsets"), "formation"),
    ("missing-leader-path", _set("leader", {}), "leader"),
    ("missing-omega", _del("leader.sinusoids[0].omega"), "leader.sinusoids[0].omega"),
    ("missing-r0", _set("leader", {"S0": [[0.0]], "W0": [[1.0], [0.0], [0.0]]}), "leader.r0"),
    # wrong types
    ("duration-string", _set("simulation.duration", "100"), "simulation.duration"),
    ("count-float", _set("drones.count", 5.0), "drones.count"),
    ("count-bool", _set("drones.count", True), "drones.count"),
    ("kappa-string", _set("gains.kappa", "0.5"), "gains.kappa"),
    ("E-string", _set("drones.E_nom", "minus two"), "drones.E_nom"),
    ("edges-string", _set("graph.edges", "0->1"), "graph.edges"),
    ("edge-float-node", _set("graph.edges[5]", [3, 5.0]), "graph.edges[5]"),
    ("section-not-table", _set("simulation", 5), "simulation"),
    ("method-unknown", _set("simulation.method", "DOP85"), "simulation.method"),
    ("poly-coefficient-string", _set("leader.polynomial.y", [0.0, "1"]), "leader.polynomial.y[1]"),
    ("name-number", _set("name", 5), "name"),
    ("offsets-table", _set("formation.offsets", {"a": 1}), "formation.offsets"),
    ("p-init-row-string", _set("drones.p_init[2]", "origin"), "drones.p_init[2]"),
    # wrong sizes
    ("p-init-short-row", _set("drones.p_init[2]", [0.0, 0.0]), "drones.p_init[2]"),
    ("E-2x2", _set("drones.E_nom", [[1.0, 0.0], [0.0, 1.0]]), "drones.E_nom"),
    ("E-short-row", _set("drones.E_nom", [[1.0, 0, 0], [0, 1.0, 0], [0, 0]]), "drones.E_nom[2]"),
    ("dE-matrix-bad", _set("drones.dE", [1.0, 2.0, [[1.0, 0.0]], 4.0, 5.0]), "drones.dE[2]"),
    ("v-init-4", _set("drones.v_init", [0.0, 0.0, 0.0, 0.0]), "drones.v_init"),
    (
        "W0-wrong-shape",
        _set("leader", {"S0": [[0.0, 1.0], [0.0, 0.0]], "W0": [[1.0, 0.0]], "r0": [0.0, 1.0]}),
        "leader.W0",
    ),
    (
        "S0-not-square",
        _set("leader", {"S0": [[0.0, 1.0]], "W0": [[1.0], [0.0], [0.0]], "r0": [1.0]}),
        "leader.S0",
    ),
    ("amplitude-scalar-no-axis", _del("leader.sinusoids[0].axis"), "leader.sinusoids[0].amplitude"),
    # per-drone lists of the wrong length
    (
        "offsets-short",
        _set("formation.offsets", PAPER["formation"]["offsets"][:4]),
        "formation.offsets",
    ),
    ("p-init-short", _set("drones.p_init", PAPER["drones"]["p_init"][:3]), "drones.p_init"),
    ("dE-short", _set("drones.dE", [1.0, 2.0, 3.0, 4.0]), "drones.dE"),
    ("mu-zeta-short", _set("gains.mu_zeta", [5.0, 5.0]), "gains.mu_zeta"),
    ("count-mismatch", _set("drones.count", 4), "formation.offsets"),
    (
        "leader-to-out-of-range",
        _set("graph", {"generator": "chain", "leader_to": [6]}),
        "graph.leader_to[0]",
    ),
    # NaN and infinity
    ("duration-nan", _set("simulation.duration", NAN), "simulation.duration"),
    ("duration-inf", _set("simulation.duration", INF), "simulation.duration"),
    ("dE-nan", _set("drones.dE[2]", NAN), "drones.dE[2]"),
    ("p-init-inf", _set("drones.p_init[1][2]", -INF), "drones.p_init[1][2]"),
    ("offset-nan", _set("formation.offsets[0][0]", NAN), "formation.offsets[0][0]"),
    ("omega-nan", _set("leader.sinusoids[0].omega", NAN), "leader.sinusoids[0].omega"),
    ("kappa-inf", _set("gains.kappa", INF), "gains.kappa"),
    ("weight-nan", _set("graph.edges[5]", [3, 5, NAN]), "graph.edges[5]"),
    # broken graphs
    ("negative-weight", _set("graph.edges[3]", [2, 3, -1.0]), "graph.edges[3]"),
    ("zero-weight", _set("graph.edges[3]", [2, 3, 0.0]), "graph.edges[3]"),
    ("self-loop", _set("graph.edges[3]", [3, 3]), "graph.edges[3]"),
    ("duplicate-edge", _set("graph.edges", [*EDGES, [1, 2]]), "graph.edges[6]"),
    ("node-out-of-range", _set("graph.edges[5]", [3, 9]), "graph.edges[5]"),
    ("negative-node", _set("graph.edges[0]", [-1, 1]), "graph.edges[0]"),
    ("edge-into-leader", _set("graph.edges[5]", [3, 0]), "graph.edges[5]"),
    ("edge-too-short", _set("graph.edges[5]", [3]), "graph.edges[5]"),
    ("no-spanning-tree", _set("graph.edges", EDGES[:5]), "graph.edges"),
    ("no-leader-edge", _set("graph.edges", EDGES[1:]), "graph.edges"),
    ("generator-needs-leader-to", _set("graph", {"generator": "ring"}), "graph.leader_to"),
    (
        "generator-unknown",
        _set("graph", {"generator": "rings", "leader_to": [1]}),
        "graph.generator",
    ),
    (
        "knn-needs-k",
        _set("graph", {"generator": {"kind": "knn"}, "leader_to": [1]}),
        "graph.generator.k",
    ),
    (
        "generator-wrong-param",
        _set("graph", {"generator": {"kind": "chain", "k": 2}, "leader_to": [1]}),
        "graph.generator.k",
    ),
    (
        "generator-partial",
        _set("graph", {"generator": [{"kind": "chain", "nodes": [1, 2, 3]}], "leader_to": [1]}),
        "graph",
    ),
    # the standing assumptions on the leader and the drones
    (
        "decaying-leader",
        _set(
            "leader",
            {
                "S0": [[-0.5, 0.0], [0.0, 0.0]],
                "W0": [[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]],
                "r0": [1.0, 1.0],
            },
        ),
        "leader.S0",
    ),
    (
        "rank-deficient-gamma",
        _set("drones.Gamma_nom", [[1.0, 0, 0], [0, 1.0, 0], [0, 0, 0]]),
        "drones.Gamma_nom",
    ),
    (
        "rank-deficient-one-drone",
        _set("drones.Gamma_nom", [1.0, 1.0, 0.0, 1.0, 1.0]),
        "drones.Gamma_nom[2]",
    ),
    # non-positive gains and durations
    ("kappa-negative", _set("gains.kappa", -0.5), "gains.kappa"),
    ("mu-alpha-zero", _set("gains.mu_alpha", 0.0), "gains.mu_alpha"),
    ("mu-zeta-one-negative", _set("gains.mu_zeta", [5.0, 5.0, -1.0, 5.0, 5.0]), "gains.mu_zeta[2]"),
    ("duration-zero", _set("simulation.duration", 0.0), "simulation.duration"),
    ("duration-negative", _set("simulation.duration", -5.0), "simulation.duration"),
    (
        "sample-interval-negative",
        _set("simulation.sample_interval", -0.1),
        "simulation.sample_interval",
    ),
    (
        "sample-longer-than-duration",
        _set("simulation.sample_interval", 200.0),
        "simulation.sample_interval",
    ),
    ("count-zero", _set("drones.count", 0), "drones.count"),
    # shapes and draws
    ("shape-unknown", _set("formation", {"shape": "hexagon"}), "formation.shape"),
    ("shape-wrong-param", _set("formation", {"shape": "ring", "columns": 3}), "formation.columns"),
    ("shape-and-offsets", _set("formation.shape", "wedge"), "formation"),
    (
        "draw-bad-bounds",
        _set("drones.dE", {"distribution": "uniform", "low": 1.0, "high": 0.0, "seed": 1}),
        "drones.dE.high",
    ),
    (
        "draw-unknown",
        _set("drones.dE", {"distribution": "gauss", "std": 1.0, "seed": 1}),
        "drones.dE.distribution",
    ),
    (
        "draw-needs-seed",
        _set("drones.dE", {"distribution": "normal", "std": 1.0}),
        "drones.dE.seed",
    ),
]
