"""The figures: the paper's Figures 5 and 6 as a reader needs them, drawn without pyplot."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import matplotlib.colors as mcolors
import numpy as np
import pytest
import xarray as xr
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from formflight.engines import simulate
from formflight.results import animate
from formflight.results.plotting import (
    CLOSEST_COLOUR,
    DRONE_COLOURS,
    LEADER_COLOUR,
    OKABE_ITO,
    drone_colours,
    plot_errors,
    plot_paths,
)
from formflight.scenario.model import paper_scenario

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def runs():
    """Gain sets 1 and 3 of the paper, 4 s."""
    return [simulate(paper_scenario(g).with_settings(duration=4.0)) for g in (1, 3)]


def test_drawing_never_switches_the_users_backend():
    code = (
        "import matplotlib; matplotlib.use('svg')\n"
        "import formflight.results.plotting as p\n"
        "assert matplotlib.get_backend() == 'svg', matplotlib.get_backend()\n"
        "import sys; assert 'matplotlib.pyplot' not in sys.modules\n"
        "from formflight.scenario.model import paper_scenario\n"
        "from formflight.engines import simulate\n"
        "ds = simulate(paper_scenario(1).with_settings(duration=0.5, riccati='reference'))\n"
        "p.plot_errors([ds]).savefig(sys.argv[1] + '/e.png')\n"
        "p.plot_paths([ds]).savefig(sys.argv[1] + '/p.png')\n"
        "assert matplotlib.get_backend() == 'svg', matplotlib.get_backend()\n"
        "assert 'matplotlib.pyplot' not in sys.modules\n"
    )
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        r = subprocess.run([sys.executable, "-c", code, tmp], cwd=ROOT, capture_output=True,
                           text=True, timeout=300)  # fmt: skip
        assert r.returncode == 0, r.stderr
        assert (Path(tmp) / "e.png").stat().st_size > 10_000


def test_errors_share_their_y_axes_and_show_the_tail_on_a_log_scale(runs):
    fig = plot_errors(runs)
    axes = np.array(fig.axes).reshape(4, 2)
    for row in axes:
        assert row[0].get_shared_y_axes().joined(row[0], row[1])
        assert row[0].get_ylim() == row[1].get_ylim()
    assert [ax.get_yscale() for ax in axes[:, 0]] == ["linear"] * 3 + ["log"]
    # the log row reaches below the linear rows' resolution: the tail is visible
    assert axes[3, 0].get_ylim()[0] < 1e-2 * axes[3, 0].get_ylim()[1]
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert labels == [f"drone {i}" for i in range(1, 6)]


def _rgb(c):
    return tuple(np.round(mcolors.to_rgb(c), 4))


def test_paths_share_ranges_label_times_and_name_every_line(runs):
    fig = plot_paths(runs, snapshots=5)
    a, b = fig.axes
    assert a.get_zlim() == b.get_zlim() and a.get_xlim() == b.get_xlim()
    lo, hi = a.get_zlim()
    for ds in runs:  # everything drawn lies within the common range
        z = np.concatenate([ds["p"].values[..., 2].ravel(), ds["p0"].values[:, 2]])
        assert lo <= z.min() and z.max() <= hi
    texts = [t.get_text() for t in a.texts]
    assert [t for t in texts if t.endswith(" s") and "closest" not in t] == [
        "0 s", "1 s", "2 s", "3 s", "4 s"
    ]  # fmt: skip
    assert any(t.startswith("closest approach") for t in texts)
    legend = [t.get_text() for t in fig.legends[0].get_texts()]
    assert legend[:5] == [f"drone {i}" for i in range(1, 6)]
    assert "leader $p_0$" in legend and "closest approach" in legend
    colours = {_rgb(line.get_color()) for line in a.get_lines()}
    assert {_rgb(c) for c in DRONE_COLOURS[:5]} <= colours
    assert _rgb(LEADER_COLOUR) in colours and _rgb(CLOSEST_COLOUR) in colours


def test_a_drone_has_one_colour_in_every_output():
    """By number: Okabe-Ito for drones 1-6, six more colour-blind-safe ones for 7-12, then
    the same twelve again; never the leader's or the closest approach's colour."""
    assert set(DRONE_COLOURS[:6]) < set(OKABE_ITO.values())
    assert len(set(DRONE_COLOURS)) == 12
    assert LEADER_COLOUR not in DRONE_COLOURS and CLOSEST_COLOUR not in DRONE_COLOURS
    assert drone_colours(12) == list(DRONE_COLOURS) == drone_colours(range(1, 13))
    assert drone_colours([3, 15]) == [DRONE_COLOURS[2]] * 2  # whatever else is drawn
    assert animate.PALETTE == DRONE_COLOURS and animate.drone_colors([4]) == drone_colours([4])


def test_a_written_figure_keeps_its_layout_for_the_second_format(runs, tmp_path):
    from formflight.results.output import OutputDir

    fig = plot_paths(runs)
    out = OutputDir(tmp_path)
    out.write_figure("paths.png", fig)
    positions = [ax.get_position().bounds for ax in fig.axes]
    out.write_figure("paths.pdf", fig)
    assert [ax.get_position().bounds for ax in fig.axes] == positions
    assert (tmp_path / "paths.pdf").read_bytes().startswith(b"%PDF")


def test_a_large_swarm_draws_a_subset_and_the_whole_swarm_s_envelope():
    """Above MAX_DRAWN drones the error figure draws MAX_DRAWN of them (said in the title)
    and, on the log panel, the maximum and the median..90 % band of |e_i| over every drone,
    the numbers of the dataset itself; drawing 2,000 drones takes about as long as 60."""
    import time as _time

    from formflight.engines import simulate
    from formflight.results.plotting import ENVELOPE_PERCENTILES, MAX_DRAWN
    from formflight.scenario.model import paper_scenario

    sc = paper_scenario(1).with_settings(mode="sampled", duration=1.0, sample_interval=0.1)
    ds = simulate(sc)
    n, rng = 2000, np.random.default_rng(3)
    big = ds.isel(drone=np.arange(n) % ds.sizes["drone"]).assign_coords(drone=np.arange(1, n + 1))
    big["e"] = big["e"] * xr.DataArray(rng.uniform(0.5, 2.0, n), dims="drone")
    t0 = _time.perf_counter()
    fig = plot_errors([big])
    dt = _time.perf_counter() - t0
    log = np.array(fig.axes).reshape(4, 1)[3, 0]
    assert f"({MAX_DRAWN} of {n} drones drawn)" in fig.axes[0].get_title()
    norms = np.linalg.norm(big["e"].values, axis=-1)
    top = next(line for line in log.get_lines() if line.get_label() == f"max of {n} drones")
    floor = log.get_ylim()[0]
    np.testing.assert_allclose(top.get_ydata(), np.maximum(norms.max(axis=1), floor))
    band = [c for c in log.collections if c.get_label() == f"median..90 % of {n} drones"]
    assert len(band) == 1
    lo, hi = np.percentile(norms, ENVELOPE_PERCENTILES, axis=1)
    ys = band[0].get_paths()[0].vertices[:, 1]
    assert ys.min() >= min(np.maximum(lo, floor).min(), floor) * (1 - 1e-9)
    assert ys.max() <= np.maximum(hi, floor).max() * (1 + 1e-9)
    assert len([ln for ln in log.get_lines() if ln.get_label().startswith("_")]) <= MAX_DRAWN
    assert dt < 30.0


def _links_by_scipy(offsets: np.ndarray) -> tuple[tuple[int, int], ...]:
    """The formation's links as scipy's pdist and minimum spanning tree give them."""
    import scipy.sparse.csgraph
    import scipy.spatial.distance

    d = scipy.spatial.distance.squareform(scipy.spatial.distance.pdist(offsets))
    mst = scipy.sparse.csgraph.minimum_spanning_tree(d + 1e-12 * (d == 0) * (1 - np.eye(len(d))))
    i, j = mst.nonzero()
    return tuple((int(a), int(b)) for a, b in zip(i, j))


@settings(max_examples=60, deadline=None)
@given(
    st.integers(2, 40).flatmap(
        lambda n: st.tuples(
            st.just(n),
            st.integers(0, 2**32 - 1),
            st.sampled_from([1e-3, 1.0, 3.0, 1e4]),
            st.booleans(),
        )
    )
)
def test_formation_links_are_scipys_minimum_spanning_tree(case):
    """The links a figure draws (computed with the reduction, without scipy's distances)
    are the tree scipy's pdist gives, ties included: random offsets, and offsets on a
    grid of equal spacings (a wedge, a grid: many equal distances)."""
    from formflight.results.figure_data import formation_links

    n, seed, scale, on_grid = case
    rng = np.random.default_rng(seed)
    offsets = rng.integers(-3, 4, (n, 3)).astype(float) if on_grid else rng.normal(size=(n, 3))
    offsets = np.unique(offsets * scale, axis=0)
    assume(len(offsets) >= 2)
    links = formation_links(offsets)
    assert links == _links_by_scipy(offsets)
    assert len(links) == len(offsets) - 1


def test_the_figures_child_primes_itself_without_xarray_or_scipy():
    """The primed child of ``cli.runs`` (forked before the command imports anything) draws
    both figures once importing matplotlib alone of the heavy libraries: xarray and scipy
    are 0.8 s of CPU on the other core while the command starts."""
    code = (
        "import sys\n"
        "import formflight.cli.runs as runs\n"
        "runs._prime()\n"
        "print(sorted(m for m in ('xarray', 'scipy', 'pandas', 'numba') if m in sys.modules))\n"
        "print('matplotlib.figure' in sys.modules)\n"
    )
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                       timeout=300)  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert r.stdout.split("\n")[:2] == ["[]", "True"]
