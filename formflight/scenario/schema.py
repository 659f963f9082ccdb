"""The schema of scenario files: pydantic models, published as ``docs/scenario.schema.json``.

The models check what a schema can (unknown and missing keys, types, finite numbers,
ranges, choices); the fields marked ``SkipValidation`` take several forms whose sizes
depend on ``drones.count`` and are checked by :mod:`formflight.scenario.values`. The
``[simulation]`` table is derived from :class:`~formflight.scenario.settings.SimulationSettings`.
"""

from __future__ import annotations

import json
from typing import TYPE_CHECKING, Annotated, Any, Literal

from pydantic import AfterValidator, BaseModel, Field, SkipValidation, create_model
from pydantic.json_schema import GenerateJsonSchema

from ..errors import control_character
from .model import MAX_NAME, SAFETY_RADIUS_DOC
from .network_schema import NetworkFileModel
from .settings import setting_fields
from .shape_schema import FormationModel as FormationModel  # (re-exported: shapes)
from .shape_schema import ShapeModel as ShapeModel
from .shape_schema import ShapeName as ShapeName
from .shape_schema import ShapeParams as ShapeParams
from .shape_schema import StrictModel as _Model

#: Limits that keep a file from asking for more than the scheme can sensibly compute.
#: ``MAX_DRONES``: the largest swarm a file may describe, the one limit on ``drones.count``
#: (docs/scenario-files.md). It keeps reading a file bounded: the ``random`` and
#: ``knn`` graph generators visit every ordered pair of drones, O(N^2) (about 2 s at
#: 10,000 drones here), while ``formflight check`` is near O(N + E) (sparse graph, spectra
#: by components: under 1 s at 10,000). Larger swarms fly from Python (the engines take
#: 100,000 drones: benchmarks/sampled_scale.py).
MAX_DRONES = 10_000
#: The most edges a file's ``[graph]`` may make (explicit, generated and the leader's), a
#: hundred per drone at ``MAX_DRONES``: bounded from the generators' parameters before any
#: edge is made (a ``random`` graph of ``p = 1`` over 10,000 drones would be 1e8 edges).
MAX_EDGES = 1_000_000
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


def _printable(text: str) -> str:
    bad = control_character(text)
    if bad is not None:
        raise ValueError(f"contains the control character {bad}; use printable characters")
    return text


#: a string printed on terminals and into files: no control characters (a NUL, an escape
#: sequence or a carriage return would break the files or forge terminal lines)
Printable = Annotated[str, AfterValidator(_printable)]


def _simulation_model() -> type[BaseModel]:
    """The ``[simulation]`` table: one key per field of ``SimulationSettings``."""
    keys: dict[str, Any] = {}
    for f in setting_fields():
        s = f.setting
        kind: Any = bool if f.switch else float if f.choices is None else Literal[f.choices]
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
    name: Printable | None = Field(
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
    With RotorPy vehicles (``[plant]``) the true dynamics are the vehicle's: ``dE, dGamma``
    do not apply and ``E_nom, Gamma_nom`` default to the vehicle's nominal model.
    """

    count: int = Field(ge=1, le=MAX_DRONES, description=f"number of drones N (1..{MAX_DRONES})")
    E_nom: SkipValidation[PerDroneMatrix] | None = Field(
        None, description="nominal damping E_i^o (1/s); required for the double integrator"
    )
    Gamma_nom: SkipValidation[PerDroneMatrix] | None = Field(
        None,
        description="nominal input gain Gamma_i^o (rank 3); required for the double integrator",
    )
    dE: SkipValidation[PerDroneMatrix | RandomMatrixModel] | None = Field(
        None,
        description="uncertainty of E_i (true minus nominal), or a random draw; "
        "required for the double integrator",
    )
    dGamma: SkipValidation[PerDroneMatrix | RandomMatrixModel] | None = Field(
        None,
        description="uncertainty of Gamma_i, or a random draw; required for the double integrator",
    )
    u_max: SkipValidation[float | list[float]] | None = Field(
        None,
        description="actuator limit of the double integrator in m/s^2 (> 0): a number "
        "or one per drone; none by default",
    )
    u_limit: Literal["norm", "axis"] = Field(
        "norm", description="u_max bounds the command's norm (direction kept) or each axis"
    )
    anti_windup: Literal["none", "conditional"] = Field(
        "none",
        description="conditional: stop integrating the internal model while the "
        "drone's command is at its limit",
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


class WindModel(_Model):
    """RotorPy's wind on every drone (world frame, m/s)."""

    kind: Literal["constant", "sinusoid", "dryden"] = Field(
        description="constant, sinusoid or dryden (gusts)"
    )
    velocity: list[float] | None = Field(
        None, min_length=3, max_length=3, description="constant: the wind; dryden: its mean"
    )
    amplitude: list[float] | None = Field(
        None, min_length=3, max_length=3, description="sinusoid: amplitude per axis"
    )
    frequency: list[float] | None = Field(
        None, min_length=3, max_length=3, description="sinusoid: frequency per axis, Hz (>= 0)"
    )
    phase: list[float] | None = Field(
        None, min_length=3, max_length=3, description="sinusoid: phase per axis, s"
    )
    sigma: list[float] | None = Field(
        None, min_length=3, max_length=3, description="dryden: gust intensity per axis (>= 0)"
    )
    altitude: float | None = Field(None, gt=0, le=1e4, description="dryden: altitude, m")
    seed: int | None = Field(
        None, ge=0, le=2**32 - 1025, description="dryden: drone i draws from seed + i - 1"
    )


class PlantFileModel(_Model):
    """The true plant: the paper's double integrators, or RotorPy quadrotors."""

    model: Literal["double-integrator", "rotorpy"] = Field(
        "double-integrator", description="double-integrator (default) or rotorpy"
    )
    vehicle: str | None = Field(
        None,
        min_length=1,
        max_length=MAX_NAME,
        description="rotorpy: crazyflie (default), hummingbird, or a parameter file",
    )
    command: Literal["cmd_acc", "cmd_motor_speeds"] | None = Field(
        None, description="rotorpy: cmd_motor_speeds (SE3 controller, default) or cmd_acc"
    )
    physics_step: float | None = Field(
        None, gt=0, le=0.05, description="rotorpy: physics step in s (default 0.002)"
    )
    aero: bool | None = Field(None, description="rotorpy: aerodynamic drag (default true)")
    wind: WindModel | None = Field(None, description="rotorpy: the wind")
    fleet: Literal["auto", "rotorpy", "batched"] | None = Field(
        None,
        description="rotorpy: batched (all vehicles in one compiled RK4 kernel), rotorpy "
        "(one at a time through RotorPy's own step, the reference) or auto (default: "
        "batched from 10 vehicles on)",
    )
    command_limit: Literal["none", "vehicle"] | None = Field(
        None,
        description="rotorpy: vehicle (keep the law's command within the collective thrust "
        "and tilt the vehicle flies with attitude authority to spare) or none (default)",
    )


class SafetyModel(_Model):
    """Separation between drones (optional table; owner: ``scenario.model.Safety``)."""

    radius: float = Field(0.0, ge=0, description=SAFETY_RADIUS_DOC)
    filter: Literal["none", "barrier"] = Field(
        "none",
        description="barrier: each drone filters the law's command to keep the radius from "
        "every drone it senses (sampled mode); none (default): the commands fly as they are",
    )
    sensing_radius: float | None = Field(
        None, gt=0, le=1e6, description="m: a drone avoids the drones within it (default 5 radii)"
    )
    gain: float | None = Field(
        None, gt=0, le=1e6, description="1/s: the barrier's gain, dh/dt >= -gain h (default 4)"
    )
    braking: float | None = Field(
        None,
        gt=0,
        le=1e6,
        description="m/s^2: the deceleration the barrier assumes (default half the smallest "
        "u_max, or 2 without limits)",
    )
    vertical_stretch: float | None = Field(
        None, ge=1, le=100, description="the keep-out ellipsoid's height in radii (>= 1; 1)"
    )
    accel_margin: float | None = Field(
        None,
        ge=0,
        le=1e6,
        description="m/s^2: the nominal model's acceleration error the barrier holds against",
    )
    max_speed: float | Literal["auto"] | None = Field(
        None,
        description='m/s: a speed barrier; "auto": the largest speed at which two drones first '
        "sensed head on still stop apart (default: none)",
    )
    neighbours: Literal["sensed", "links"] | None = Field(
        None,
        description='how a drone knows the others\' states: "sensed" onboard as they are, or '
        '"links": received over the [network] links, late or lost (default "sensed")',
    )
    neighbour_accel: float | None = Field(
        None,
        gt=0,
        le=1e6,
        description='m/s^2: with neighbours = "links", the largest acceleration a drone assumes '
        "of the others (default twice the largest |Gamma_nom| u_max)",
    )
    conditioning: Literal["none", "back_calculation"] | None = Field(
        None,
        description="the law's internal model while the filter changes its command: "
        '"back_calculation" (given the error that would have made the law command what was '
        'applied: no wind-up, no deadlock of law and filter) or "none" (as drones.anti_windup '
        "says; default)",
    )


class SwarmHostModel(_Model):
    """One machine of a swarm across machines and the nodes its launcher runs."""

    name: str = Field(
        min_length=1, max_length=MAX_NAME, description="the host (`formflight swarm --host NAME`)"
    )
    nodes: str = Field(
        min_length=1,
        max_length=10_000,
        description="the nodes it runs: drone numbers and ranges, `leader`, `plant` "
        "(e.g. `leader,plant,1-10`)",
    )


class SwarmModel(_Model):
    """``formflight swarm``: where the per-swarm HMAC key comes from, and (across machines)
    the routers and the hosts (optional table)."""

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
    routers: list[str] = Field(
        default_factory=list,
        max_length=64,
        description="Zenoh router endpoints `tcp/HOST:PORT` the nodes connect to as clients "
        "(a swarm across machines)",
    )
    hosts: list[SwarmHostModel] = Field(
        default_factory=list,
        max_length=MAX_DRONES + 2,
        description="which machine runs which nodes; each node on exactly one host",
    )


class ScenarioFile(_Model):
    """A formflight scenario (Gao, Li & Cai, Drones 2022)."""

    name: Printable | None = Field(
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
    network: NetworkFileModel | None = Field(
        None, description="unreliable links (sampled mode only)"
    )
    plant: PlantFileModel | None = Field(
        None, description="the true plant (default: the double integrator)"
    )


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
