"""``formflight animate``: GIF and MP4 of real result files, frames that move, the file
rules (never over a file formflight did not write) and the errors of bad input.

Few frames each (a low ``--fps`` and a high ``--speed``): a frame of the 3-D view takes
a fraction of a second to draw.
"""

from __future__ import annotations

import json

import imageio_ffmpeg
import matplotlib
import numpy as np
import pytest
import xarray as xr
from click.testing import CliRunner
from PIL import Image
from result_files import CHAIN, result_file

from formflight.cli import main
from formflight.results.animate import MAX_FRAMES, frame_times, render
from formflight.results.output import load_dataset


def animate(*args: str):
    return CliRunner().invoke(main, ["animate", *map(str, args), "--no-progress"])


@pytest.fixture(scope="module")
def continuous(tmp_path_factory):
    return result_file("continuous", tmp_path_factory)


@pytest.fixture(scope="module")
def network(tmp_path_factory):
    return result_file("network", tmp_path_factory)


def _gif_frames(path) -> list[np.ndarray]:
    with Image.open(path) as im:
        out = []
        for k in range(im.n_frames):
            im.seek(k)
            out.append(np.asarray(im.convert("RGB"), dtype=np.int16))
    return out


def test_frame_times_follow_speed_and_fps():
    t = np.linspace(0.0, 10.0, 201)
    ft = frame_times(t, fps=5, speed=2.0)  # 0.4 s apart, the last sample kept
    assert ft[0] == 0.0 and ft[-1] == 10.0
    np.testing.assert_allclose(np.diff(ft), 0.4)
    odd = frame_times(t, fps=3, speed=1.0)  # 1/3 s apart: 10 s is not on the grid
    assert odd[-1] == 10.0 and np.diff(odd)[:-1] == pytest.approx(1 / 3)
    assert frame_times(t, fps=100, speed=1e-6).size == MAX_FRAMES


def test_gif_of_a_continuous_run(continuous, tmp_path):
    out = tmp_path / "run.gif"
    res = animate(continuous, "--out", out, "--fps", "5", "--speed", "1")
    assert res.exit_code == 0, res.output
    assert f"wrote {out}" in res.output
    frames = _gif_frames(out)
    assert len(frames) == 21  # 4 s at 1 simulated s per second, 5 frames per second
    h, w, _ = frames[0].shape
    assert (w, h) == (819, 358)
    # the swarm moves: frames differ, and more so the further apart they are
    change = [np.abs(frames[k] - frames[0]).sum(axis=-1) > 60 for k in (1, 10, 20)]
    moved = [int(c.sum()) for c in change]
    assert 500 < moved[0] < moved[2], moved
    # drone 1's colour (Okabe-Ito orange) is on every frame: its marker and trail
    orange = np.array([0xE6, 0x9F, 0x00])
    for f in frames[::5]:
        assert (np.abs(f - orange).sum(axis=-1) < 40).sum() > 10


def test_mp4_of_a_network_run(network, tmp_path):
    out = tmp_path / "lossy.mp4"
    res = animate(network, "--out", out, "--fps", "5", "--speed", "2")
    assert res.exit_code == 0, res.output
    n_frames, seconds = imageio_ffmpeg.count_frames_and_secs(str(out))
    assert n_frames == 11  # 4 s, 0.4 s per frame, the last sample included
    assert seconds == pytest.approx(11 / 5, abs=0.25)
    reader = imageio_ffmpeg.read_frames(str(out))
    meta = next(reader)
    w, h = meta["size"]
    assert (w, h) == (1280, 560)
    frames = [np.frombuffer(f, dtype=np.uint8).reshape(h, w, 3).astype(np.int16) for f in reader]
    assert len(frames) == 11
    assert (np.abs(frames[-1] - frames[0]).sum(axis=-1) > 60).sum() > 2000


def test_default_output_beside_the_result_and_the_overwrite_rule(continuous, tmp_path):
    result = tmp_path / "copy.nc"
    result.write_bytes(continuous.read_bytes())
    res = animate(result, "--fps", "2", "--speed", "4")
    assert res.exit_code == 0, res.output
    made = tmp_path / "copy.mp4"
    assert made.stat().st_size > 10_000
    before = made.read_bytes()
    again = animate(result, "--fps", "2", "--speed", "4")  # even its own file: refused
    assert again.exit_code == 2 and "--force" in again.output
    assert made.read_bytes() == before
    mine = tmp_path / "mine.gif"
    mine.write_bytes(b"not formflight's")
    refused = animate(result, "--out", mine, "--fps", "2", "--speed", "4")
    assert refused.exit_code == 2
    assert "refusing to" in refused.output and "--force" in refused.output
    assert mine.read_bytes() == b"not formflight's"
    forced = animate(result, "--out", mine, "--fps", "2", "--speed", "4", "--force")
    assert forced.exit_code == 0, forced.output
    assert mine.read_bytes()[:6] == b"GIF89a"
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".formflight-staging")]


def test_bad_input_names_the_field_and_the_fix(continuous, tmp_path):
    missing = animate(tmp_path / "nothing.nc")
    assert missing.exit_code == 2
    assert "RESULT" in missing.output and "does not exist" in missing.output
    text = tmp_path / "notes.nc"
    text.write_text("hello")
    bad = animate(text)
    assert bad.exit_code == 2 and "not a netCDF file" in bad.output
    foreign = tmp_path / "foreign.nc"
    xr.Dataset({"x": ("t", np.arange(3.0))}).to_netcdf(foreign, engine="h5netcdf")
    res = animate(foreign)
    assert res.exit_code == 2 and "not a formflight result" in res.output
    assert "formflight run" in res.output
    suffix = animate(continuous, "--out", tmp_path / "film.avi")
    assert suffix.exit_code == 2
    assert "--out" in suffix.output and ".mp4 or .gif" in suffix.output
    assert not (tmp_path / "film.avi").exists()


def test_render_leaves_pyplot_and_the_backend_alone(continuous, tmp_path):
    import matplotlib.pyplot as plt

    backend, figures = matplotlib.get_backend(), plt.get_fignums()
    ffmpeg = matplotlib.rcParams["animation.ffmpeg_path"]
    ds = load_dataset(continuous)
    assert render(ds, tmp_path / "a.gif", fps=2, speed=4.0) == 3
    assert render(ds, tmp_path / "a.mp4", fps=2, speed=4.0) == 3
    assert matplotlib.get_backend() == backend
    assert plt.get_fignums() == figures
    assert matplotlib.rcParams["animation.ffmpeg_path"] == ffmpeg  # set for the call only


def test_every_edge_of_the_graph_is_drawn(continuous):
    """The animation draws one line per edge of the file's graph, at the nodes' positions."""
    from formflight.results.animate import Animation, Frames

    ds = load_dataset(continuous)
    edges = json.loads(ds.attrs["scenario"])["graph"]["edges"]
    anim = Animation(ds, Frames.from_dataset(ds, fps=2, speed=4.0))
    anim.draw(1)
    segs = anim.edge_segments
    assert len(segs) == len(edges)
    p, p0 = anim.frames.p[1], anim.frames.p0[1]
    for (a, b, _), seg in zip(edges, segs):
        start = p0 if a == 0 else p[a - 1]
        np.testing.assert_allclose(np.asarray(seg)[0], start)
        np.testing.assert_allclose(np.asarray(seg)[1], p[b - 1])


def test_a_switching_graph_is_drawn_as_it_switches(tmp_path_factory):
    from formflight.results.animate import Animation, Frames
    from formflight.results.describe import graph_edges, graph_schedule

    ds = load_dataset(result_file("switching", tmp_path_factory))
    schedule = graph_schedule(ds)
    assert [start for start, *_ in schedule] == [0.0, 1.0]
    base = graph_edges(ds)
    anim = Animation(ds, Frames.from_dataset(ds, fps=4, speed=1.0))  # frames every 0.25 s
    drawn = {}
    for k, t in enumerate(anim.frames.t):
        anim.draw(k)
        drawn[float(t)] = anim.edge_segments.copy()
    assert len(drawn[0.75]) == base[0].size == 6
    assert len(drawn[1.0]) == len(drawn[2.0]) == len(CHAIN)
    p, p0 = anim.frames.p[-1], anim.frames.p0[-1]
    for (a, b, _), seg in zip(CHAIN, drawn[2.0]):
        np.testing.assert_allclose(seg[0], p0 if a == 0 else p[a - 1])
        np.testing.assert_allclose(seg[1], p[b - 1])


def test_sigterm_while_rendering_leaves_nothing(continuous, tmp_path):
    """Stopped half way, the command says so (exit 143) and the folder is as it was."""
    import os
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    out = tmp_path / "long.mp4"
    cmd = [sys.executable, "-m", "formflight", "animate", str(continuous), "--out", str(out)]
    cmd += ["--fps", "20", "--speed", "0.01"]  # 8,001 frames: far longer than the wait
    env = {**os.environ, "PYTHONPATH": str(root), "MPLBACKEND": "Agg"}
    proc = subprocess.Popen(cmd, env=env, stderr=subprocess.PIPE, text=True)
    assert proc.stderr is not None
    seen = ""
    deadline = time.monotonic() + 240
    while "frame" not in seen and time.monotonic() < deadline:  # the progress bar is up
        seen += proc.stderr.read(1)
    assert "frame" in seen, seen
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 143, seen + err
    assert "stopped by SIGTERM; nothing was written" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_gif_defaults_and_one_colour_per_drone(continuous, tmp_path):
    """A GIF is 10 frames a second unless asked (an MP4 20: the paper's 100 s GIF is
    4.5 MB instead of 10.5); each drone has its figures' colour; a short side of the 3-D
    box gets few ticks, so that its labels do not overlap."""
    from formflight.results.animate import FPS, Animation, Frames, frame_times
    from formflight.results.plotting import drone_colours

    ds = load_dataset(continuous)
    t = ds["time"].values
    assert FPS == {"mp4": 20, "gif": 10}
    assert render(ds, tmp_path / "b.gif", speed=4.0) == frame_times(t, 10, 4.0).size
    anim = Animation(ds, Frames.from_dataset(ds, fps=2, speed=4.0))
    assert anim.colors == drone_colours(ds["drone"].values)
    box = anim.ax.get_box_aspect()
    for axis, side in zip((anim.ax.xaxis, anim.ax.yaxis, anim.ax.zaxis), box / max(box)):
        assert axis.get_major_locator()._nbins <= max(2, round(6 * side))
