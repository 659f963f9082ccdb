"""The sampled-data (digital) engine."""

import h5py
import numpy as np
import pytest

from formflight.engines import simulate
from formflight.engines.sampled import SampledSwarm, simulate_sampled
from formflight.errors import ScenarioError
from formflight.results import cf, dataset
from formflight.results.metrics import error_norm
from formflight.results.output import load_dataset
from formflight.scenario.model import SimulationSettings, paper_scenario


@pytest.fixture(scope="module")
def continuous_short():
    return simulate(paper_scenario(2).with_settings(duration=6.0, rtol=1e-10, atol=1e-12))


def test_converges_to_continuous_mode_as_rate_grows(continuous_short):
    """Zero-order hold and held neighbour data are first-order: error ~ 1/rate."""
    errs = []
    rates = [40.0, 100.0, 200.0, 400.0]
    for rate in rates:
        sc = paper_scenario(2).with_settings(
            duration=6.0, mode="sampled", rate_hz=rate, gain_tolerance=0.0
        )
        ds = simulate(sc)
        errs.append(np.abs(ds["p"].values - continuous_short["p"].values).max())
    errs = np.array(errs)
    assert np.all(np.diff(errs) < 0)
    order = np.polyfit(np.log(rates), np.log(errs), 1)[0]
    assert -1.2 < order < -0.8  # first order in the sampling period
    assert errs[-1] < 0.08  # m, over a transient with 25 m initial errors


def test_gain_tolerance_trades_accuracy_for_refreshes():
    base = paper_scenario(2).with_settings(duration=10.0, mode="sampled")
    every = simulate(base.with_settings(gain_tolerance=0.0))
    runs = {tol: simulate(base.with_settings(gain_tolerance=tol)) for tol in (1e-9, 1e-6, 1e-3)}
    diffs = {tol: np.abs(ds["p"].values - every["p"].values).max() for tol, ds in runs.items()}
    refreshes = {tol: ds.attrs["gain_refreshes"] for tol, ds in runs.items()}
    assert diffs[1e-9] < 1e-7 and diffs[1e-6] < 1e-4 and diffs[1e-3] < 0.1
    assert diffs[1e-9] < diffs[1e-6] < diffs[1e-3]
    assert every.attrs["gain_refreshes"] >= refreshes[1e-9] > refreshes[1e-6] > refreshes[1e-3]


def test_sampled_paper_tracks_to_a_rate_dependent_residual():
    """Errors fall from 25 m to the O(1/rate) residual of holding neighbour data."""
    for rate, bound in ((100.0, 0.03), (400.0, 0.008)):
        sc = paper_scenario(3).with_settings(duration=60.0, mode="sampled", rate_hz=rate)
        en = error_norm(simulate(sc))
        assert en[0] > 20 and en[-1] < bound


def test_streaming_equals_in_memory(tmp_path, monkeypatch):
    """The streamed file reads back as the in-memory run, bit for bit, and so does the
    dataset the stream returns: its kept variables (p, e) in memory, or, beyond
    ``KEPT_BYTES``, none kept and all read from the file."""
    sc = paper_scenario(1).with_settings(duration=2.0, mode="sampled")
    mem = simulate_sampled(sc)
    for kept_bytes, kept in ((dataset.KEPT_BYTES, dataset.KEPT), (0, ())):
        monkeypatch.setattr(dataset, "KEPT_BYTES", kept_bytes)
        path = tmp_path / f"s{kept_bytes}.nc"
        streamed = simulate_sampled(sc, stream_to=path)
        back = load_dataset(path)
        for var in ("p", "v", "e", "u", "p_hat", "alpha", "p0"):
            np.testing.assert_array_equal(back[var].values, mem[var].values)
            in_memory = isinstance(streamed[var].variable._data, np.ndarray)
            assert in_memory == (var in kept), var
            np.testing.assert_array_equal(streamed[var].values, mem[var].values)
            assert streamed[var].attrs == back[var].attrs
        streamed.close()
        assert back.attrs["mode"] == "sampled"
    assert not list(tmp_path.glob("*.part"))


def test_plain_streams_write_whole_chunks_and_equal_in_memory(tmp_path, monkeypatch):
    """Uncompressed, the stream writes each block as a raw chunk (the last one partial:
    601 samples in blocks of 256); the file reads back as the in-memory run, bit for bit."""
    monkeypatch.setattr(cf, "COMPRESS_MAX_BYTES", 0)
    sc = paper_scenario(2).with_settings(duration=30.0, mode="sampled")
    mem = simulate_sampled(sc)
    simulate_sampled(sc, stream_to=tmp_path / "s.nc").close()
    with h5py.File(tmp_path / "s.nc", "r") as f:
        assert f["p"].compression is None and f["p"].chunks[0] == 256
        assert f["p"].id.get_num_chunks() == 3
    back = load_dataset(tmp_path / "s.nc")
    for var in ("p", "v", "e", "u", "p_hat", "alpha", "p0", "min_separation"):
        np.testing.assert_array_equal(back[var].values, mem[var].values, err_msg=var)


def test_step_holds_control_between_ticks():
    sc = paper_scenario(2).with_settings(mode="sampled", rate_hz=40.0)
    sw = SampledSwarm(sc)
    u0 = sw.outputs()["u"]
    applied = sw.step()
    np.testing.assert_array_equal(applied, u0)
    assert sw.state.t == pytest.approx(0.025)


def test_sample_interval_must_be_whole_ticks():
    with pytest.raises(ScenarioError) as info:
        SimulationSettings(mode="sampled", rate_hz=30.0, sample_interval=0.05)
    assert info.value.field == "simulation.sample_interval"
    with pytest.raises(ScenarioError) as info:
        SimulationSettings(mode="sampled", rate_hz=-1.0)
    assert info.value.field == "simulation.rate_hz"


def test_recorded_control_is_the_applied_one():
    """The compiled engine records ``u`` by the tick's own arithmetic (``control_row``):
    what ``outputs()`` gives at a tick is what the next step applies, bit for bit, on one
    thread and across threads' ranges (1,200 drones: two ranges)."""
    from formflight.engines.threads import compute_threads
    from tests.random_scenarios import random_scenario

    for n, threads in ((5, 1), (1200, 2)):
        sc = random_scenario(3, n=n, duration=1.0, mode="sampled", rate_hz=40.0)
        with compute_threads(threads):
            sw = SampledSwarm(sc)
            for _ in range(20):
                recorded = sw.outputs()["u"].copy()
                np.testing.assert_array_equal(recorded, sw.step())
