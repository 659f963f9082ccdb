"""``simulation.model_start = "slot"``: the law's internal model starts where its first
command pulls each drone toward its own slot instead of the origin.

The maths (the constant mode of the internal model, the first command), both engines and
the swarm's drones (lockstep, the engine's flight bit for bit), the command line, and
that the default leaves every result as it was.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from formflight.core.controller import control
from formflight.core.internal_model import internal_model_matrix, slot_start
from formflight.engines import simulate
from formflight.engines.continuous import gain_solver
from formflight.errors import SimulationError
from formflight.scenario.model import Scenario, paper_scenario


@settings(max_examples=50, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 6), st.integers(1, 20))
def test_the_slot_start_is_a_constant_mode_giving_a_pull_toward_the_slot(seed, phi, n):
    """On random gains: ``K_2 z0 = -K_1 (p_f, 0)`` (the first command is ``K_1 (x - (p_f,
    0))``, to the solve's conditioning), z0 lives on each axis's first entry, and that
    entry is a constant mode of ``g_i1(alpha)`` for any ``alpha``."""
    rng = np.random.default_rng(seed)
    m = phi + 1
    K = rng.normal(size=(n, 3, 6 + 3 * m))
    pf = rng.normal(size=(n, 3)) * 10
    z0 = slot_start(K, pf)
    assert z0.shape == (n, 3, m) and (z0[..., 1:] == 0).all()
    p, v = rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
    u = control(K, p, v, z0)
    pull = control(K, p - pf, v, np.zeros_like(z0))
    M = K[:, :, 6::m][:, :, :3]
    scale = np.linalg.cond(M)[:, None] * (np.abs(K[:, :, :3] @ pf[..., None])[..., 0] + 1.0)
    assert (np.abs(u - pull) <= 1e-12 * scale).all()
    g = internal_model_matrix(rng.normal(size=(n, phi)))
    np.testing.assert_array_equal(np.einsum("nkl,nal->nak", g, z0), 0.0)


def _first_command(sc: Scenario) -> np.ndarray:
    """The law's command at t = 0 with the first gains (alpha = 0) and ``model_start``."""
    n, phi = sc.n_drones, sc.phi
    _, K = gain_solver(sc)(np.zeros((n, phi)))
    z0 = np.zeros((n, 3, phi + 1))
    if sc.simulation.model_start == "slot":
        z0 = slot_start(K, sc.formation)
    return control(K, sc.p_init, sc.v_init, z0)


@pytest.mark.parametrize("mode", ["continuous", "sampled"])
def test_both_engines_start_toward_the_slots(mode):
    """The recorded first command is ``K_1 (x0 - (p_f, 0))`` with the slot start and
    ``K_1 x0`` with the paper's; the flights differ; the stored scenario says which."""
    base = paper_scenario(1).with_settings(mode=mode, duration=2.0)
    zero, slot = base, base.with_settings(model_start="slot")
    a, b = simulate(zero), simulate(slot)
    np.testing.assert_allclose(a.u.values[0], _first_command(zero), rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(b.u.values[0], _first_command(slot), rtol=1e-9, atol=1e-9)
    _, K = gain_solver(base)(np.zeros((base.n_drones, base.phi)))
    x_slot = np.concatenate([base.p_init - base.formation, base.v_init], axis=1)
    np.testing.assert_allclose(
        b.u.values[0], np.einsum("nij,nj->ni", K[:, :, :6], x_slot), rtol=1e-9, atol=1e-9
    )
    assert not np.allclose(a.p.values[-1], b.p.values[-1])
    assert Scenario.from_dataset(b).simulation.model_start == "slot"
    assert "model_start" not in zero.to_dict()["simulation"]  # the default is not stored


def test_drones_at_their_slots_stay_near_them():
    """400 drones started at rest at their slots of a 2 m grid behind a hovering leader:
    with the paper's start the law first pulls them all toward the origin (tens of metres,
    pairs far closer than the grid); with the slot start every drone stays within a
    fraction of the grid spacing of its slot."""
    base = paper_scenario(1)
    n = 400
    cols = 20
    k = np.arange(n)
    slots = np.stack([2.0 * (k % cols), -2.0 * (k // cols), np.zeros(n)], axis=1)
    from formflight.core.graph import Graph
    from formflight.core.leader import Leader
    from formflight.scenario.generators import knn, leader_edges

    drones = list(range(1, n + 1))
    graph = Graph.from_edges(n, knn(drones, slots, 3) + leader_edges(drones))
    plant = base.plant.__class__(
        *(np.broadcast_to(getattr(base.plant, f)[0], (n, 3, 3)).copy()
          for f in ("E_nom", "Gamma_nom", "dE", "dGamma"))
    )  # fmt: skip
    hover = Leader(np.zeros((1, 1)), np.zeros((3, 1)), np.ones(1), name="hovering at 0")
    sc = replace(base, graph=graph, formation=slots, plant=plant, p_init=slots.copy(),
                 v_init=np.zeros((n, 3)), gains=base.gains.of(n, 1.0, 4.0, 1.0),
                 leader=hover)  # fmt: skip
    sc = sc.with_settings(mode="sampled", duration=3.0, sample_interval=0.1)
    zero = simulate(sc)
    slot = simulate(sc.with_settings(model_start="slot"))
    lead = zero.p0.values[:, None, :]
    off_zero = np.linalg.norm(zero.p.values - lead - slots, axis=-1).max()
    off_slot = np.linalg.norm(slot.p.values - lead - slots, axis=-1)
    assert off_zero > 10.0
    assert off_slot.max() < 1.0, off_slot.max()
    assert float(np.nanmin(slot.min_separation)) > 1.0
    assert float(np.nanmin(zero.min_separation)) < 1.0


def test_a_singular_start_is_a_named_error():
    """Gains with no constant internal-model mode to start from: a SimulationError naming
    the drone and the way out, not a LinAlgError."""
    from formflight.engines.continuous import model_start

    sc = paper_scenario(1).with_settings(model_start="slot")
    n, m = sc.n_drones, sc.phi + 1
    K = np.ones((n, 3, 6 + 3 * m))
    with pytest.raises(SimulationError, match='model_start = "zero"'):
        model_start(sc, K)


def test_the_command_line_sets_it(tmp_path):
    """``formflight run FILE --model-start slot`` flies it and stores it."""
    import subprocess
    import sys
    from pathlib import Path

    import xarray as xr

    example = Path(__file__).resolve().parents[1] / "examples" / "paper.toml"
    run = subprocess.run(
        [sys.executable, "-m", "formflight", "run", str(example), "--model-start", "slot",
         "--duration", "2", "--out", str(tmp_path), "--no-progress"],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    (nc,) = tmp_path.glob("*.nc")
    with xr.open_dataset(nc) as ds:
        assert Scenario.from_dataset(ds).simulation.model_start == "slot"


def test_the_swarm_s_drones_start_as_the_engine_s(tmp_path):
    """Lockstep (every message on time): the swarm's drones, each forming its own slot
    start from its own first gains, fly the sampled engine's flight bit for bit."""
    from formflight.engines.sampled import simulate_sampled
    from formflight.runtime.lockstep import run_lockstep
    from formflight.runtime.report import compare_positions, lockstep_dataset
    from tests.test_swarm_safety import paper_doc, scenario

    doc = paper_doc(duration=2.0)
    doc["simulation"]["model_start"] = "slot"
    sc = scenario(tmp_path, doc)
    assert sc.simulation.model_start == "slot"
    eng = simulate_sampled(sc)
    ds = lockstep_dataset(sc, run_lockstep(sc))
    assert compare_positions(ds, eng).max() < 1e-9  # measured: 0
    np.testing.assert_array_equal(ds["u"].values, eng["u"].values)
