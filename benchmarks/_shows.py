"""The show scenarios the show benchmarks and ``tests/test_shows.py`` share (issue 27).

``small_show``: a few drones hovering behind a leader, at rest at their slots, through
the schedule ``entries`` (``ENTRIES``: a ring, then a line given inline, turned and
moved; ``ring_then_line``: a ring and a named line). ``big_show``: ``n`` drones from a
ground grid through a sphere, a wall and a cube lattice and back, the safety filter on,
as double integrators with a 6 m/s^2 limit or as RotorPy Crazyflies (``vehicle``).
``reassigned``, ``planned``, ``flown``: the same shapes handed out another way, the
plan's and the flight's path lengths. Not part of the library API.
"""

from __future__ import annotations

import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np
import xarray as xr

from formflight.scenario.build import load_scenario, loads_scenario
from formflight.scenario.model import Scenario

SMALL = """
name = "show"
[simulation]
duration = {duration}
mode = "sampled"
rate_hz = 50.0
sample_interval = {sample_interval}
model_start = "slot"
[leader]
[leader.polynomial]
x = [0.0]
y = [0.0]
z = [{height}]
[graph]
generator = {{ kind = "knn", k = {knn} }}
leader_to = [{leader_to}]
[formation]
shape = "grid"
spacing = 3.0
assign = "{assign}"
{entries}
[drones]
count = {n}
E_nom = -1.0
Gamma_nom = 1.0
dE = {dE}
dGamma = {dGamma}
p_init = {{ shape = "grid", spacing = 3.0, centre = [0, 0, {height}] }}
v_init = [0.0, 0.0, 0.0]
[gains]
mu_alpha = 1.0
mu_zeta = 3.0
kappa = 1.0
"""

#: a ring of 4 m over 4 s from 3 s, then 4 inline points in a line, turned by 90 degrees
#: about z and lifted 1 m, over 3 s from 8 s (for 4 drones)
ENTRIES = """
[[formation.schedule]]
t = 3.0
transition = 4.0
shape = "ring"
radius = 4.0
[[formation.schedule]]
t = 8.0
transition = 3.0
offsets = [[0, 0, 0], [3, 0, 0], [6, 0, 0], [9, 0, 0]]
rotation = 90
centre = [0, 0, 1]
"""


def ring_then_line(transition: float, radius: float) -> str:
    """Schedule entries: a ring of ``radius`` m from 4 s, then a line 2 m apart 6 s after
    the ring is reached, each over ``transition`` s."""
    return f"""
[[formation.schedule]]
t = 4.0
transition = {transition}
shape = "ring"
radius = {radius}
[[formation.schedule]]
t = {4.0 + transition + 6.0}
transition = {transition}
shape = "line"
spacing = 2.0
"""


def small_show_text(
    entries: str = ENTRIES,
    assign: str = "index",
    n: int = 4,
    knn: int = 2,
    leaders: int = 2,
    duration: float = 16.0,
    sample_interval: float = 0.1,
    height: float = 5.0,
    dE: float = 0.0,
    dGamma: float = 0.0,
) -> str:
    """The TOML of ``n`` drones on a 3 m grid at ``height`` m behind a hovering leader
    (drones 1..``leaders`` hear it, each drone its ``knn`` nearest), sampled at 50 Hz,
    flying ``entries`` with ``assign``; model error ``dE``, ``dGamma`` (times I3)."""
    return SMALL.format(
        entries=entries, assign=assign, n=n, knn=knn, duration=duration,
        sample_interval=sample_interval, height=height, dE=dE, dGamma=dGamma,
        leader_to=", ".join(str(i) for i in range(1, leaders + 1)),
    )  # fmt: skip


def small_show(entries: str = ENTRIES, assign: str = "index", **kw: float) -> Scenario:
    """:func:`small_show_text` as a scenario."""
    return loads_scenario(small_show_text(entries, assign, **kw))  # type: ignore[arg-type]


BIG = """
name = "show of {n}{what}"
[simulation]
duration = {duration}
mode = "sampled"
rate_hz = {rate}
sample_interval = 0.5
model_start = "slot"
[leader]
[leader.polynomial]
x = [0.0]
y = [0.0]
z = [0.0]
[graph]
generator = {{ kind = "knn", k = 4 }}
leader_to = [{leaders}]
[formation]
shape = "grid"
spacing = 2.5
columns = {columns}
assign = "optimal"
{entries}
[drones]
count = {n}
{model}
anti_windup = "conditional"
p_init = {{ shape = "grid", spacing = 2.5, columns = {columns} }}
v_init = [0.0, 0.0, 0.0]
[gains]
mu_alpha = 1.0
mu_zeta = 6.0
kappa = 1.0
[safety]
radius = 0.5
filter = "barrier"
{safety}
{plant}
"""

#: double integrators: uncertain, with a command limit
DOUBLE_INTEGRATORS = """E_nom = -0.2
Gamma_nom = 1.0
dE = 0.05
dGamma = 0.1
u_max = 6.0"""

#: RotorPy Crazyflies (the batched fleet, no wind): the nominal drag as a multiple of I3
#: (three 7x7 Riccati equations instead of one 21x21, docs/quadrotors.md) and the
#: vehicle's command limit; the barrier kept against the attitude loop's lag
#: (accel_margin) with a keep-out twice as tall as wide (downwash)
CRAZYFLIES = """E_nom = -0.244
Gamma_nom = 1.0"""

CRAZYFLIE_PLANT = """[plant]
model = "rotorpy"
vehicle = "crazyflie"
command = "cmd_motor_speeds"
physics_step = {physics_step}
command_limit = "vehicle"
"""

CRAZYFLIE_SAFETY = """accel_margin = 0.5
vertical_stretch = 2.0"""


def sphere(count: int, radius: float) -> np.ndarray:
    """(count, 3) m: a Fibonacci sphere (as examples/show_points.py writes it)."""
    k = np.arange(count)
    z = 1.0 - (2.0 * k + 1.0) / count
    r = np.sqrt(1.0 - z * z)
    turn = np.pi * (3.0 - np.sqrt(5.0)) * k
    return radius * np.column_stack([r * np.cos(turn), r * np.sin(turn), z])


#: the big show's moves: each over ``BIG_TRANSITION`` s, from these times (s)
BIG_TRANSITION = 15.0
BIG_DURATION = 85.0


def big_show(n: int, vehicle: str = "double-integrator", physics_step: float = 0.002) -> Scenario:
    """``n`` drones from a 2.5 m ground grid through a sphere (a points file), a wall (a
    grid stood up), a cube lattice (a points file) and back to the ground grid, 15 s
    moves from 2, 22, 42 and 62 s, 85 s in all; the barrier filter at 0.5 m, conditional
    anti-windup, every third drone hearing the leader. ``vehicle``:
    ``"double-integrator"`` (``DOUBLE_INTEGRATORS``, law at 50 Hz) or ``"crazyflie"``
    (``CRAZYFLIES``, ``CRAZYFLIE_PLANT``: law at 100 Hz, physics every ``physics_step``
    s; ``CRAZYFLIE_SAFETY``)."""
    if vehicle not in ("double-integrator", "crazyflie"):
        raise ValueError(f"vehicle is {vehicle!r}; give double-integrator or crazyflie")
    quad = vehicle == "crazyflie"
    columns = int(np.ceil(np.sqrt(n)))
    side = int(np.ceil(n ** (1 / 3)))
    cube = np.stack(np.meshgrid(*[np.arange(side)] * 3, indexing="ij"), -1).reshape(-1, 3)[:n]
    cube = 3.0 * (cube - (side - 1) / 2.0)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        np.save(folder / "sphere.npy", sphere(n, 2.5 * np.sqrt(n / (4 * np.pi))))
        np.save(folder / "cube.npy", cube)
        entries = "\n".join(
            f"[[formation.schedule]]\nt = {t}\ntransition = {BIG_TRANSITION}\n{body}"
            for t, body in (
                (2.0, 'file = "sphere.npy"\ncentre = [0.0, 0.0, 40.0]'),
                (22.0, f'shape = "grid"\nspacing = 2.5\ncolumns = {columns}\n'
                       "rotation = [90.0, 0.0, 0.0]\ncentre = [0.0, 0.0, 45.0]"),
                (42.0, 'file = "cube.npy"\ncentre = [0.0, 0.0, 30.0]'),
                (62.0, f'shape = "grid"\nspacing = 2.5\ncolumns = {columns}'),
            )
        )  # fmt: skip
        text = BIG.format(
            n=n, what=" crazyflies" if quad else "", duration=BIG_DURATION,
            rate=100.0 if quad else 50.0, columns=columns, entries=entries,
            leaders=", ".join(str(i) for i in range(1, n + 1, 3)),
            model=CRAZYFLIES if quad else DOUBLE_INTEGRATORS,
            safety=CRAZYFLIE_SAFETY if quad else "",
            plant=CRAZYFLIE_PLANT.format(physics_step=physics_step) if quad else "",
        )  # fmt: skip
        path = folder / "show.toml"
        path.write_text(text)
        return load_scenario(path)


def reassigned(sc: Scenario, assign: str) -> Scenario:
    """``sc`` with its plan's slots handed out by ``assign`` instead (the same shapes)."""
    from formflight.shows.plan import make_plan

    plan = sc.show
    assert plan is not None
    start = sc.p_init - sc.leader.W0 @ sc.leader.r0
    new = make_plan(plan.shapes, plan.times, plan.transitions, start, assign, plan.feedforward)  # type: ignore[arg-type]
    return replace(sc, formation=new.slots[0], show=new)


def planned(sc: Scenario) -> float:
    """m: the straight moves between each drone's slots, summed (the plan's length), the
    first from the drones' start."""
    assert sc.show is not None
    slots = sc.show.slots
    first = np.linalg.norm(slots[0] - (sc.p_init - sc.leader.W0 @ sc.leader.r0), axis=-1).sum()
    return float(first + np.linalg.norm(np.diff(slots, axis=0), axis=-1).sum())


def flown(ds: xr.Dataset) -> float:
    """m: the drones' flown path lengths summed, from the samples."""
    p = ds.p.values
    return float(np.linalg.norm(np.diff(p, axis=0), axis=-1).sum())
