"""Scenario files: TOML or YAML, one schema, turned into a validated :class:`Scenario`.

Reading goes in three steps, each of which reports the first problems it finds as a
:class:`ScenarioError` naming the file, the dotted field path (``graph.edges[3]``) and what
would be valid:

1. :func:`read_document`: the file's syntax (TOML by ``tomllib``, YAML by a safe loader that
   also rejects duplicate keys) into plain data;
2. :func:`parse_document`: the schema (the pydantic models below, published as
   ``docs/scenario.schema.json``: unknown keys with a "did you mean", missing keys, types,
   non-finite numbers, ranges), then sizes, per-drone lists, graphs and shapes into a
   :class:`ScenarioSpec` of plain arrays;
3. :meth:`ScenarioSpec.scenario`: the problem's standing assumptions (a spanning tree from
   the leader, no decaying leader modes, ``rank(Gamma_i^o) = 3``), then the core objects.

``formflight check`` stops after step 2 so that it can report every condition with its
numbers (:mod:`formflight.checks`); ``formflight run`` needs all three.
"""

from __future__ import annotations

import difflib
import json
import math
import re
import tomllib
import types
import typing
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, SkipValidation, ValidationError
from pydantic.json_schema import GenerateJsonSchema

from ..core.graph import Graph
from ..core.leader import DECAY_TOL, Leader
from ..core.leader_spec import LeaderSpec, Sinusoid, closed_form_if_needed
from ..core.plant import RANK_TOL, Plant
from ..errors import ScenarioError
from . import generators as gen
from .model import INTEGRATORS, Gains, Scenario, SimulationSettings

# ---------------------------------------------------------------------------------------
# The schema
# ---------------------------------------------------------------------------------------

_CONFIG = ConfigDict(strict=True, extra="forbid", allow_inf_nan=False)
#: Limits that keep a file from asking for more than the scheme can sensibly compute.
MAX_DRONES = 2000
MAX_DEGREE = 12
MAX_SINUSOIDS = 16
MAX_OMEGA = 1e4
MAX_ABS = 1e12

Number = float
Vec3 = tuple[float, float, float]
Mat3 = tuple[Vec3, Vec3, Vec3]
#: A 3x3 matrix per drone: ``c`` (c I3 for every drone), one 3x3 matrix for every drone,
#: or a list with one entry (a number or a 3x3 matrix) per drone.
PerDroneMatrix = float | Mat3 | list[float | Mat3]


class _Model(BaseModel):
    model_config = _CONFIG


class SimulationModel(_Model):
    """How to integrate the closed loop."""

    duration: float = Field(gt=0, description="simulated horizon in s (> 0)")
    sample_interval: float = Field(gt=0, description="interval between saved samples in s (> 0)")
    rtol: float = Field(gt=0, description="relative tolerance of the integrator (> 0)")
    atol: float = Field(gt=0, description="absolute tolerance of the integrator (> 0)")
    method: Literal["DOP853", "RK45", "Radau", "BDF", "LSODA"] = Field(
        "DOP853", description="scipy solve_ivp integrator"
    )
    riccati: Literal["fast", "reference"] = Field(
        "fast", description="Riccati path: 'fast' (batched, structured) or 'reference' (scipy)"
    )
    mode: Literal["continuous", "sampled"] = Field(
        "continuous", description="continuous closed loop, or sampled-data controllers"
    )
    rate_hz: float = Field(100.0, gt=0, description="sampled mode: controller rate in Hz (> 0)")
    gain_tolerance: float = Field(
        1e-4, ge=0, description="sampled mode: refresh a drone's gains when alpha moved more"
    )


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
    name: str | None = Field(None, description="a label for the leader")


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
    seed: int | None = Field(None, description="random: seed of the generator")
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


class _ShapeParams(_Model):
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
    seed: int | None = Field(None, description="seed of the jitter (needed when jitter > 0)")


class ShapeModel(_ShapeParams):
    """Points in a named shape (used for initial positions)."""

    shape: ShapeName = Field(description="wedge (or v), line, ring or grid")


class FormationModel(_ShapeParams):
    """Formation offsets ``p_fi``: explicit ``offsets`` or a named ``shape``."""

    offsets: SkipValidation[list[Vec3]] | None = Field(
        None, description="one [x, y, z] offset per drone, in m"
    )
    shape: ShapeName | None = Field(None, description="wedge (or v), line, ring or grid")


class RandomMatrixModel(_Model):
    """Per-drone random uncertainty matrices, drawn with a seed."""

    distribution: Literal["uniform", "normal"] = Field(description="uniform or normal")
    seed: int = Field(description="seed of the draw")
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


class SwarmModel(_Model):
    """``formflight swarm``: where the per-swarm HMAC key comes from (optional table)."""

    key_env: str | None = Field(
        None, min_length=1, description="name of the environment variable holding the hex key"
    )
    key: str | None = Field(
        None,
        pattern=r"^([0-9a-fA-F]{2}){16,}$",
        description="the key itself, hexadecimal, at least 16 bytes (prefer key_env)",
    )


class ScenarioFile(_Model):
    """A formflight scenario (Gao, Li & Cai, Drones 2022)."""

    name: str | None = Field(None, description="a label for the run (default: the file name)")
    description: str | None = Field(None, description="free text")
    simulation: SimulationModel
    leader: LeaderModel
    graph: GraphModel
    formation: FormationModel
    drones: DronesModel
    gains: GainsModel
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
    return json.dumps(json_schema(), indent=2, sort_keys=True) + "\n"


# ---------------------------------------------------------------------------------------
# Step 1: syntax
# ---------------------------------------------------------------------------------------


class _StrictYamlLoader(yaml.SafeLoader):
    """A safe loader that rejects duplicate keys instead of keeping the last one, and reads
    ``1e-8`` as a number (YAML 1.1 wants ``1.0e-8``)."""


_StrictYamlLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(
        r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
        |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
        |\.[0-9_]+(?:[eE][-+][0-9]+)?
        |[-+]?\.(?:inf|Inf|INF)
        |\.(?:nan|NaN|NAN))$""",
        re.X,
    ),
    list("-+0123456789."),
)


def _construct_mapping(loader: yaml.SafeLoader, node: yaml.MappingNode) -> dict[Any, Any]:
    loader.flatten_mapping(node)
    out: dict[Any, Any] = {}
    for key_node, value_node in node.value:
        key = loader.construct_object(key_node, deep=True)
        if key in out:
            mark = key_node.start_mark
            raise yaml.constructor.ConstructorError(
                None, None, f"duplicate key {key!r} (line {mark.line + 1})", mark
            )
        out[key] = loader.construct_object(value_node, deep=True)
    return out


_StrictYamlLoader.add_constructor(
    yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_mapping
)

FORMATS = {".toml": "toml", ".yaml": "yaml", ".yml": "yaml"}


def read_document(path: str | Path) -> dict[str, Any]:
    """The file's contents as plain data (dicts, lists, numbers, strings, booleans)."""
    p = Path(path)
    src = str(path)
    fmt = FORMATS.get(p.suffix.lower())
    if fmt is None:
        raise ScenarioError(
            "file", f"unknown file type {p.suffix!r}; use .toml, .yaml or .yml", src
        )
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ScenarioError("file", "no such file", src) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError("file", f"cannot be read ({exc})", src) from None
    return parse_text(text, fmt, src)


def parse_text(text: str, fmt: str, source: str | None = None) -> dict[str, Any]:
    """Parse TOML (``fmt="toml"``) or YAML text into plain data."""
    if fmt == "toml":
        try:
            doc: Any = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise ScenarioError("TOML syntax", str(exc), source) from None
    else:
        try:
            doc = yaml.load(text, Loader=_StrictYamlLoader)  # a SafeLoader
        except yaml.YAMLError as exc:
            mark = getattr(exc, "problem_mark", None)
            where = f" (line {mark.line + 1}, column {mark.column + 1})" if mark else ""
            problem = getattr(exc, "problem", None) or str(exc)
            raise ScenarioError("YAML syntax", f"{problem}{where}", source) from None
    if not isinstance(doc, dict):
        raise ScenarioError(
            "file", "must hold a table of sections (simulation, leader, graph, ...)", source
        )
    _reject_nulls_and_odd_keys(doc, "", source)
    return doc


def _join(path: str, key: str | int) -> str:
    if isinstance(key, int):
        return f"{path}[{key}]"
    return f"{path}.{key}" if path else key


def _reject_nulls_and_odd_keys(obj: Any, path: str, source: str | None) -> None:
    if obj is None:
        raise ScenarioError(
            path or "file", "is empty (null); give a value or remove the key", source
        )
    if isinstance(obj, dict):
        for k, v in obj.items():
            if not isinstance(k, str):
                raise ScenarioError(_join(path, str(k)), f"keys must be names, got {k!r}", source)
            _reject_nulls_and_odd_keys(v, _join(path, k), source)
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            _reject_nulls_and_odd_keys(v, _join(path, i), source)
    elif isinstance(obj, int | float) and not isinstance(obj, bool):
        if math.isfinite(obj) and abs(obj) > MAX_ABS:
            raise ScenarioError(
                path or "file",
                f"{obj:g} is too large: every number must be within +/-{MAX_ABS:g}",
                source,
            )


# ---------------------------------------------------------------------------------------
# Step 2a: the schema, with pydantic's errors in our words
# ---------------------------------------------------------------------------------------


def _unwrap(annotation: Any) -> Any:
    """Strip ``Optional``, ``Annotated`` (SkipValidation) and unions to the model type."""
    while True:
        origin = typing.get_origin(annotation)
        if origin is typing.Annotated:
            annotation = typing.get_args(annotation)[0]
        elif origin in (typing.Union, types.UnionType):
            args = [a for a in typing.get_args(annotation) if a is not type(None)]
            models = [a for a in args if isinstance(a, type) and issubclass(a, BaseModel)]
            lists = [a for a in args if typing.get_origin(a) is list]
            if len(args) == 1:
                annotation = args[0]
            elif models:
                annotation = models[0]
            elif lists:
                annotation = lists[0]
            else:
                return annotation
        else:
            return annotation


def _walk(model: type[BaseModel], loc: Sequence[str | int]) -> tuple[Any, Any]:
    """``(container type, FieldInfo of the last named field)`` at ``loc``."""
    cur: Any = model
    info = None
    for item in loc:
        cur = _unwrap(cur)
        if isinstance(item, int):
            args = typing.get_args(cur)
            cur = args[0] if typing.get_origin(cur) is list and args else None
        elif isinstance(cur, type) and issubclass(cur, BaseModel) and item in cur.model_fields:
            info = cur.model_fields[item]
            cur = info.annotation
        else:
            return None, info
    return _unwrap(cur), info


def _path(loc: Sequence[str | int]) -> str:
    out = ""
    for item in loc:
        out = _join(out, item)
    return out


def _shown(value: Any) -> str:
    if isinstance(value, bool):
        return f"{str(value).lower()} (a boolean)"
    if isinstance(value, str):
        return f"{value!r} (a string)"
    if isinstance(value, dict):
        return "a table"
    if isinstance(value, list):
        return f"a list of {len(value)}"
    if isinstance(value, int | float):
        return f"{value!r}"
    return f"{value!r} (a {type(value).__name__})"


_WANTED = {
    "float_type": "a number",
    "int_type": "an integer",
    "string_type": "a string",
    "bool_type": "true or false",
    "list_type": "a list",
    "model_type": "a table",
    "model_attributes_type": "a table",
    "dict_type": "a table",
}


def suggest(word: str, choices: Sequence[str]) -> str:
    """``"; did you mean 'x'?"`` when a choice is close to ``word``, else ``""``."""
    close = difflib.get_close_matches(word, list(choices), n=1, cutoff=0.6)
    if not close:
        lowered = {c.lower(): c for c in choices}
        if word.lower() in lowered:
            close = [lowered[word.lower()]]
    return f"; did you mean {close[0]!r}?" if close else ""


def _message(err: Any, model: type[BaseModel]) -> tuple[str, str]:
    loc = tuple(err["loc"])
    kind = err["type"]
    path = _path(loc)
    if kind == "extra_forbidden":
        parent, _ = _walk(model, loc[:-1])
        keys = (
            list(parent.model_fields)
            if isinstance(parent, type) and issubclass(parent, BaseModel)
            else []
        )
        key = str(loc[-1])
        hint = suggest(key, keys)
        valid = f" (valid keys here: {', '.join(keys)})" if keys else ""
        return path, f"unknown key {key!r}{hint}{valid}"
    _, info = _walk(model, loc)
    desc = f" -- {info.description}" if info is not None and info.description else ""
    value = err.get("input")
    if kind == "missing":
        return path, f"is required but missing{desc}"
    if kind in _WANTED:
        hint = ""
        if kind in ("float_type", "int_type") and isinstance(value, str):
            try:
                float(value)
                hint = " (write the number without quotes)"
            except ValueError:
                pass
        return path, f"must be {_WANTED[kind]}, got {_shown(value)}{hint}{desc}"
    if kind == "finite_number":
        return path, f"must be a finite number, got {value!r}"
    if kind in ("greater_than", "greater_than_equal", "less_than", "less_than_equal"):
        op = {
            "greater_than": ">",
            "greater_than_equal": ">=",
            "less_than": "<",
            "less_than_equal": "<=",
        }[kind]
        bound = next(iter(err.get("ctx", {}).values()), "?")
        return path, f"must be {op} {bound}, got {_shown(value)}"
    if kind == "too_long":
        most = err.get("ctx", {}).get("max_length", "?")
        return path, f"has too many entries (at most {most}){desc}"
    if kind == "literal_error":
        expected = str(err.get("ctx", {}).get("expected", ""))
        choices = [c.strip().strip("'") for c in expected.replace(" or ", ", ").split(",")]
        hint = suggest(str(value), choices) if isinstance(value, str) else ""
        return path, f"must be one of {expected}, got {_shown(value)}{hint}"
    return path, f"{err['msg']}{desc}"


_M = typing.TypeVar("_M", bound=BaseModel)


def validate_model(model: type[_M], data: Any, prefix: str = "", source: str | None = None) -> _M:
    """``model.model_validate(data)`` with every error as one :class:`ScenarioError`."""
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        errors = sorted(exc.errors(), key=lambda e: e["type"] != "extra_forbidden")
        msgs = []
        for e in errors:
            path, msg = _message(e, model)
            full = (
                path
                if not prefix
                else (
                    f"{prefix}{path}"
                    if path.startswith("[")
                    else _join(prefix, path)
                    if path
                    else prefix
                )
            )
            msgs.append((full, msg))
        first_path, first_msg = msgs[0]
        more = [f"{p}: {m}" for p, m in msgs[1:6]]
        if len(msgs) > 6:
            more.append(f"... and {len(msgs) - 6} more")
        text = first_msg + ("".join(f"\n  also {m}" for m in more) if more else "")
        raise ScenarioError(first_path, text, source) from None


# ---------------------------------------------------------------------------------------
# Step 2b: values the schema cannot check alone
# ---------------------------------------------------------------------------------------


@dataclass
class _Ctx:
    source: str | None

    def error(self, path: str, message: str) -> ScenarioError:
        return ScenarioError(path, message, self.source)


def _is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _num(ctx: _Ctx, v: Any, path: str, what: str = "a number") -> float:
    if not _is_number(v):
        raise ctx.error(path, f"must be {what}, got {_shown(v)}")
    x = float(v)
    if not math.isfinite(x):
        raise ctx.error(path, f"must be a finite number, got {v!r}")
    return x


def _vec3(ctx: _Ctx, v: Any, path: str, what: str = "3 numbers [x, y, z]") -> np.ndarray:
    if not isinstance(v, list):
        raise ctx.error(path, f"must be {what}, got {_shown(v)}")
    if len(v) != 3:
        raise ctx.error(path, f"has {len(v)} numbers; must be {what}")
    return np.array([_num(ctx, x, _join(path, i)) for i, x in enumerate(v)])


def _mat3(ctx: _Ctx, v: Any, path: str) -> np.ndarray:
    if not isinstance(v, list) or len(v) != 3:
        got = f"has {len(v)} rows" if isinstance(v, list) else f"got {_shown(v)}"
        raise ctx.error(path, f"must be a 3x3 matrix (3 rows of 3 numbers); {got}")
    return np.stack(
        [_vec3(ctx, row, _join(path, i), "a row of 3 numbers") for i, row in enumerate(v)]
    )


def _matrix(ctx: _Ctx, v: Any, path: str) -> np.ndarray:
    """A general 2-D matrix of finite numbers (rows of equal length)."""
    if not isinstance(v, list) or not v:
        raise ctx.error(path, f"must be a non-empty list of rows of numbers, got {_shown(v)}")
    rows = []
    for i, row in enumerate(v):
        if not isinstance(row, list):
            raise ctx.error(_join(path, i), f"must be a row (a list of numbers), got {_shown(row)}")
        if len(row) != len(v[0]):
            raise ctx.error(_join(path, i), f"has {len(row)} numbers but row 0 has {len(v[0])}")
        rows.append([_num(ctx, x, _join(_join(path, i), j)) for j, x in enumerate(row)])
    return np.array(rows, dtype=float)


def _vector(ctx: _Ctx, v: Any, path: str) -> np.ndarray:
    if not isinstance(v, list) or not v:
        raise ctx.error(path, f"must be a non-empty list of numbers, got {_shown(v)}")
    return np.array([_num(ctx, x, _join(path, i)) for i, x in enumerate(v)])


_MATRIX_FORMS = (
    "a number c (meaning c I3 for every drone), a 3x3 matrix for every drone, or a list "
    "with one entry per drone ({n}), each a number or a 3x3 matrix"
)


def _per_drone_matrix(ctx: _Ctx, v: Any, path: str, n: int) -> tuple[np.ndarray, bool]:
    """``(N, 3, 3)`` stack and whether the value was per drone (a list of N entries)."""
    forms = _MATRIX_FORMS.format(n=n)
    if _is_number(v):
        return np.broadcast_to(_num(ctx, v, path) * np.eye(3), (n, 3, 3)).copy(), False
    if not isinstance(v, list):
        raise ctx.error(path, f"must be {forms}; got {_shown(v)}")
    is_row = [isinstance(x, list) and all(_is_number(y) for y in x) for x in v]
    if v and all(is_row) and not any(_is_number(x) for x in v):
        return np.broadcast_to(_mat3(ctx, v, path), (n, 3, 3)).copy(), False
    if len(v) != n:
        raise ctx.error(
            path,
            f"has {len(v)} entries; a per-drone list needs one per drone "
            f"(drones.count = {n}). Valid: "
            f"{forms}",
        )
    out = np.empty((n, 3, 3))
    for i, x in enumerate(v):
        p = _join(path, i)
        out[i] = _num(ctx, x, p) * np.eye(3) if _is_number(x) else _mat3(ctx, x, p)
    return out, True


def _random_matrices(ctx: _Ctx, v: dict[str, Any], path: str, n: int) -> np.ndarray:
    m = validate_model(RandomMatrixModel, v, path, ctx.source)
    given = m.model_fields_set
    if m.distribution == "uniform":
        for key in ("mean", "std"):
            if key in given:
                raise ctx.error(_join(path, key), "applies to distribution 'normal' only")
        for key in ("low", "high"):
            if key not in given:
                raise ctx.error(_join(path, key), "is required for distribution 'uniform'")
        assert m.low is not None and m.high is not None
        if not m.high > m.low:
            raise ctx.error(_join(path, "high"), f"must be > low ({m.low:g}), got {m.high:g}")
    else:
        for key in ("low", "high"):
            if key in given:
                raise ctx.error(_join(path, key), "applies to distribution 'uniform' only")
        if "std" not in given:
            raise ctx.error(_join(path, "std"), "is required for distribution 'normal'")
    rng = np.random.default_rng(m.seed)
    size = {"scalar": (n,), "diagonal": (n, 3), "full": (n, 3, 3)}[m.structure]
    if m.low is not None and m.high is not None:
        draw = rng.uniform(m.low, m.high, size=size)
    else:
        draw = rng.normal(m.mean or 0.0, m.std or 0.0, size=size)
    if m.structure == "scalar":
        return draw[:, None, None] * np.eye(3)
    if m.structure == "diagonal":
        return draw[:, :, None] * np.eye(3)
    return np.asarray(draw)


def _uncertainty(ctx: _Ctx, v: Any, path: str, n: int) -> tuple[np.ndarray, bool]:
    if isinstance(v, dict):
        return _random_matrices(ctx, v, path, n), True
    return _per_drone_matrix(ctx, v, path, n)


def _per_drone_gain(ctx: _Ctx, v: Any, path: str, n: int) -> np.ndarray:
    if _is_number(v):
        x = _num(ctx, v, path)
        if x <= 0:
            raise ctx.error(path, f"must be > 0, got {x:g}")
        return np.full(n, x)
    if not isinstance(v, list):
        raise ctx.error(
            path, f"must be a number > 0 or a list of {n} (one per drone), got {_shown(v)}"
        )
    if len(v) != n:
        raise ctx.error(
            path,
            f"has {len(v)} entries; give one number for all drones or one "
            f"per drone (drones.count = {n})",
        )
    out = np.array([_num(ctx, x, _join(path, i)) for i, x in enumerate(v)])
    bad = np.flatnonzero(out <= 0)
    if bad.size:
        raise ctx.error(_join(path, int(bad[0])), f"must be > 0, got {out[bad[0]]:g}")
    return out


def _vectors(ctx: _Ctx, v: Any, path: str, n: int, allow_one: bool = True) -> np.ndarray:
    """``(n, 3)`` from a list of n vectors or (``allow_one``) one vector for all."""
    one = " or one [x, y, z] for all" if allow_one else ""
    if not isinstance(v, list):
        raise ctx.error(
            path, f"must be a list of {n} [x, y, z] (one per drone){one}, got {_shown(v)}"
        )
    if allow_one and len(v) == 3 and all(_is_number(x) for x in v):
        return np.broadcast_to(_vec3(ctx, v, path), (n, 3)).copy()
    if len(v) != n:
        raise ctx.error(
            path, f"has {len(v)} entries; needs one [x, y, z] per drone (drones.count = {n}){one}"
        )
    return np.stack([_vec3(ctx, x, _join(path, i)) for i, x in enumerate(v)])


_SHAPE_ONLY = {"drop": ("wedge", "v"), "radius": ("ring",), "columns": ("grid",), "axis": ("line",)}


def _shape_points(ctx: _Ctx, m: _ShapeParams, shape: str, path: str, n: int) -> np.ndarray:
    given = m.model_fields_set
    for key, shapes in _SHAPE_ONLY.items():
        if key in given and shape not in shapes:
            raise ctx.error(
                _join(path, key), f"applies to shape {' or '.join(shapes)} only, not {shape!r}"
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
            raise ctx.error(_join(path, "seed"), "is required when jitter > 0")
        pts = pts + np.random.default_rng(m.seed).uniform(-m.jitter, m.jitter, size=pts.shape)
    centre = _vec3(
        ctx, list(m.centre) if isinstance(m.centre, tuple) else m.centre, _join(path, "centre")
    )
    return np.asarray(pts + centre)


def _formation(ctx: _Ctx, m: FormationModel, n: int) -> np.ndarray:
    path = "formation"
    shape_keys = set(m.model_fields_set) - {"offsets", "shape"}
    if m.offsets is not None and m.shape is not None:
        raise ctx.error(path, "give either 'offsets' or 'shape', not both")
    if m.offsets is not None:
        if shape_keys:
            key = sorted(shape_keys)[0]
            raise ctx.error(_join(path, key), "applies to a named 'shape' only, not 'offsets'")
        return _vectors(ctx, m.offsets, _join(path, "offsets"), n, allow_one=False)
    if m.shape is None:
        raise ctx.error(
            path,
            "needs 'offsets' (one [x, y, z] per drone) or a 'shape' (wedge, v, line, ring, grid)",
        )
    return _shape_points(ctx, m, m.shape, path, n)


def _initial_positions(ctx: _Ctx, v: Any, n: int) -> np.ndarray:
    path = "drones.p_init"
    if isinstance(v, dict):
        m = validate_model(ShapeModel, v, path, ctx.source)
        return _shape_points(ctx, m, m.shape, path, n)
    return _vectors(ctx, v, path, n)


# -- leader ---------------------------------------------------------------------------------


def _leader(
    ctx: _Ctx, m: LeaderModel
) -> tuple[LeaderSpec | None, np.ndarray, np.ndarray, np.ndarray, np.ndarray | None, str]:
    """``(spec or None, S0, W0, r0, minpoly or None, name)``; not yet checked for decay."""
    explicit = [k for k in ("S0", "W0", "r0") if getattr(m, k) is not None]
    remark = [k for k in ("polynomial", "sinusoids") if getattr(m, k) is not None]
    if explicit and remark:
        raise ctx.error(
            "leader",
            f"give either a path ({' and '.join(remark)}) or the "
            f"matrices S0, W0, r0, not both (found {', '.join(explicit)})",
        )
    if explicit:
        for k in ("S0", "W0", "r0"):
            if getattr(m, k) is None:
                raise ctx.error(
                    f"leader.{k}",
                    "is required with an explicit leader (S0 q x q, W0 3 x q, r0 q numbers)",
                )
        S0 = _matrix(ctx, m.S0, "leader.S0")
        q = S0.shape[0]
        if S0.shape != (q, q):
            raise ctx.error(
                "leader.S0", f"must be square (q x q), got {S0.shape[0]} x {S0.shape[1]}"
            )
        W0 = _matrix(ctx, m.W0, "leader.W0")
        if W0.shape != (3, q):
            raise ctx.error(
                "leader.W0",
                f"must be 3 x {q} (3 rows, one column per state of "
                f"S0), got {W0.shape[0]} x {W0.shape[1]}",
            )
        r0 = _vector(ctx, m.r0, "leader.r0")
        if r0.shape != (q,):
            raise ctx.error(
                "leader.r0", f"must have {q} numbers (one per state of S0), got {r0.shape[0]}"
            )
        return None, S0, W0, r0, None, m.name or "explicit leader"
    if not remark:
        raise ctx.error(
            "leader", "needs a path ('polynomial' and/or 'sinusoids') or the matrices S0, W0 and r0"
        )
    poly = m.polynomial or PolynomialModel()
    sins: list[Sinusoid] = []
    for j, s in enumerate(m.sinusoids or []):
        path = f"leader.sinusoids[{j}]"
        if s.axis is not None:
            amp = _num(ctx, s.amplitude, _join(path, "amplitude"), "a number (with 'axis')")
            ph = _num(ctx, s.phase, _join(path, "phase"), "a number (with 'axis')")
            sins.append(Sinusoid.on_axis(s.axis, amp, s.omega, ph))
        else:
            a3 = _vec3(
                ctx,
                s.amplitude,
                _join(path, "amplitude"),
                "3 numbers [x, y, z] (or give 'axis' and one number)",
            )
            phase3 = (
                np.full(3, _num(ctx, s.phase, _join(path, "phase")))
                if _is_number(s.phase)
                else _vec3(ctx, s.phase, _join(path, "phase"), "a number or 3 numbers")
            )
            sins.append(Sinusoid(s.omega, (a3[0], a3[1], a3[2]), (phase3[0], phase3[1], phase3[2])))
    spec = LeaderSpec(
        (tuple(poly.x), tuple(poly.y), tuple(poly.z)), tuple(sins), m.name or "leader"
    )
    with np.errstate(all="ignore"):
        try:
            S0, W0, r0, alpha = spec.realisation()
        except (OverflowError, ValueError, FloatingPointError) as exc:
            raise ctx.error("leader", f"cannot be built: numbers too large ({exc})") from None
    for name, arr in (("leader.sinusoids", S0), ("leader", W0)):
        if not np.all(np.isfinite(arr)):
            raise ctx.error(
                name, "gives non-finite exosystem matrices: a coefficient or amplitude is too large"
            )
    return spec, S0, W0, r0, closed_form_if_needed(S0, alpha), spec.name


# -- graph ----------------------------------------------------------------------------------


def _node_list(ctx: _Ctx, v: Any, path: str, n: int, lo: int = 1) -> list[int]:
    if not isinstance(v, list) or not v:
        raise ctx.error(
            path, f"must be a non-empty list of drone numbers {lo}..{n}, got {_shown(v)}"
        )
    out = []
    for i, x in enumerate(v):
        if not isinstance(x, int) or isinstance(x, bool):
            raise ctx.error(
                _join(path, i), f"must be a drone number (an integer {lo}..{n}), got {_shown(x)}"
            )
        if not lo <= x <= n:
            raise ctx.error(_join(path, i), f"drone {x} is out of range {lo}..{n}")
        if x in out:
            raise ctx.error(_join(path, i), f"drone {x} is listed twice")
        out.append(x)
    return out


def _edge(ctx: _Ctx, e: Any, path: str, n: int) -> tuple[int, int, float]:
    if not isinstance(e, list) or len(e) not in (2, 3):
        raise ctx.error(path, f"must be [from, to] or [from, to, weight], got {_shown(e)}")
    nodes = []
    for j, x in enumerate(e[:2]):
        if not isinstance(x, int) or isinstance(x, bool):
            raise ctx.error(
                path,
                f"entry {j} ({('from', 'to')[j]}) must be a node number "
                f"(an integer 0..{n}; 0 is the leader), got {_shown(x)}",
            )
        if not 0 <= x <= n:
            raise ctx.error(
                path, f"node {x} is out of range 0..{n} (0 is the leader, drones 1..{n})"
            )
        nodes.append(int(x))
    src, dst = nodes
    w = _num(ctx, e[2], path, "a weight (a number > 0)") if len(e) == 3 else 1.0
    if w <= 0:
        raise ctx.error(path, f"weight {w:g} must be > 0 (leave the edge out for no link)")
    if src == dst:
        raise ctx.error(path, f"self-loop at node {src}; an edge needs two different nodes")
    if dst == 0:
        raise ctx.error(path, "edge into the leader (node 0): the leader listens to nobody")
    return src, dst, w


_GEN_ONLY = {
    "hub": ("star",),
    "k": ("knn",),
    "p": ("random",),
    "seed": ("random",),
    "tree": ("random",),
}


def _generated(
    ctx: _Ctx, m: GeneratorModel, path: str, n: int, points: np.ndarray, roots: Sequence[int]
) -> list[tuple[int, int, float]]:
    given = m.model_fields_set
    for key, kinds in _GEN_ONLY.items():
        if key in given and m.kind not in kinds:
            raise ctx.error(
                _join(path, key), f"applies to kind {' or '.join(kinds)} only, not {m.kind!r}"
            )
    nodes = (
        _node_list(ctx, m.nodes, _join(path, "nodes"), n)
        if m.nodes is not None
        else list(range(1, n + 1))
    )
    w, both = m.weight, m.bidirectional
    if m.kind == "chain":
        return gen.chain(nodes, w, both)
    if m.kind == "ring":
        return gen.ring(nodes, w, both)
    if m.kind == "star":
        hub = nodes[0] if m.hub is None else m.hub
        if hub not in nodes:
            raise ctx.error(
                _join(path, "hub"),
                f"drone {hub} is not among the nodes {nodes if m.nodes is not None else f'1..{n}'}",
            )
        return gen.star(nodes, hub, w, both)
    if m.kind == "knn":
        if m.k is None:
            raise ctx.error(_join(path, "k"), "is required for kind 'knn' (neighbours per drone)")
        if m.k > len(nodes) - 1:
            raise ctx.error(
                _join(path, "k"),
                f"must be <= {len(nodes) - 1} (the other drones of the generator), got {m.k}",
            )
        return gen.knn(nodes, points, m.k, w, both)
    for key in ("p", "seed"):
        if key not in given:
            raise ctx.error(_join(path, key), "is required for kind 'random'")
    assert m.p is not None and m.seed is not None
    return gen.random_graph(
        nodes,
        m.p,
        m.seed,
        w,
        tree=True if m.tree is None else m.tree,
        roots=[r for r in roots if r in nodes],
        bidirectional=both,
    )


def _graph(ctx: _Ctx, m: GraphModel, n: int, points: np.ndarray) -> tuple[np.ndarray, str]:
    """Adjacency (N+1, N+1) and the field to blame if Assumption 1 fails."""
    A = np.zeros((n + 1, n + 1))
    origin: dict[tuple[int, int], str] = {}

    def add(src: int, dst: int, w: float, path: str) -> None:
        if (src, dst) in origin:
            first = origin[(src, dst)]
            also = "" if first == path else f" (already made by {first})"
            raise ctx.error(path, f"duplicate edge {src} -> {dst}{also}; give each edge once")
        origin[(src, dst)] = path
        A[dst, src] = w

    if m.edges is None and m.generator is None:
        raise ctx.error(
            "graph",
            "needs 'edges' ([from, to] or [from, to, weight]; node 0 is "
            "the leader) and/or a 'generator' (chain, ring, star, knn, random)",
        )
    leader_to = (
        _node_list(ctx, m.leader_to, "graph.leader_to", n) if m.leader_to is not None else []
    )
    if m.edges is not None:
        if not isinstance(m.edges, list):
            raise ctx.error(
                "graph.edges",
                f"must be a list of [from, to] or [from, to, weight] edges, got {_shown(m.edges)}",
            )
        for k, e in enumerate(m.edges):
            path = f"graph.edges[{k}]"
            add(*_edge(ctx, e, path, n), path)
    if m.generator is not None:
        g = m.generator
        specs: list[tuple[Any, str]]
        if isinstance(g, str):
            kinds = list(typing.get_args(GeneratorKind))
            if g not in kinds:
                raise ctx.error(
                    "graph.generator",
                    f"unknown generator {g!r}{suggest(g, kinds)} (valid: {', '.join(kinds)})",
                )
            specs = [({"kind": g}, "graph.generator")]
        elif isinstance(g, dict):
            specs = [(g, "graph.generator")]
        elif isinstance(g, list):
            specs = [(x, f"graph.generator[{i}]") for i, x in enumerate(g)]
        else:
            raise ctx.error(
                "graph.generator",
                "must be a name (chain, ring, star, knn, "
                f"random), a table with 'kind', or a list of tables; got {_shown(g)}",
            )
        for data, path in specs:
            gm = validate_model(GeneratorModel, data, path, ctx.source)
            for src, dst, w in _generated(ctx, gm, path, n, points, leader_to):
                add(src, dst, w, path)
        if not leader_to and not any(s == 0 for s, _ in origin):
            raise ctx.error(
                "graph.leader_to",
                "is required with a generator: list the drones "
                "that hear the leader, e.g. leader_to = [1]",
            )
    for i, d in enumerate(leader_to):
        add(0, d, m.leader_weight, f"graph.leader_to[{i}]")
    blame = "graph.edges" if m.generator is None and m.leader_to is None else "graph"
    return A, blame


# -- the whole file ---------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class ScenarioSpec:
    """A scenario file read and checked for form, not yet for the standing assumptions."""

    name: str
    source: str | None
    settings: SimulationSettings
    leader_spec: LeaderSpec | None
    S0: np.ndarray
    W0: np.ndarray
    r0: np.ndarray
    minpoly: np.ndarray | None
    leader_name: str
    adjacency: np.ndarray
    graph_field: str
    formation: np.ndarray
    E_nom: np.ndarray
    Gamma_nom: np.ndarray
    dE: np.ndarray
    dGamma: np.ndarray
    gamma_per_drone: bool
    p_init: np.ndarray
    v_init: np.ndarray
    mu_alpha: np.ndarray
    mu_zeta: np.ndarray
    kappa: np.ndarray
    description: str = ""
    document: dict[str, Any] = field(default_factory=dict)

    @property
    def n_drones(self) -> int:
        return int(self.formation.shape[0])

    # -- the standing assumptions -----------------------------------------------------------
    def unreachable(self) -> list[int]:
        """Drones (1-based) with no directed path from the leader."""
        return unreachable(self.adjacency)

    def decaying_modes(self) -> np.ndarray:
        """Eigenvalues of ``S0`` with ``Re < 0`` (beyond the tolerance of :class:`Leader`)."""
        eig = np.linalg.eigvals(self.S0)
        scale = max(1.0, float(np.abs(eig).max(initial=0.0)))
        return np.asarray(eig[eig.real < -DECAY_TOL * scale])

    def rank_deficient(self) -> list[int]:
        """Drones (1-based) whose ``Gamma_i^o`` has rank < 3."""
        sv = np.linalg.svd(self.Gamma_nom, compute_uv=False)
        bad = sv[:, -1] <= RANK_TOL * np.maximum(sv[:, 0], 1e-300)
        return [int(i) + 1 for i in np.flatnonzero(bad)]

    def violations(self) -> list[ScenarioError]:
        """Every violated standing assumption, as the error :meth:`scenario` would raise."""
        out = []
        bad = self.unreachable()
        if bad:
            out.append(
                ScenarioError(
                    self.graph_field,
                    "Assumption 1 fails: no spanning tree rooted at the leader (node 0); drone"
                    f"{'s' if len(bad) > 1 else ''} {', '.join(map(str, bad))} "
                    f"receive{'' if len(bad) > 1 else 's'} no leader information. Add an edge "
                    "from the leader or from a reachable drone to each",
                    self.source,
                )
            )
        dec = self.decaying_modes()
        if dec.size:
            out.append(
                ScenarioError(
                    "leader.S0",
                    f"has decaying modes (eigenvalues {', '.join(f'{z:.4g}' for z in dec)} with "
                    "Re < 0); a reference signal must not decay: every eigenvalue of S0 needs "
                    "Re >= 0 (paper eq. (6))",
                    self.source,
                )
            )
        rank = self.rank_deficient()
        if rank:
            sv = np.linalg.svd(self.Gamma_nom, compute_uv=False)
            where = (
                f"drones.Gamma_nom[{rank[0] - 1}]" if self.gamma_per_drone else "drones.Gamma_nom"
            )
            out.append(
                ScenarioError(
                    where,
                    f"rank(Gamma_i^o) < 3 for drone{'s' if len(rank) > 1 else ''} "
                    f"{', '.join(map(str, rank))} (singular values "
                    f"{', '.join(f'{s:.3g}' for s in sv[rank[0] - 1])}); every drone must be fully "
                    "actuated: Gamma_i^o needs rank 3",
                    self.source,
                )
            )
        return out

    def leader(self) -> Leader:
        return Leader(self.S0, self.W0, self.r0, name=self.leader_name, minpoly=self.minpoly)

    def scenario(self) -> Scenario:
        """The validated :class:`Scenario`; raises the first standing-assumption violation."""
        bad = self.violations()
        if bad:
            raise bad[0]
        try:
            return Scenario(
                leader=self.leader(),
                graph=Graph(self.adjacency),
                formation=self.formation,
                plant=Plant(self.E_nom, self.Gamma_nom, self.dE, self.dGamma),
                p_init=self.p_init,
                v_init=self.v_init,
                gains=Gains.of(self.n_drones, self.mu_alpha, self.mu_zeta, self.kappa),
                simulation=self.settings,
                name=self.name,
            )
        except ScenarioError as exc:
            raise ScenarioError(exc.field, exc.message, self.source) from None


def unreachable(adjacency: np.ndarray) -> list[int]:
    """Drones (1-based) with no directed path from node 0 (``adjacency[i, j]``: j -> i)."""
    A = np.asarray(adjacency)
    seen = {0}
    todo = [0]
    while todo:
        j = todo.pop()
        for i in np.flatnonzero(A[:, j]):
            if int(i) not in seen:
                seen.add(int(i))
                todo.append(int(i))
    return [i for i in range(1, A.shape[0]) if i not in seen]


def parse_document(
    doc: dict[str, Any], source: str | None = None, default_name: str = "scenario"
) -> ScenarioSpec:
    """Step 2: the schema and every check of form (module docstring)."""
    ctx = _Ctx(source)
    if not isinstance(doc, dict):
        raise ctx.error("file", "must hold a table of sections (simulation, leader, graph, ...)")
    _reject_nulls_and_odd_keys(doc, "", source)
    m = validate_model(ScenarioFile, doc, "", source)
    s = m.simulation
    try:
        settings = SimulationSettings(
            duration=s.duration,
            sample_interval=s.sample_interval,
            rtol=s.rtol,
            atol=s.atol,
            method=s.method,
            riccati=s.riccati,
            mode=s.mode,
            rate_hz=s.rate_hz,
            gain_tolerance=s.gain_tolerance,
        )
    except ScenarioError as exc:
        raise ctx.error(exc.field, exc.message) from None
    n = m.drones.count
    spec, S0, W0, r0, minpoly, leader_name = _leader(ctx, m.leader)
    formation = _formation(ctx, m.formation, n)
    adjacency, graph_field = _graph(ctx, m.graph, n, formation)
    E_nom, _ = _per_drone_matrix(ctx, m.drones.E_nom, "drones.E_nom", n)
    Gamma_nom, gamma_per_drone = _per_drone_matrix(ctx, m.drones.Gamma_nom, "drones.Gamma_nom", n)
    dE, _ = _uncertainty(ctx, m.drones.dE, "drones.dE", n)
    dGamma, _ = _uncertainty(ctx, m.drones.dGamma, "drones.dGamma", n)
    p_init = _initial_positions(ctx, m.drones.p_init, n)
    v_init = _vectors(ctx, m.drones.v_init, "drones.v_init", n)
    g = m.gains
    return ScenarioSpec(
        name=m.name or default_name,
        source=source,
        settings=settings,
        leader_spec=spec,
        S0=S0,
        W0=W0,
        r0=r0,
        minpoly=minpoly,
        leader_name=leader_name,
        adjacency=adjacency,
        graph_field=graph_field,
        formation=formation,
        E_nom=E_nom,
        Gamma_nom=Gamma_nom,
        dE=dE,
        dGamma=dGamma,
        gamma_per_drone=gamma_per_drone,
        p_init=p_init,
        v_init=v_init,
        mu_alpha=_per_drone_gain(ctx, g.mu_alpha, "gains.mu_alpha", n),
        mu_zeta=_per_drone_gain(ctx, g.mu_zeta, "gains.mu_zeta", n),
        kappa=_per_drone_gain(ctx, g.kappa, "gains.kappa", n),
        description=m.description or "",
        document=doc,
    )


def load_spec(path: str | Path) -> ScenarioSpec:
    """Steps 1 and 2 for a file."""
    return parse_document(read_document(path), str(path), Path(path).stem)


def load_scenario(path: str | Path) -> Scenario:
    """A scenario file as a validated :class:`Scenario` (all three steps)."""
    return load_spec(path).scenario()


def loads_scenario(text: str, fmt: str = "toml", source: str | None = None) -> Scenario:
    """A scenario from TOML or YAML text."""
    return parse_document(parse_text(text, fmt, source), source).scenario()


__all__ = [
    "FORMATS",
    "INTEGRATORS",
    "ScenarioFile",
    "ScenarioSpec",
    "json_schema",
    "json_schema_text",
    "load_scenario",
    "load_spec",
    "loads_scenario",
    "parse_document",
    "parse_text",
    "read_document",
    "suggest",
    "unreachable",
    "validate_model",
]
