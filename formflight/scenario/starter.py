"""The commented starter scenario that ``formflight init`` writes (the paper's, gain set 1).

``STARTER_TOML`` is byte for byte ``examples/paper.toml``; ``STARTER_YAML`` is the same
scenario in YAML. Both load to exactly :func:`formflight.paper_scenario` ``(1)``.
:func:`starter` writes the name of the file it goes to into the header's commands.
"""

from pathlib import PurePath

from .settings import setting_fields

_TOML = """\
# formflight scenario: the paper's Section 5 (Gao, Li & Cai, Drones 2022), gain set 1.
#
# Five uncertain drones fly a wedge along the leader path p0(t) = (0, t, sin(0.3 t)).
# This file loads to exactly `formflight.paper_scenario(1)`.
#
#   formflight check <file>        # every condition of the paper, with the numbers
#   formflight run <file>          # fly it: results/<stem>/ (<stem>.nc, errors.*, paths.*)
#   formflight report results/<stem>/<stem>.nc     # one HTML page of the run
#   formflight animate results/<stem>/<stem>.nc    # an MP4 of the flight
#
# Units: metres, seconds, radians. Drones are numbered 1..N; node 0 is the virtual leader.
# Schema: docs/scenario.schema.json. Where a 3x3 matrix is expected a number c means c*I3;
# where one value per drone is allowed a single value applies to every drone.

name = "paper, gain set 1"

[simulation]
duration = 100.0          # s, > 0
sample_interval = 0.05    # s between saved samples
rtol = 1e-8               # integrator tolerances
atol = 1e-10
method = "DOP853"         # <integrators>
riccati = "fast"          # <riccati paths>

# The virtual leader: any path of the paper's Remark 1, per axis
#   p0(t) = c0 + c1 t + c2 t^2 + ...  +  sum of amplitude * sin(omega t + phase).
# formflight builds the minimal exosystem (S0, W0, r0) and alpha_0 itself.
# (Alternatively give the matrices: S0 = [[...]] (q x q), W0 = [[...]] (3 x q), r0 = [...].)
[leader]
name = "paper (omega = 0.3 rad/s)"

[leader.polynomial]       # coefficients c0, c1, ... per axis; a missing axis is zero
y = [0.0, 1.0]            # y(t) = t

[[leader.sinusoids]]      # repeat this table for more sinusoids
axis = "z"                # or leave out 'axis' and give amplitude = [ax, ay, az]
amplitude = 1.0
omega = 0.3               # rad/s
phase = 0.0               # rad

# Who talks to whom. Edges [from, to] or [from, to, weight]; node 0 is the leader.
# (Alternatively: generator = "chain" | "ring" | "star" | "knn" | "random", or a table
#  such as generator = { kind = "knn", k = 2 }, plus leader_to = [1] for the drones that
#  hear the leader.)
[graph]
edges = [[0, 1], [1, 2], [1, 3], [2, 3], [2, 4], [3, 5]]

# Formation offsets p_fi, one [x, y, z] per drone. (Alternatively a named shape:
#  shape = "wedge" | "v" | "line" | "ring" | "grid", spacing = 5.0, ...;
#  shape = "wedge", spacing = 5.0, drop = 1.0 gives these very offsets.)
[formation]
offsets = [[0.0, 0.0, 0.0], [-5.0, -5.0, -1.0], [5.0, -5.0, -1.0],
           [-10.0, -10.0, -2.0], [10.0, -10.0, -2.0]]

# The drones  p' = v,  v' = (E_nom + dE) v + (Gamma_nom + dGamma) u.
# The controller knows only E_nom and Gamma_nom. Each matrix entry: a number c (c*I3),
# a 3x3 matrix, or a list with one number or 3x3 matrix per drone; dE and dGamma may also
# be random draws, e.g. dE = { distribution = "uniform", low = -0.5, high = 0.5, seed = 1 }.
[drones]
count = 5
E_nom = -2.0
Gamma_nom = 1.0
dE = [1.0, 2.0, 3.0, 4.0, 5.0]        # dE_i = i * I3
dGamma = [1.0, 2.0, 3.0, 4.0, 5.0]    # dGamma_i = i * I3
p_init = [[0.0, -10.0, 10.0], [0.0, -5.0, 10.0], [0.0, 0.0, 10.0],
          [0.0, 5.0, 10.0], [0.0, 10.0, 10.0]]
v_init = [0.0, 0.0, 0.0]              # one [x, y, z] for all drones, or one per drone

# Observer gains mu_alpha, mu_zeta and controller gain kappa: a number or one per drone.
# Lemma 1 asks mu_alpha > max Re eig(S0) / min Re eig(H) and mu_zeta > 1 / min Re eig(H).
# (Gain set 2: 1.0, 10.0, 0.5; gain set 3: 1.0, 10.0, 2.0.)
[gains]
mu_alpha = 0.1
mu_zeta = 5.0
kappa = 0.5
"""

_YAML = """\
# formflight scenario: the paper's Section 5 (Gao, Li & Cai, Drones 2022), gain set 1.
#
# Five uncertain drones fly a wedge along the leader path p0(t) = (0, t, sin(0.3 t)).
# This file loads to exactly `formflight.paper_scenario(1)`.
#
#   formflight check <file>        # every condition of the paper, with the numbers
#   formflight run <file>          # fly it: results/<stem>/ (<stem>.nc, errors.*, paths.*)
#   formflight report results/<stem>/<stem>.nc     # one HTML page of the run
#   formflight animate results/<stem>/<stem>.nc    # an MP4 of the flight
#
# Units: metres, seconds, radians. Drones are numbered 1..N; node 0 is the virtual leader.
# Schema: docs/scenario.schema.json. Where a 3x3 matrix is expected a number c means c*I3;
# where one value per drone is allowed a single value applies to every drone.

name: "paper, gain set 1"

simulation:
  duration: 100.0          # s, > 0
  sample_interval: 0.05    # s between saved samples
  rtol: 1.0e-8             # integrator tolerances
  atol: 1.0e-10
  method: DOP853           # <integrators>
  riccati: fast            # <riccati paths>

# The virtual leader: any path of the paper's Remark 1, per axis
#   p0(t) = c0 + c1 t + c2 t^2 + ...  +  sum of amplitude * sin(omega t + phase).
# formflight builds the minimal exosystem (S0, W0, r0) and alpha_0 itself.
# (Alternatively give the matrices: S0 (q x q), W0 (3 x q), r0 (q numbers).)
leader:
  name: "paper (omega = 0.3 rad/s)"
  polynomial:              # coefficients c0, c1, ... per axis; a missing axis is zero
    y: [0.0, 1.0]          # y(t) = t
  sinusoids:
    - axis: z              # or leave out 'axis' and give amplitude: [ax, ay, az]
      amplitude: 1.0
      omega: 0.3           # rad/s
      phase: 0.0           # rad

# Who talks to whom. Edges [from, to] or [from, to, weight]; node 0 is the leader.
# (Alternatively: generator: chain | ring | star | knn | random, or a table such as
#  generator: {kind: knn, k: 2}, plus leader_to: [1] for the drones that hear the leader.)
graph:
  edges: [[0, 1], [1, 2], [1, 3], [2, 3], [2, 4], [3, 5]]

# Formation offsets p_fi, one [x, y, z] per drone. (Alternatively a named shape:
#  shape: wedge | v | line | ring | grid, spacing: 5.0, ...;
#  shape: wedge, spacing: 5.0, drop: 1.0 gives these very offsets.)
formation:
  offsets:
    - [0.0, 0.0, 0.0]
    - [-5.0, -5.0, -1.0]
    - [5.0, -5.0, -1.0]
    - [-10.0, -10.0, -2.0]
    - [10.0, -10.0, -2.0]

# The drones  p' = v,  v' = (E_nom + dE) v + (Gamma_nom + dGamma) u.
# The controller knows only E_nom and Gamma_nom. Each matrix entry: a number c (c*I3),
# a 3x3 matrix, or a list with one number or 3x3 matrix per drone; dE and dGamma may also
# be random draws, e.g. dE: {distribution: uniform, low: -0.5, high: 0.5, seed: 1}.
drones:
  count: 5
  E_nom: -2.0
  Gamma_nom: 1.0
  dE: [1.0, 2.0, 3.0, 4.0, 5.0]        # dE_i = i * I3
  dGamma: [1.0, 2.0, 3.0, 4.0, 5.0]    # dGamma_i = i * I3
  p_init:
    - [0.0, -10.0, 10.0]
    - [0.0, -5.0, 10.0]
    - [0.0, 0.0, 10.0]
    - [0.0, 5.0, 10.0]
    - [0.0, 10.0, 10.0]
  v_init: [0.0, 0.0, 0.0]              # one [x, y, z] for all drones, or one per drone

# Observer gains mu_alpha, mu_zeta and controller gain kappa: a number or one per drone.
# Lemma 1 asks mu_alpha > max Re eig(S0) / min Re eig(H) and mu_zeta > 1 / min Re eig(H).
# (Gain set 2: 1.0, 10.0, 0.5; gain set 3: 1.0, 10.0, 2.0.)
gains:
  mu_alpha: 0.1
  mu_zeta: 5.0
  kappa: 0.5
"""


def _filled(template: str, file: str) -> str:
    """The template with the choices of :class:`SimulationSettings` and the name of the
    file (``file``, its results under ``results/STEM``) written in."""
    choices = {f.name: " | ".join(f.choices or ()) for f in setting_fields()}
    words = {
        "<integrators>": choices["method"],
        "<riccati paths>": choices["riccati"],
        "<file>": f"{file:<14}",
        "<stem>": PurePath(file).stem,
    }
    for key, value in words.items():
        template = template.replace(key, value)
    return template


STARTER_TOML = _filled(_TOML, "paper.toml")
STARTER_YAML = _filled(_YAML, "paper.yaml")


def starter(fmt: str = "toml", file: str | None = None) -> str:
    """The starter scenario text, ``"toml"`` or ``"yaml"``, whose header names ``file``
    (the path it is written to) in its commands [default: paper.toml or paper.yaml]."""
    if file is None:
        return STARTER_YAML if fmt == "yaml" else STARTER_TOML
    return _filled(_YAML if fmt == "yaml" else _TOML, file)
