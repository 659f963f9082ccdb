"""Separation between drones: the closest-pair function, the datasets, the summary, the
safety radius on the command line."""

import itertools
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from formflight.core.separation import closest_pairs as reference_closest_pairs
from formflight.errors import ScenarioError
from formflight.kernels.separation import closest_pairs_grid
from formflight.results.metrics import format_table, summarize
from formflight.results.output import load_dataset
from formflight.results.separation import Closest, safety_warning
from formflight.scenario import loads_scenario, paper_scenario
from formflight.scenario.model import Safety

METHODS = ("dense", "pairs", "kdtree", "grid")
PAPER_TOML = (Path(__file__).parents[1] / "examples" / "paper.toml").read_text()


def closest_pairs(p: np.ndarray, method: str = "auto") -> tuple[np.ndarray, np.ndarray]:
    """``core.separation.closest_pairs``'s methods, and ``"grid"``: the compiled mirror."""
    if method == "grid":
        return closest_pairs_grid(np.asarray(p, dtype=float))
    return reference_closest_pairs(p, method)


def reference(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A plain double loop over the pairs of each sample (non-finite drones left out)."""
    T, n, _ = p.shape
    dist, pair = np.full(T, np.nan), np.full((T, 2), -1)
    for t in range(T):
        for i, j in itertools.combinations(range(n), 2):
            if not (np.isfinite(p[t, i]).all() and np.isfinite(p[t, j]).all()):
                continue
            d = float(np.sqrt(np.sum((p[t, i] - p[t, j]) ** 2)))
            if np.isnan(dist[t]) or d < dist[t]:
                dist[t], pair[t] = d, (i, j)
    return dist, pair


coords = st.one_of(
    st.floats(-1e3, 1e3, allow_nan=False),
    st.sampled_from([0.0, 1.0, np.nan]),  # ties, duplicates and missing drones
)
positions = st.tuples(st.integers(0, 3), st.integers(0, 9)).flatmap(
    lambda tn: arrays(np.float64, (tn[0], tn[1], 3), elements=coords)
)


@pytest.mark.parametrize("method", METHODS)
@given(p=positions)
def test_closest_pairs_equal_a_double_loop(method, p):
    dist, pair = closest_pairs(p, method)
    want, _ = reference(p)
    np.testing.assert_allclose(dist, want, rtol=1e-12, atol=1e-12)
    for t in range(p.shape[0]):
        i, j = pair[t]
        if np.isnan(want[t]):
            assert (i, j) == (-1, -1)
        else:  # on a tie any tied pair will do: it must be one at the minimum
            assert 0 <= i < j < p.shape[1]
            assert np.sqrt(np.sum((p[t, i] - p[t, j]) ** 2)) == pytest.approx(want[t], abs=1e-12)


@pytest.mark.parametrize("n", [2, 7, 60, 700])
def test_methods_agree_on_random_swarms(n):
    p = np.random.default_rng(n).uniform(-50, 50, size=(5, n, 3))
    p[2, n // 2] = np.nan  # a drone missing from one sample
    results = [closest_pairs(p, m) for m in METHODS]
    for dist, pair in results[1:]:
        np.testing.assert_allclose(dist, results[0][0], rtol=1e-12)
        np.testing.assert_array_equal(pair, results[0][1])
    if n <= 60:
        np.testing.assert_allclose(results[0][0], reference(p)[0], rtol=1e-12)
    np.testing.assert_array_equal(closest_pairs(p)[1], results[0][1])  # "auto"


def test_datasets_take_the_grid_from_grid_from_drones():
    from formflight.results.separation import GRID_FROM, separation_arrays

    for n in (GRID_FROM - 1, GRID_FROM, 3000):
        p = np.random.default_rng(n).uniform(-5 * n**0.5, 5 * n**0.5, size=(3, n, 3))
        p[..., 2] *= 0.01
        p[1, 0] = np.nan
        sep = separation_arrays(p)
        dist, pair = closest_pairs(p, "kdtree" if n > 500 else "pairs")
        np.testing.assert_allclose(sep["min_separation"], dist, rtol=1e-12)
        np.testing.assert_array_equal(sep["closest_pair"], pair + 1)


@pytest.mark.parametrize("method", METHODS)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(2, 40))
def test_relabelling_drones_maps_the_pair(method, seed, n):
    rng = np.random.default_rng(seed)
    p = rng.normal(size=(3, n, 3))
    perm = rng.permutation(n)
    dist, pair = closest_pairs(p, method)
    dist_q, pair_q = closest_pairs(p[:, perm], method)  # drone k of q is drone perm[k] of p
    np.testing.assert_allclose(dist_q, dist, rtol=1e-12)
    np.testing.assert_array_equal(np.sort(perm[pair_q], axis=1), pair)


def test_closest_of_one_drone_is_none():
    dist, pair = closest_pairs(np.zeros((4, 1, 3)))
    assert np.isnan(dist).all() and (pair == -1).all()
    with pytest.raises(ValueError, match="shape"):
        closest_pairs(np.zeros((4, 3)))


def test_paper_run_minimum_separation_from_its_data():
    from formflight.engines import simulate

    for g, value, pair, time in ((1, 2.045, (3, 4), 0.25), (3, 1.210, (3, 5), 0.30)):
        ds = simulate(paper_scenario(g).with_settings(duration=2.0), progress=False)
        p = ds["p"].values
        per_pair = {
            (i + 1, j + 1): np.linalg.norm(p[:, i] - p[:, j], axis=-1)
            for i, j in itertools.combinations(range(p.shape[1]), 2)
        }
        want = min(per_pair, key=lambda k: per_pair[k].min())
        k = int(per_pair[want].argmin())
        assert want == pair and tuple(ds.attrs["min_separation_pair"]) == pair
        assert ds.attrs["min_separation"] == pytest.approx(per_pair[want][k], rel=1e-12)
        assert ds.attrs["min_separation"] == pytest.approx(value, abs=1e-3)
        assert ds.attrs["min_separation_time"] == pytest.approx(time) == ds["time"].values[k]
        np.testing.assert_allclose(ds["min_separation"].values, np.min(list(per_pair.values()), 0))
        assert ds["min_separation"].attrs["units"] == "m"
        s = summarize(ds)
        assert s.closest == Closest(ds.attrs["min_separation"], pair, ds["time"].values[k])
        table = format_table([s])
        assert "min sep m" in table and f"{pair[0]}-{pair[1]} @ {time:.2f}" in table


def _same_separation(a, b):
    for name in ("min_separation", "closest_pair"):
        np.testing.assert_array_equal(a[name].values, b[name].values)
    for key in ("min_separation", "min_separation_time"):
        assert a.attrs[key] == b.attrs[key]
    assert list(a.attrs["min_separation_pair"]) == list(b.attrs["min_separation_pair"])


def test_streamed_dataset_has_the_same_separation(tmp_path):
    from formflight.engines.sampled import simulate_sampled
    from formflight.results.dataset import VARIABLES, NetCDFStream

    sc = paper_scenario(1).with_settings(duration=3.0, mode="sampled")
    mem = simulate_sampled(sc, progress=False)
    disk = simulate_sampled(sc, progress=False, stream_to=tmp_path / "s.nc")
    _same_separation(disk, mem)
    disk.close()
    # in many blocks (of 4 samples), the closest approach found across them
    t = mem["time"].values
    stream = NetCDFStream(tmp_path / "b.nc", sc, t, block_bytes=4 * 8 * (5 * 19 + 3))
    assert stream._block == 4
    for k in range(t.size):
        stream.write(k, {name: mem[name].values[k] for name in VARIABLES})
    blocks = load_dataset(stream.close(dict(mem.attrs)))
    _same_separation(blocks, mem)


def test_safety_radius_key_and_its_errors():
    assert loads_scenario(PAPER_TOML).safety.radius == 0.0
    sc = loads_scenario(PAPER_TOML + "\n[safety]\nradius = 2.5\n")
    assert sc.safety.radius == 2.5 and sc.with_safety_radius(None) is sc
    assert sc.with_safety_radius(1.0).safety.radius == 1.0
    for bad in ("-1", '"far"', "nan"):
        with pytest.raises(ScenarioError, match=r"safety\.radius"):
            loads_scenario(PAPER_TOML + f"\n[safety]\nradius = {bad}\n")
    with pytest.raises(ScenarioError, match=r"safety\.radius"):
        Safety(-0.5)


def test_safety_warning_names_pair_time_and_distance():
    from formflight.engines import simulate

    ds = simulate(paper_scenario(1).with_settings(duration=1.0), progress=False)
    assert safety_warning(ds, 0.0) is None and safety_warning(ds, 2.0) is None
    line = safety_warning(ds, 3.0)
    assert line is not None and "\n" not in line
    assert "drones 3 and 4 came 2.045 m apart at t = 0.25 s" in line and "3 m" in line


def ff(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "formflight", *args], capture_output=True, text=True, timeout=300
    )


FILES = ("paper.nc", "errors.png", "errors.pdf", "paths.png", "paths.pdf", "summary.txt")


def test_run_warns_and_exits_3_inside_the_safety_radius(tmp_path):
    path = tmp_path / "paper.toml"
    path.write_text(PAPER_TOML + "\n[safety]\nradius = 3.0\n")
    out = ff("run", str(path), "--duration", "1", "--out", str(tmp_path / "a"), "--no-progress")
    assert out.returncode == 3, out.stderr
    warnings = [x for x in out.stderr.splitlines() if x.startswith("warning:")]
    assert len(warnings) == 1 and "drones 3 and 4" in warnings[0] and "t = 0.25 s" in warnings[0]
    assert "safety radius 3 m" in warnings[0]
    assert all((tmp_path / "a" / name).is_file() for name in FILES)
    ds = load_dataset(tmp_path / "a" / "paper.nc")
    assert ds.attrs["safety_radius"] == 3.0 and ds.attrs["min_separation"] < 3.0
    assert "min sep m" in (tmp_path / "a" / "summary.txt").read_text()

    # the command line's radius replaces the file's
    out = ff(
        "run", str(path), "--duration", "1", "--out", str(tmp_path / "b"), "--no-progress",
        "--safety-radius", "0.5",
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    assert "warning:" not in out.stderr
    assert all((tmp_path / "b" / name).is_file() for name in FILES)


def test_bad_safety_radius_on_the_command_line_is_refused(tmp_path):
    out = ff("paper", "--safety-radius", "-1", "--out", str(tmp_path / "x"), "--no-progress")
    assert out.returncode == 2 and "--safety-radius" in out.stderr
    assert not (tmp_path / "x").exists()


def test_check_warns_when_the_formation_is_inside_the_radius(tmp_path):
    path = tmp_path / "close.toml"
    path.write_text(PAPER_TOML + "\n[safety]\nradius = 6.0\n")
    out = ff("check", str(path), "--no-margins")
    assert out.returncode == 0
    assert "closer than the safety radius 6 m" in out.stderr
    assert "initial positions: drones 1 and 2, 5 m" in out.stderr
    path.write_text(PAPER_TOML + "\n[safety]\nradius = 1.0\n")
    clean = ff("check", str(path), "--no-margins")
    assert clean.returncode == 0 and "warning" not in clean.stderr


def test_swarm_warns_and_exits_3_inside_the_safety_radius(tmp_path):
    out = ff(
        "swarm", "paper", "--duration", "1", "--no-compare", "--safety-radius", "3",
        "--out", str(tmp_path / "s"), "--no-progress",
    )  # fmt: skip
    assert out.returncode == 3, out.stderr[-2000:]
    assert "drones 3 and 4 came" in out.stderr and "safety radius 3 m" in out.stderr
    assert "min sep m" in out.stdout
    ds = load_dataset(tmp_path / "s" / "swarm.nc")
    assert list(ds.attrs["min_separation_pair"]) == [3, 4] and ds.attrs["min_separation"] < 3


@pytest.mark.parametrize("method", ["kdtree", "grid"])
def test_a_heap_of_coincident_drones_is_found_in_bounded_work(method):
    """10,000 drones at one point (a file's ``p_init = [0, 0, 0]``): the closest pair is 0 m
    apart and two of the heap's drones, found without listing the heap's 5e7 pairs (which
    took `formflight check` 13 s and 3.8 GB)."""
    import time
    import tracemalloc

    rng = np.random.default_rng(0)
    p = np.zeros((1, 10_000, 3))
    p[0, :100] = rng.uniform(5, 50, (100, 3))  # some elsewhere, apart
    tracemalloc.start()
    t0 = time.perf_counter()
    dist, pair = closest_pairs(p, method)
    dt = time.perf_counter() - t0
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert dist[0] == 0.0
    i, j = (int(x) for x in pair[0])
    assert i != j and (p[0, i] == p[0, j]).all()
    assert peak < 200e6 and dt < 10.0, (peak, dt)


@pytest.mark.parametrize("method", METHODS)
def test_tiny_extents_do_not_underflow_the_grid(method):
    """A swarm a few hundred orders of magnitude below a metre (hypothesis found 3e-277 m:
    the box's volume underflowed to 0 and the cell side with it): the closest pair all the
    same, as the double loop finds it."""
    for p in (
        np.array([[[3.02381199e-277, 0.0, 0.0], [0.0, 0.0, 0.0]]]),
        np.array([[[5e-324, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 5e-324, 0.0]]]),
        np.array([[[1e-200, 2e-200, 0.0], [0.0, 1e-200, 3e-200], [1e-200, 0.0, 0.0]]]),
    ):
        dist, pair = closest_pairs(p, method)
        want, _ = reference(p)
        np.testing.assert_allclose(dist, want, rtol=1e-12, atol=1e-300)
        assert 0 <= pair[0, 0] < pair[0, 1] < p.shape[1]
