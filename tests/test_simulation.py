"""The closed loop: Lemma 1, tracking, the internal model, relabelling, failures, exactness."""

from dataclasses import replace

import numpy as np
import pytest
import xarray as xr

from formflight.core.plant import Plant
from formflight.engines import simulate
from formflight.errors import SimulationError
from formflight.results.metrics import error_norm, summarize, swings
from formflight.results.output import OutputDir, default_mode, load_dataset
from formflight.scenario.model import paper_scenario
from tests.independent.paper_reference import paper_inputs, simulate_reference


@pytest.fixture(scope="module")
def paper_runs() -> dict[int, xr.Dataset]:
    """The paper's three gain sets over the full 100 s (default tolerances)."""
    return {g: simulate(paper_scenario(g)) for g in (1, 2, 3)}


@pytest.mark.parametrize("gain_set", [1, 2, 3])
def test_tracking_errors_tend_to_zero(paper_runs, gain_set):
    ds = paper_runs[gain_set]
    en = error_norm(ds)
    t = ds["time"].values
    assert en[0] > 10.0  # the swarm starts far from the wedge
    tail = en[t >= 90].max()
    assert tail < 1e-3 * en.max()
    # decays: each late decade is smaller than the one before
    assert en[(t >= 60) & (t < 75)].max() > en[(t >= 75) & (t < 90)].max() > tail


@pytest.mark.parametrize("gain_set", [1, 2, 3])
def test_lemma_1_observer_converges(paper_runs, gain_set):
    """alpha_i -> alpha_0 and phat_i -> p_0 (Lemma 1)."""
    ds = paper_runs[gain_set]
    alpha0 = np.array(ds.attrs["alpha0"])
    a_err = np.abs(ds["alpha"].values - alpha0).max(axis=(1, 2))
    p_err = np.abs(ds["p_hat"].values - ds["p0"].values[:, None, :]).max(axis=(1, 2))
    assert a_err[0] == pytest.approx(0.09)  # alpha_i(0) = 0
    t = ds["time"].values
    assert a_err[-1] < 1e-3
    earlier = a_err[np.searchsorted(t, 80.0)]
    assert a_err[-1] < 1e-12 or a_err[-1] < 0.3 * earlier  # converged, or still shrinking
    assert p_err[-1] < 1e-3 * p_err.max()


def test_paper_claims_between_gain_sets(paper_runs):
    """Gain set 3 (kappa = 2) oscillates less than gain set 2 (kappa = 0.5) on average and
    in z by far; gain sets 1 and 2 perform about the same (the paper's Section 5)."""
    s1, s2, s3 = (summarize(paper_runs[g]) for g in (1, 2, 3))
    assert s3.swing_mean < 0.9 * s2.swing_mean
    z = 2
    assert swings(paper_runs[3])[:, z].max() < 0.6 * swings(paper_runs[2])[:, z].max()
    assert abs(s1.swing_mean - s2.swing_mean) < 0.1 * s2.swing_mean
    assert abs(s1.settling_time - s2.settling_time) < 0.1 * s2.settling_time


def test_wedge_forms_along_the_path(paper_runs):
    ds = paper_runs[2]
    rel = ds["p"].values[-1] - ds["p"].values[-1][0]
    sc = paper_scenario(2)
    np.testing.assert_allclose(rel, sc.formation - sc.formation[0], atol=1e-3)


def test_internal_model_matters():
    """With z frozen the error does not vanish for this (ramp + sinusoid) leader."""
    sc = paper_scenario(1).with_settings(duration=60.0, rtol=1e-6, atol=1e-8)
    with_im = error_norm(simulate(sc))
    without = error_norm(simulate(sc, internal_model=False))
    assert with_im[-1] < 0.05
    assert without[-200:].min() > 0.1  # a persistent steady-state error


def test_relabelling_drones_permutes_results():
    sc = paper_scenario(2).with_settings(duration=8.0, rtol=1e-10, atol=1e-12)
    perm = np.array([3, 0, 4, 2, 1])
    ds = simulate(sc)
    dp = simulate(sc.relabelled(perm))
    for var in ("p", "v", "e", "u", "p_hat", "alpha"):
        np.testing.assert_allclose(dp[var].values, ds[var].values[:, perm], atol=1e-7, rtol=0)


def test_fast_path_matches_reference_path():
    sc = paper_scenario(3).with_settings(duration=1.0, rtol=1e-10, atol=1e-12)
    fast = simulate(sc)
    ref = simulate(sc.with_settings(riccati="reference"))
    assert np.abs(fast["p"].values - ref["p"].values).max() < 1e-7
    u_scale = np.abs(ref["u"].values).max()
    assert np.abs(fast["u"].values - ref["u"].values).max() < 1e-7 * u_scale


@pytest.mark.parametrize(("gain_set", "T"), [(1, 1.0), (3, 1.5)])
def test_agrees_with_independent_implementation(gain_set, T):
    """A second, plain implementation of the paper (tests/independent) agrees to 1e-6 m.

    Short horizons keep the suite quick; benchmarks/crosscheck_independent.py runs 100 s.
    """
    sc = paper_scenario(gain_set).with_settings(duration=T, rtol=1e-10, atol=1e-12)
    ds = simulate(sc)
    inputs = paper_inputs(gain_set)
    inputs["t_eval"] = ds["time"].values
    ref = simulate_reference(**inputs, rtol=1e-10, atol=1e-12)
    assert np.abs(ds["p"].values - ref["p"]).max() < 1e-6
    assert np.abs(ds["alpha"].values - ref["alpha"]).max() < 1e-8
    assert np.abs(ds["p_hat"].values - ref["p_hat"]).max() < 1e-6
    assert np.abs(ds["u"].values - ref["u"]).max() < 1e-5


def test_blow_up_is_reported_not_written():
    """Flipping the sign of the true input gain destabilises the loop: reported with drone."""
    sc = paper_scenario(2)
    bad = Plant(sc.plant.E_nom, sc.plant.Gamma_nom, sc.plant.dE, -2 * sc.plant.Gamma_nom)
    with pytest.raises(SimulationError) as info:
        simulate(replace(sc, plant=bad).with_settings(duration=100.0))
    assert info.value.drone is not None and info.value.time is not None


def test_dataset_layout_and_netcdf_round_trip(tmp_path):
    sc = paper_scenario(1).with_settings(duration=1.0, sample_interval=0.1)
    ds = simulate(sc)
    assert dict(ds.sizes) == {
        "time": 11,
        "drone": 5,
        "axis": 3,
        "coef": 4,
        "pair": 2,
        "axis2": 3,  # the 3 x 3 matrices of the nominal model and the uncertainty
        "edge": 6,  # the graph's edge list
    }
    assert list(ds["drone"].values) == [1, 2, 3, 4, 5]
    assert ds["min_separation"].dims == ("time",)
    assert ds["closest_pair"].dims == ("time", "pair")
    assert ds["p"].dims == ("time", "drone", "axis")
    assert ds["alpha"].dims == ("time", "drone", "coef")
    assert ds["p0"].dims == ("time", "axis")
    e = ds["p"].values - ds["p0"].values[:, None] - sc.formation
    np.testing.assert_allclose(ds["e"].values, e)
    np.testing.assert_allclose(ds["p"].values[0], sc.p_init)
    path = OutputDir(tmp_path).write_dataset("run.nc", ds)
    assert path.stat().st_mode & 0o777 == default_mode()  # not mkstemp's private 0600
    back = load_dataset(path)
    stored = ds.copy()
    del stored.attrs["wall_time_s"]  # in memory only (simulation.record_timing stores it)
    xr.testing.assert_identical(back, stored)
