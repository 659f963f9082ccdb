"""The schema of scenario files: pydantic models, published as ``docs/scenario.schema.json``.

The models check what a schema can (unknown and missing keys, types, finite numbers,
ranges, choices); the fields marked ``SkipValidation`` take several forms whose sizes
depend on ``drones.count`` and are checked by :mod:`formflight.scenario.values`. The
``[simulation]`` table is derived from :class:`~formflight.scenario.model.SimulationSettings`.
"""

from __future__ import annotations

import json
from typing import TYPE_CHECKING, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, SkipValidation, create_model
from pydantic.json_schema import GenerateJsonSchema

from .model import MAX_NAME, SAFETY_RADIUS_DOC, setting_fields

_CONFIG = ConfigDict(strict=True, extra="forbid", allow_inf_nan=False)
#: Limits that keep a file from asking for more than the scheme can sensibly compute.
MAX_DRONES = 2000
MAX_DEGREE = 12
MAX_SINUSOIDS = 16
MAX_OMEGA = 1e4
MAX_ABS = 1e12
#: Largest explicit exosystem (q x q ``S0``); a Remark-1 path needs at most 13 + 2 * 16 = 45.
MAX_Q = 48
#: Longest description, in characters.
MAX_TEXT = 10_000

Vec3 = tuple[float, float, float]
Mat3 = tuple[Vec3, Vec3, Vec3]
#: A 3x3 matrix per drone: ``c`` (c I3 for every drone), one 3x3 matrix for every drone,
#: or a list with one entry (a number or a 3x3 matrix) per drone.
PerDroneMatrix = float | Mat3 | list[float | Mat3]


class _Model(BaseModel):
    model_config = _CONFIG


def _simulation_model() -> type[BaseModel]:
    """The ``[simulation]`` table: one key per field of ``SimulationSettings``."""
    keys: dict[str, Any] = {}
    for f in setting_fields():
        s = f.setting
        kind: Any = float if f.choices is None else Literal[f.choices]
        field: dict[str, Any] = {"description": s.doc}
        if not s.in_file:
            field["default"] = f.default
        if s.minimum is not None:
            field["ge" if s.inclusive else "gt"] = s.minimum
        keys[f.name] = (kind, Field(**field))
    return create_model(
        "SimulationModel", __base__=_Model, __doc__="How to integrate the closed loop.", **keys
    )


if TYPE_CHECKING:

    class SimulationModel(_Model):
        """How to integrate the closed loop (built by :func:`_simulation_model`)."""

else:
    SimulationModel = _simulation_model()


class PolynomialModel(_Model):
    """``p0_a(t) = c_0 + c_1 t + ... + c_d t^d`` per axis; an axis left out is zero."""

    x: list[float] = Field(
        default_factory=list,
        max_length=MAX_DEGREE + 1,
        description="coefficients c_0, c_1, ... of the x path (m, m/s, ...)",
    )
    y: list[float] = Field(
        default_factory=list, max_length=MAX_DEGREE + 1, description="coefficients of the y path"
    )
    z: list[float] = Field(
        default_factory=list, max_length=MAX_DEGREE + 1, description="coefficients of the z path"
    )


class SinusoidModel(_Model):
    """``amplitude * sin(omega t + phase)``, on one ``axis`` or on all three."""

    omega: float = Field(
        ge=-MAX_OMEGA,
        le=MAX_OMEGA,
        description=f"angular frequency in rad/s (|omega| <= {MAX_OMEGA:g}; 0 is a constant)",
    )
    amplitude: SkipValidation[float | Vec3] = Field(
        description="in m: a number with 'axis', else 3 numbers (x, y, z)"
    )
    phase: SkipValidation[float | Vec3] = Field(
        0.0, description="in rad: a number, or 3 numbers (x, y, z) without 'axis'"
    )
    axis: Literal["x", "y", "z"] | None = Field(
        None, description="put the sinusoid on this axis only"
    )


class LeaderModel(_Model):
    """The virtual leader: a Remark-1 path (polynomial and/or sinusoids) or S0, W0, r0."""

    polynomial: PolynomialModel | None = Field(None, description="polynomial part of p0(t)")
    sinusoids: list[SinusoidModel] | None = Field(
        None, max_length=MAX_SINUSOIDS, description="sinusoids added to p0(t)"
    )
    S0: SkipValidation[list[list[float]]] | None = Field(
        None, description="explicit exosystem matrix (q x q), with W0 and r0"
    )
    W0: SkipValidation[list[list[float]]] | None = Field(
        None, description="explicit output matrix (3 x q): p0 = W0 r0"
    )
    r0: SkipValidation[list[float]] | None = Field(
        None, description="explicit initial exosystem state (q numbers)"
    )
    name: str | None = Field(
        None, max_length=MAX_NAME, description=f"a label for the leader (<= {MAX_NAME} characters)"
    )


GeneratorKind = Literal["chain", "ring", "star", "knn", "random"]


class GeneratorModel(_Model):
    """A named graph among the drones (node 0, the leader, is joined by ``leader_to``)."""

    kind: GeneratorKind = Field(description="chain, ring, star, knn or random")
    nodes: SkipValidation[list[int]] | None = Field(
        None, description="the drones it spans, in order (default: all, 1..N)"
    )
    weight: float = Field(1.0, gt=0, description="weight of every edge it makes (> 0)")
    bidirectional: bool = Field(False, description="also add every edge reversed")
    hub: int | None = Field(None, description="star: the drone that sends to the others")
    k: int | None = Field(None, ge=1, description="knn: each drone hears its k nearest drones")
    p: float | None = Field(None, ge=0, le=1, description="random: probability of each edge")
    seed: int | None = Field(
        None, ge=0, le=2**63 - 1, description="random: seed of the generator (>= 0)"
    )
    tree: bool | None = Field(
        None, description="random: lay a random spanning tree first (default true)"
    )


class GraphModel(_Model):
    """Who talks to whom: explicit edges and/or named generators, and who hears the leader."""

    edges: SkipValidation[list[tuple[int, int] | tuple[int, int, float]]] | None = Field(
        None,
        description="[from, to] or [from, to, weight] (weight > 0, default 1); node 0 is "
        "the leader, drones are 1..N",
    )
    generator: SkipValidation[GeneratorKind | GeneratorModel | list[GeneratorModel]] | None = Field(
        None, description="a generator name, a generator table, or a list of tables"
    )
    leader_to: SkipValidation[list[int]] | None = Field(
        None, description="drones (1..N) that hear the leader"
    )
    leader_weight: float = Field(1.0, gt=0, description="weight a_i0 of the leader_to edges")


ShapeName = Literal["wedge", "v", "line", "ring", "grid"]


class ShapeParams(_Model):
    spacing: float = Field(5.0, gt=0, description="distance between neighbours in m (> 0)")
    drop: float | None = Field(None, description="wedge: height lost per rank in m (default 0)")
    radius: float | None = Field(
        None, gt=0, description="ring: radius in m (default: from spacing)"
    )
    columns: int | None = Field(
        None, ge=1, description="grid: drones per row (default ceil sqrt N)"
    )
    axis: Literal["x", "y", "z"] | None = Field(None, description="line: direction (default x)")
    heading_deg: float = Field(0.0, description="turn the shape about z, degrees (0: fly +y)")
    centre: SkipValidation[Vec3] = Field(
        (0.0, 0.0, 0.0), description="added to every point, m (3 numbers)"
    )
    jitter: float = Field(0.0, ge=0, description="uniform random displacement per axis, +/- m")
    seed: int | None = Field(
        None, ge=0, le=2**63 - 1, description="seed of the jitter (>= 0; needed when jitter > 0)"
    )


class ShapeModel(ShapeParams):
    """Points in a named shape (used for initial positions)."""

    shape: ShapeName = Field(description="wedge (or v), line, ring or grid")


class FormationModel(ShapeParams):
    """Formation offsets ``p_fi``: explicit ``offsets`` or a named ``shape``."""

    offsets: SkipValidation[list[Vec3]] | None = Field(
        None, description="one [x, y, z] offset per drone, in m"
    )
    shape: ShapeName | None = Field(None, description="wedge (or v), line, ring or grid")


class RandomMatrixModel(_Model):
    """Per-drone random uncertainty matrices, drawn with a seed."""

    distribution: Literal["uniform", "normal"] = Field(description="uniform or normal")
    seed: int = Field(ge=0, le=2**63 - 1, description="seed of the draw (>= 0)")
    low: float | None = Field(None, description="uniform: lower bound")
    high: float | None = Field(None, description="uniform: upper bound (> low)")
    mean: float | None = Field(None, description="normal: mean (default 0)")
    std: float | None = Field(None, gt=0, description="normal: standard deviation (> 0)")
    structure: Literal["scalar", "diagonal", "full"] = Field(
        "full", description="scalar (c I3), diagonal, or full 3x3 per drone"
    )


class DronesModel(_Model):
    """N uncertain drones ``p' = v, v' = E v + Gamma u``.

    ``E = E_nom + dE`` and ``Gamma = Gamma_nom + dGamma``; the controller knows only the nominal.
    """

    count: int = Field(ge=1, le=MAX_DRONES, description=f"number of drones N (1..{MAX_DRONES})")
    E_nom: SkipValidation[PerDroneMatrix] = Field(description="nominal damping E_i^o (1/s)")
    Gamma_nom: SkipValidation[PerDroneMatrix] = Field(
        description="nominal input gain Gamma_i^o (rank 3)"
    )
    dE: SkipValidation[PerDroneMatrix | RandomMatrixModel] = Field(
        description="uncertainty of E_i (true minus nominal), or a random draw"
    )
    dGamma: SkipValidation[PerDroneMatrix | RandomMatrixModel] = Field(
        description="uncertainty of Gamma_i, or a random draw"
    )
    p_init: SkipValidation[list[Vec3] | Vec3 | ShapeModel] = Field(
        description="initial positions in m: one [x, y, z] per drone, one for all, or a shape"
    )
    v_init: SkipValidation[list[Vec3] | Vec3] = Field(
        description="initial velocities in m/s: one [x, y, z] per drone or one for all"
    )


class GainsModel(_Model):
    """Observer gains mu_alpha, mu_zeta and controller gain kappa: one number or one per drone."""

    mu_alpha: SkipValidation[float | list[float]] = Field(
        description="> 0: a number, or one per drone"
    )
    mu_zeta: SkipValidation[float | list[float]] = Field(
        description="> 0: a number, or one per drone"
    )
    kappa: SkipValidation[float | list[float]] = Field(
        description="> 0 (>= 0.5 for the nominal guarantee): a number, or one per drone"
    )


class SafetyModel(_Model):
    """Separation between drones (optional table; owner: ``scenario.model.Safety``)."""

    radius: float = Field(0.0, ge=0, description=SAFETY_RADIUS_DOC)


class SwarmModel(_Model):
    """``formflight swarm``: where the per-swarm HMAC key comes from (optional table)."""

    key_env: str | None = Field(
        None,
        min_length=1,
        max_length=MAX_NAME,
        description="name of the environment variable holding the hex key",
    )
    key: str | None = Field(
        None,
        max_length=1024,
        pattern=r"^([0-9a-fA-F]{2}){16,}$",
        description="the key itself, hexadecimal, at least 16 bytes (prefer key_env)",
    )


class ScenarioFile(_Model):
    """A formflight scenario (Gao, Li & Cai, Drones 2022)."""

    name: str | None = Field(
        None,
        max_length=MAX_NAME,
        description=f"a label for the run (default: the file name; <= {MAX_NAME} characters)",
    )
    description: str | None = Field(
        None, max_length=MAX_TEXT, description=f"free text (<= {MAX_TEXT} characters)"
    )
    simulation: SimulationModel
    leader: LeaderModel
    graph: GraphModel
    formation: FormationModel
    drones: DronesModel
    gains: GainsModel
    safety: SafetyModel | None = Field(None, description="the safety radius between drones")
    swarm: SwarmModel | None = Field(None, description="settings of `formflight swarm`")


class _NoNull(GenerateJsonSchema):
    """Files cannot hold null (TOML has none; YAML nulls are rejected): leave it out."""

    def nullable_schema(self, schema: Any) -> Any:
        return self.generate_inner(schema["schema"])


def _drop_null_defaults(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {
            k: _drop_null_defaults(v) for k, v in obj.items() if not (k == "default" and v is None)
        }
    if isinstance(obj, list):
        return [_drop_null_defaults(v) for v in obj]
    return obj


def json_schema() -> dict[str, Any]:
    """The JSON Schema of scenario files (written to ``docs/scenario.schema.json``)."""
    schema = ScenarioFile.model_json_schema(schema_generator=_NoNull)
    schema = _drop_null_defaults(schema)
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "$id": "https://formflight.example/scenario.schema.json",
        **schema,
    }


def json_schema_text() -> str:
    """:func:`json_schema` as the text of ``docs/scenario.schema.json``."""
    return json.dumps(json_schema(), indent=2, sort_keys=True) + "\n"
