"""The paper's drones: robust closed loops at alpha_0 with the TRUE plant."""

import numpy as np
import pytest

from formflight.core.controller import closed_loop_matrix, control, expand_axis_gain
from formflight.gains import solver_for
from formflight.scenario.model import paper_scenario


@pytest.mark.parametrize("gain_set", [1, 2, 3])
def test_true_closed_loop_hurwitz_every_paper_drone(gain_set):
    sc = paper_scenario(gain_set)
    alpha0 = np.broadcast_to(sc.leader.alpha0, (sc.n_drones, sc.phi))
    for method in ("reference", "fast"):
        _, K = solver_for(sc.plant.E_nom, sc.plant.Gamma_nom, sc.gains.kappa, method)(alpha0)
        Acl = closed_loop_matrix(K, alpha0, sc.plant.E, sc.plant.Gamma)
        worst = np.linalg.eigvals(Acl).real.max(axis=-1)
        assert np.all(worst < 0), worst


def test_unstable_when_uncertainty_flips_input_gain():
    """Sanity: the Hurwitz check can fail: Gamma = -I makes every loop unstable."""
    sc = paper_scenario(2)
    alpha0 = np.broadcast_to(sc.leader.alpha0, (sc.n_drones, sc.phi))
    _, K = solver_for(sc.plant.E_nom, sc.plant.Gamma_nom, sc.gains.kappa)(alpha0)
    Acl = closed_loop_matrix(K, alpha0, sc.plant.E_nom, -sc.plant.Gamma_nom)
    assert np.all(np.linalg.eigvals(Acl).real.max(axis=-1) > 0)


def test_control_uses_axis_by_axis_z():
    k_ax = np.arange(1.0, 8.0)  # (p, v, z_1..z_5) gains of one axis, phi = 4
    K = expand_axis_gain(k_ax)
    p, v = np.array([1.0, 2, 3]), np.array([0.5, 0, -1])
    z = np.arange(15.0).reshape(3, 5)
    u = control(K, p, v, z)
    expected = k_ax[0] * p + k_ax[1] * v + z @ k_ax[2:]
    np.testing.assert_allclose(u, expected)
