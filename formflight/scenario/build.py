"""A scenario document into a :class:`ScenarioSpec`, and the loaders built on it.

Reading goes in three steps, each of which reports the first problem it finds as a
:class:`ScenarioError` naming the file, the dotted field path (``graph.edges[3]``) and what
would be valid:

1. :mod:`formflight.scenario.read`: the file's syntax into plain data;
2. :func:`parse_document`: the schema (:mod:`formflight.scenario.schema`), then the values
   it cannot check alone (:mod:`formflight.scenario.values`), the leader
   (:mod:`~formflight.scenario.build_leader`), the formation and the graph
   (:mod:`~formflight.scenario.build_graph`) into a :class:`ScenarioSpec` of plain arrays;
3. :meth:`ScenarioSpec.scenario`: the problem's standing assumptions, then the core objects.

``formflight check`` stops after step 2 so that it can report every condition with its
numbers (:mod:`formflight.scenario.checks`); ``formflight run`` needs all three.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ..core.leader import checked_minimal_polynomial
from ..errors import ScenarioError
from . import generators as gen
from .bounds import result_size_error
from .build_graph import build_graph
from .build_leader import LeaderParts, build_leader
from .build_network import build_network
from .build_plant import build_actuation, build_plant, nominal_matrices
from .build_show import build_show
from .messages import join, validate_model
from .model import Safety, Scenario, SimulationSettings, stored_scenario
from .read import RESULT_SUFFIX, check_plain_data, parse_text, read_document, read_result_attrs
from .schema import MAX_Q, FormationModel, ScenarioFile, ShapeModel, ShapeParams, SwarmModel
from .shape_schema import SHOW_KEYS
from .spec import ScenarioSpec, SwarmKey
from .values import Ctx, per_drone_gain, uncertainty, vec3, vectors

_SHAPE_ONLY = {"drop": ("wedge", "v"), "radius": ("ring",), "columns": ("grid",), "axis": ("line",)}


def _shape_points(ctx: Ctx, m: ShapeParams, shape: str, path: str, n: int) -> np.ndarray:
    given = m.model_fields_set
    for key, shapes in _SHAPE_ONLY.items():
        if key in given and shape not in shapes:
            raise ctx.error(
                join(path, key), f"applies to shape {' or '.join(shapes)} only, not {shape!r}"
            )
    if shape in ("wedge", "v"):
        pts = gen.wedge(n, m.spacing, m.drop or 0.0)
    elif shape == "line":
        pts = gen.line(n, m.spacing, m.axis or "x")
    elif shape == "ring":
        pts = gen.ring_shape(n, m.spacing, m.radius)
    else:
        pts = gen.grid(n, m.spacing, m.columns)
    pts = gen.rotate_z(pts, m.heading_deg)
    if m.jitter > 0:
        if m.seed is None:
            raise ctx.error(join(path, "seed"), "is required when jitter > 0")
        pts = pts + np.random.default_rng(m.seed).uniform(-m.jitter, m.jitter, size=pts.shape)
    centre = vec3(
        ctx, list(m.centre) if isinstance(m.centre, tuple) else m.centre, join(path, "centre")
    )
    return np.asarray(pts + centre)


def _formation(ctx: Ctx, m: FormationModel, n: int) -> np.ndarray:
    path = "formation"
    shape_keys = set(m.model_fields_set) - {"offsets", "shape", *SHOW_KEYS}
    if m.offsets is not None and m.shape is not None:
        raise ctx.error(path, "give either 'offsets' or 'shape', not both")
    if m.offsets is not None:
        if shape_keys:
            key = sorted(shape_keys)[0]
            raise ctx.error(join(path, key), "applies to a named 'shape' only, not 'offsets'")
        return vectors(ctx, m.offsets, join(path, "offsets"), n, allow_one=False)
    if m.shape is None:
        raise ctx.error(
            path,
            "needs 'offsets' (one [x, y, z] per drone) or a 'shape' (wedge, v, line, ring, grid)",
        )
    return _shape_points(ctx, m, m.shape, path, n)


def _initial_positions(ctx: Ctx, v: Any, n: int) -> np.ndarray:
    path = "drones.p_init"
    if isinstance(v, dict):
        m = validate_model(ShapeModel, v, path, ctx.source)
        return _shape_points(ctx, m, m.shape, path, n)
    return vectors(ctx, v, path, n)


def _settings(ctx: Ctx, m: ScenarioFile) -> SimulationSettings:
    try:
        return SimulationSettings(**m.simulation.model_dump())
    except ScenarioError as exc:
        raise ctx.error(exc.field, exc.message) from None


def _result_size(ctx: Ctx, settings: SimulationSettings, n: int, leader: LeaderParts) -> None:
    """Refuse, before any work, a run whose results would not fit (see ``Scenario``)."""
    try:
        minpoly = leader.minpoly
        phi = len(minpoly if minpoly is not None else checked_minimal_polynomial(leader.S0))
    except ScenarioError as exc:
        raise ctx.error(exc.field, exc.message) from None
    err = result_size_error(settings, n, phi)
    if err is not None:
        raise ctx.error(err.field, err.message)


def _swarm_key(m: SwarmModel | None) -> SwarmKey:
    if m is None:
        return SwarmKey()
    hosts = tuple((h.name, h.nodes) for h in m.hosts)
    return SwarmKey(m.key_env, m.key, tuple(m.routers), hosts)


def parse_document(
    doc: dict[str, Any], source: str | None = None, default_name: str = "scenario"
) -> ScenarioSpec:
    """Step 2 for plain data ``doc`` (module docstring)."""
    check_plain_data(doc, source)
    return _spec(doc, source, default_name)


def _spec(doc: dict[str, Any], source: str | None, default_name: str) -> ScenarioSpec:
    """Step 2 for a document that :func:`check_plain_data` has passed."""
    ctx = Ctx(source)
    m = validate_model(ScenarioFile, doc, "", source)
    settings = _settings(ctx, m)
    n = m.drones.count
    leader = build_leader(ctx, m.leader)
    _result_size(ctx, settings, n, leader)
    formation = _formation(ctx, m.formation, n)
    p_init = _initial_positions(ctx, m.drones.p_init, n)
    start = p_init - leader.W0 @ leader.r0  # relative to the leader, as the slots are
    formation, show = build_show(ctx, m.formation, formation, start, _shape_points)
    graph, graph_field = build_graph(ctx, m.graph, n, formation)
    vehicle = build_plant(ctx, m.plant)
    E_nom, Gamma_nom, gamma_per_drone = nominal_matrices(ctx, m.drones, vehicle, n)
    no_unc = np.zeros((n, 3, 3))
    dE = no_unc if m.drones.dE is None else uncertainty(ctx, m.drones.dE, "drones.dE", n)[0]
    dGamma = (
        no_unc
        if m.drones.dGamma is None
        else uncertainty(ctx, m.drones.dGamma, "drones.dGamma", n)[0]
    )
    v_init = vectors(ctx, m.drones.v_init, "drones.v_init", n)
    g = m.gains
    return ScenarioSpec(
        name=m.name or default_name,
        source=source,
        settings=settings,
        S0=leader.S0,
        W0=leader.W0,
        r0=leader.r0,
        minpoly=leader.minpoly,
        leader_name=leader.name,
        graph=graph,
        graph_field=graph_field,
        formation=formation,
        E_nom=E_nom,
        Gamma_nom=Gamma_nom,
        dE=dE,
        dGamma=dGamma,
        gamma_per_drone=gamma_per_drone,
        p_init=p_init,
        v_init=v_init,
        mu_alpha=per_drone_gain(ctx, g.mu_alpha, "gains.mu_alpha", n),
        mu_zeta=per_drone_gain(ctx, g.mu_zeta, "gains.mu_zeta", n),
        kappa=per_drone_gain(ctx, g.kappa, "gains.kappa", n),
        description=m.description or "",
        swarm=_swarm_key(m.swarm),
        safety=Safety() if m.safety is None else Safety.from_dict(_present(m.safety)),
        network=build_network(ctx, m.network, n, graph),
        actuation=build_actuation(ctx, m.drones, n),
        vehicle=vehicle,
        show=show,
    )


def load_spec(path: str | Path) -> ScenarioSpec:
    """Steps 1 and 2 for a file; a result file (``.nc``) gives the scenario it stores
    (:meth:`Scenario.from_dataset`), exactly."""
    if Path(path).suffix.lower() == RESULT_SUFFIX:
        src = str(path)
        return ScenarioSpec.of(stored_scenario(read_result_attrs(path), src, MAX_Q), src)
    return _spec(read_document(path), str(path), Path(path).stem)


def load_scenario(path: str | Path) -> Scenario:
    """A scenario file as a validated :class:`Scenario` (all three steps)."""
    return load_spec(path).scenario()


def loads_scenario(text: str, fmt: str = "toml", source: str | None = None) -> Scenario:
    """A scenario from TOML (``fmt="toml"``) or YAML (``fmt="yaml"``) text."""
    return _spec(parse_text(text, fmt, source), source, "scenario").scenario()


def load_swarm_key(path: str | Path) -> SwarmKey:
    """The ``[swarm]`` table of a TOML or YAML file (read and checked like the rest of a
    scenario file; the other tables are not looked at). A result file (``.nc``) has none."""
    if Path(path).suffix.lower() == RESULT_SUFFIX:
        return SwarmKey()
    doc = read_document(path)
    table = doc.get("swarm")
    if table is None:
        return SwarmKey()
    return _swarm_key(validate_model(SwarmModel, table, "swarm", str(path)))


def _present(model: Any) -> dict[str, Any]:
    """The fields of a table the file set (None: left to the default)."""
    return {k: v for k, v in model.model_dump().items() if v is not None}
