"""An animation of one run, from its result dataset alone (``formflight animate``).

Left: the swarm in 3-D — each drone a marker with a fading trail, the virtual leader's
point and path ``p0``, and the communication graph's edges in force at the frame's time
as arrows from sender to receiver (the leader's from its point). Right: the
tracking-error norms ``|e_i(t)|`` with ``max_i |e_i|`` and a cursor at the frame's time.
Frames are taken at evenly spaced simulated times (``speed`` simulated seconds per second
of video at ``fps`` frames per second), interpolated linearly between the result's
samples.

Figures are made with :class:`matplotlib.figure.Figure` and the Agg canvas, never through
pyplot: the caller's matplotlib backend and state are left alone.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from io import BytesIO
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

from . import describe
from .plotting import DRONE_COLOURS, FILTER_COLOUR, LEADER_COLOUR, drone_colours

#: The drones' colours by number, as in every figure (:mod:`formflight.results.plotting`)
PALETTE = DRONE_COLOURS
LEADER_COLOR = LEADER_COLOUR
GRAPH_COLOR = "#7F7F7F"
FILTER_COLOR = FILTER_COLOUR
#: the file types ``render`` writes, by suffix
FORMATS = {".mp4": "mp4", ".gif": "gif"}
#: a run of this many simulated seconds lasts about ``VIDEO_SECONDS`` by default
VIDEO_SECONDS = 20.0
#: at most this many frames, whatever ``fps`` and ``speed`` ask (about 8 min at 20 fps)
MAX_FRAMES = 10_000
#: resolution of GIF frames (MP4: 100 dpi, 1280 x 560 pixels)
GIF_DPI = 64
#: frames per second by default: an MP4's, and a GIF's (each GIF frame is a whole picture:
#: 10 frames a second keep the paper's 100 s run, 20 s of animation, near 5 MB)
FPS = {"mp4": 20, "gif": 10}
#: at most this many drones get a legend entry of their own
MAX_LEGEND = 10


def default_speed(ds: xr.Dataset) -> float:
    """Simulated seconds per second of video such that the run lasts ``VIDEO_SECONDS``."""
    t = ds["time"].values
    return max(float(t[-1] - t[0]), 1e-9) / VIDEO_SECONDS


def frame_times(t: np.ndarray, fps: int, speed: float) -> np.ndarray:
    """Simulated times (s) of the frames: every ``speed / fps`` s from ``t[0]``, the last
    sample always included; shape (F,), F <= :data:`MAX_FRAMES`."""
    step = speed / fps
    span = float(t[-1] - t[0])
    count = min(int(np.floor(span / step + 1e-9)) + 1, MAX_FRAMES)
    times = t[0] + step * np.arange(count)
    if times[-1] < t[-1] - 1e-9 * max(1.0, abs(t[-1])):
        times = np.append(times[: MAX_FRAMES - 1], t[-1])
    return np.asarray(times)


def _interp(t: np.ndarray, values: np.ndarray, at: np.ndarray) -> np.ndarray:
    """``values`` (T, ...) linearly interpolated at the times ``at`` (F,) -> (F, ...)."""
    flat = values.reshape(values.shape[0], -1)
    out = np.empty((at.size, flat.shape[1]))
    for c in range(flat.shape[1]):
        out[:, c] = np.interp(at, t, flat[:, c])
    return out.reshape(at.size, *values.shape[1:])


def drone_colors(drones: Sequence[int] | np.ndarray | int) -> list[str]:
    """The colours of the drones numbered ``drones`` (an int ``n``: drones 1..n), the same
    as in the figures (:func:`formflight.results.plotting.drone_colours`)."""
    return drone_colours(drones)


@dataclass(frozen=True)
class Frames:
    """What the frames show, at the frame times ``t`` (F,): drone positions ``p``
    (F, N, 3), the leader ``p0`` (F, 3), error norms ``err`` (F, N) in m."""

    t: np.ndarray
    p: np.ndarray
    p0: np.ndarray
    err: np.ndarray
    #: (F, N) bool: the safety filter changed the drone's command in the sample period
    #: holding the frame (all False without the filter)
    filtered: np.ndarray | None = None

    @classmethod
    def from_dataset(cls, ds: xr.Dataset, fps: int, speed: float) -> Frames:
        t = ds["time"].values.astype(float)
        at = frame_times(t, fps, speed)
        err = np.linalg.norm(ds["e"].values, axis=-1)
        filtered = None
        if "filter_active" in ds:  # a sample covers the period before it
            k = np.clip(np.searchsorted(t, at, side="left"), 0, t.size - 1)
            filtered = np.asarray(ds["filter_active"].values)[k] > 0
        return cls(
            t=at,
            p=_interp(t, ds["p"].values, at),
            p0=_interp(t, ds["p0"].values, at),
            err=_interp(t, err, at),
            filtered=filtered,
        )


def _trail_segments(path: np.ndarray) -> np.ndarray:
    """Segments (K-1, 2, 3) joining consecutive points of ``path`` (K, 3)."""
    return np.stack([path[:-1], path[1:]], axis=1)


def _fade(color: str, count: int) -> np.ndarray:
    """RGBA (count, 4) of ``color``, transparent at the oldest segment, opaque at the newest."""
    from matplotlib.colors import to_rgba

    rgba = np.tile(to_rgba(color), (max(count, 0), 1))
    rgba[:, 3] = np.linspace(0.05, 0.9, count) if count else []
    return rgba


class Animation:
    """The figure of one run and how to draw frame ``k`` on it (:meth:`draw`)."""

    def __init__(self, ds: xr.Dataset, frames: Frames, trail_s: float | None = None) -> None:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
        from matplotlib.lines import Line2D
        from matplotlib.ticker import MaxNLocator
        from mpl_toolkits.mplot3d.art3d import Line3DCollection

        self.frames = frames
        n = frames.p.shape[1]
        self.drones = [int(d) for d in ds["drone"].values]
        self.colors = drone_colors(self.drones)
        self.schedule = describe.graph_schedule(ds)  # the graph over time
        span_t = float(frames.t[-1] - frames.t[0])
        self.trail = max(2, round((trail_s or span_t / 8) / max(_dt(frames.t), 1e-12)))

        fig = Figure(figsize=(12.8, 5.6), dpi=100)
        FigureCanvasAgg(fig)
        self.fig = fig
        ax: Any = fig.add_axes((0.12, 0.02, 0.48, 0.9), projection="3d")
        ex = fig.add_axes((0.7, 0.12, 0.28, 0.72))
        self.ax, self.ex = ax, ex
        name = str(ds.attrs.get("scenario_name", ""))
        fig.text(0.01, 0.96, f"formflight: {name}", fontsize=12, weight="bold", va="top")
        self.clock = fig.text(0.01, 0.91, "", fontsize=11, family="monospace", va="top")

        everything = np.concatenate([frames.p.reshape(-1, 3), frames.p0])
        finite = everything[np.isfinite(everything).all(axis=1)]
        lo, hi = finite.min(axis=0), finite.max(axis=0)
        pad = 0.05 * np.maximum(hi - lo, 1e-6)
        ax.set_xlim(lo[0] - pad[0], hi[0] + pad[0])
        ax.set_ylim(lo[1] - pad[1], hi[1] + pad[1])
        ax.set_zlim(lo[2] - pad[2], hi[2] + pad[2])
        span = np.maximum(hi - lo, 1e-6)
        box = np.clip(span / span.max(), 0.4, 1.0)
        ax.set_box_aspect(tuple(box))
        for axis, name, side in zip((ax.xaxis, ax.yaxis, ax.zaxis), "xyz", box):
            # a short side of the box gets few ticks, so that its labels never overlap
            axis.set_major_locator(MaxNLocator(int(np.clip(round(6 * side), 2, 5))))
            axis.set_label_text(f"{name} (m)")
        ax.tick_params(labelsize=8, pad=0)

        p0 = frames.p0
        ax.plot(p0[:, 0], p0[:, 1], p0[:, 2], color=LEADER_COLOR, lw=0.8, ls="--", alpha=0.5)
        (self.leader,) = ax.plot([], [], [], "*", color=LEADER_COLOR, ms=13)
        self.graph = Line3DCollection(np.zeros((0, 2, 3)), colors=GRAPH_COLOR, lw=0.9)
        ax.add_collection3d(self.graph, autolim=False)
        self.heads: Any = None  # the arrow heads of the graph's edges, redrawn per frame
        self.trails: list[Any] = []
        self.markers: list[Any] = []
        for i in range(n):
            trail = Line3DCollection(np.zeros((0, 2, 3)), lw=1.6)
            ax.add_collection3d(trail, autolim=False)
            self.trails.append(trail)
            (m,) = ax.plot([], [], [], "o", color=self.colors[i], ms=7, mec="k", mew=0.5)
            self.markers.append(m)

        handles = [
            Line2D([], [], marker="*", ls="--", color=LEADER_COLOR, ms=11, label="leader $p_0$"),
            Line2D(
                [],
                [],
                color=GRAPH_COLOR,
                marker=">",
                label="communication graph" + (" (switching)" if len(self.schedule) > 1 else ""),
            ),
        ]
        if n <= MAX_LEGEND:
            handles += [
                Line2D([], [], marker="o", ls="", color=c, mec="k", label=f"drone {d}")
                for c, d in zip(self.colors, self.drones)
            ]
        else:
            handles.append(Line2D([], [], marker="o", ls="", color=PALETTE[0], label=f"{n} drones"))
        fig.legend(
            handles=handles,
            loc="upper left",
            fontsize=8,
            bbox_to_anchor=(0.005, 0.86),
            frameon=False,
        )

        t_all = ds["time"].values  # the curves at every sample, not only the frames'
        err = np.linalg.norm(ds["e"].values, axis=-1)
        for i in range(n):
            ex.plot(t_all, _positive(err[:, i]), color=self.colors[i], lw=0.9, alpha=0.8)
        ex.plot(t_all, _positive(np.nanmax(err, axis=1)), color="k", lw=1.6, label="max")
        ex.set_yscale("log")
        ex.set_xlim(frames.t[0], frames.t[-1])
        ex.set_xlabel("time (s)")
        ex.set_ylabel(r"$|e_i|$ (m)")
        ex.set_title("tracking error |e_i| per drone (black: the largest)", fontsize=10)
        ex.grid(alpha=0.3, which="major")
        if "filter_active" in ds:  # where the safety filter changed some drone's command
            acting = np.asarray(ds["filter_active"].values).max(axis=1) > 0
            dt = _dt(t_all)
            for a, b in _spans(acting):
                ex.axvspan(t_all[a] - dt, t_all[b - 1], color=FILTER_COLOR, alpha=0.15, lw=0)
            handles.append(Line2D([], [], marker="o", ls="", color="w", mec=FILTER_COLOR,
                                  mew=2.0, label="safety filter acting"))  # fmt: skip
            fig.legends[-1].remove()
            fig.legend(handles=handles, loc="upper left", fontsize=8,
                       bbox_to_anchor=(0.005, 0.86), frameon=False)  # fmt: skip
        self.cursor = ex.axvline(frames.t[0], color="0.3", lw=1.2, ls="--")  # no drone's colour

    def draw(self, k: int) -> None:
        """Put frame ``k`` on the figure (its artists only; the canvas draws on grab)."""
        f = self.frames
        p, p0 = f.p[k], f.p0[k]
        start = max(0, k - self.trail)
        for i, (trail, m) in enumerate(zip(self.trails, self.markers)):
            segs = _trail_segments(f.p[start : k + 1, i])
            trail.set_segments(segs)
            trail.set_color(_fade(self.colors[i], len(segs)))
            m.set_data_3d([p[i, 0]], [p[i, 1]], [p[i, 2]])
            acting = f.filtered is not None and bool(f.filtered[k, i])
            m.set_markeredgecolor(FILTER_COLOR if acting else "k")
            m.set_markeredgewidth(2.0 if acting else 0.5)
        self.leader.set_data_3d([p0[0]], [p0[1]], [p0[2]])
        nodes = np.vstack([p0[None, :], p])  # node 0: the leader, node i: drone i
        src, dst, _ = describe.graph_at(self.schedule, float(f.t[k]))
        a, b = nodes[src], nodes[dst]
        self.edge_segments = np.stack([a, b], axis=1)  # (E, 2, 3): sender, receiver
        self.graph.set_segments(self.edge_segments)
        if self.heads is not None:
            self.heads.remove()
        # a short arrow near each receiver shows the direction (sender -> receiver)
        tip = a + 0.85 * (b - a)
        d = 0.12 * (b - a)
        self.heads = self.ax.quiver(
            *(tip - d).T,
            *d.T,
            color=GRAPH_COLOR,
            arrow_length_ratio=0.9,
            lw=1.2,
            normalize=False,
        )
        clock = f"t = {f.t[k]:7.2f} s    max |e_i| = {np.nanmax(f.err[k]):8.3g} m"
        if f.filtered is not None:
            clock += f"    filter acting on {int(f.filtered[k].sum())}"
        self.clock.set_text(clock)
        self.cursor.set_xdata([f.t[k], f.t[k]])


def _spans(flags: np.ndarray) -> list[tuple[int, int]]:
    """``[(start, end), ...]``: the runs of True in ``flags`` (T,), as index ranges."""
    edges = np.diff(np.concatenate([[0], flags.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(edges == 1).tolist(), np.flatnonzero(edges == -1).tolist()))


def _dt(t: np.ndarray) -> float:
    return float(np.diff(t).mean()) if t.size > 1 else 1.0


def _positive(x: np.ndarray) -> np.ndarray:
    """``x`` with values <= 0 as NaN (a log axis cannot show them)."""
    return np.where(x > 0, x, np.nan)


def _gif_writer(fps: int) -> Any:
    """Matplotlib's Pillow GIF writer, keeping each frame as 256 colours (a third of the
    memory of RGB frames: all frames are held until the file is written); octree
    quantisation keeps the drones' few-pixel colours, which median cut merges away."""
    from matplotlib.animation import PillowWriter
    from PIL import Image

    class PalettedPillowWriter(PillowWriter):
        _frames: list[Any]

        def grab_frame(self, **savefig_kwargs: Any) -> None:
            buf = BytesIO()
            self.fig.savefig(buf, format="rgba", dpi=self.dpi)
            im = Image.frombuffer("RGBA", self.frame_size, buf.getvalue(), "raw", "RGBA", 0, 1)
            self._frames.append(im.convert("RGB").quantize(256, Image.Quantize.FASTOCTREE))

    return PalettedPillowWriter(fps=fps)


def _ffmpeg() -> str:
    import imageio_ffmpeg

    return str(imageio_ffmpeg.get_ffmpeg_exe())


def _mp4_writer(fps: int) -> Any:
    """Matplotlib's ffmpeg writer (H.264, yuv420p), run with ``animation.ffmpeg_path`` set
    to :func:`_ffmpeg`."""
    from matplotlib.animation import FFMpegWriter

    return FFMpegWriter(
        fps=fps, codec="libx264", extra_args=["-pix_fmt", "yuv420p", "-crf", "23", "-f", "mp4"]
    )


def render(
    ds: xr.Dataset,
    path: str | Path,
    fps: int | None = None,
    speed: float | None = None,
    progress: Callable[[Iterable[int]], Iterable[int]] | None = None,
) -> int:
    """Write the animation of ``ds`` to ``path`` (``.mp4`` or ``.gif``, by its suffix);
    returns the number of frames. ``fps``: frames per second (default :data:`FPS` of the
    file type); ``speed``: simulated seconds per second of video (default
    :func:`default_speed`); ``progress`` wraps the frame indices (a progress bar).
    """
    import matplotlib

    path = Path(path)
    kind = FORMATS.get(path.suffix.lower())
    if kind is None:
        raise ValueError(f"unknown animation file type {path.suffix!r}; use .mp4 or .gif")
    fps = fps or FPS[kind]
    frames = Frames.from_dataset(ds, fps, speed or default_speed(ds))
    anim = Animation(ds, frames)
    writer = _mp4_writer(fps) if kind == "mp4" else _gif_writer(fps)
    indices: Iterable[int] = range(frames.t.size)
    dpi = anim.fig.dpi if kind == "mp4" else GIF_DPI  # GIFs hold every frame in memory
    # the ffmpeg binary that imageio-ffmpeg ships, for this call only (rcParams restored)
    rc: dict[Any, Any] = {"animation.ffmpeg_path": _ffmpeg()} if kind == "mp4" else {}
    with matplotlib.rc_context(rc), writer.saving(anim.fig, str(path), dpi=dpi):
        for k in progress(indices) if progress else indices:
            anim.draw(k)
            writer.grab_frame()
    return int(frames.t.size)
