"""The command's parts in forked processes: the same files as the serial path, bit for bit."""

import os
import re
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from formflight.cli import forked, runs
from formflight.cli.forked import Forked
from formflight.engines import prepare
from formflight.results.output import OutputDir, load_dataset
from formflight.scenario.model import paper_scenario

pytestmark = pytest.mark.skipif(not forked.can_fork(), reason="forked parts need Linux")


def test_a_forked_part_sends_its_value_back():
    big = np.arange(300_000.0)  # more than a pipe holds at once
    with Forked(lambda: (os.getpid(), big * 2)) as part:
        pid, value = part.result()
    assert pid != os.getpid() and np.array_equal(value, big * 2)


def test_a_failed_part_gives_none_and_the_caller_does_the_work():
    def fails() -> int:
        raise ValueError("in the child")

    assert Forked(fails).result() is None
    assert Forked(lambda: lambda: None).result() is None  # a value that does not pickle


def test_a_cancelled_part_is_killed_and_reaped_at_once():
    part = Forked(lambda: time.sleep(60))
    pid = part._pid
    start = time.monotonic()
    part.cancel()
    assert time.monotonic() - start < 5
    with pytest.raises(ChildProcessError):
        os.waitpid(pid, os.WNOHANG)  # reaped: no such child any more
    part.cancel()  # twice: nothing left to do
    assert signal.getsignal(signal.SIGINT) is not signal.SIG_DFL  # the parent's own, kept


def _paper_files(folder, cores, monkeypatch, made_by, mode="continuous"):
    """``formflight paper``'s files of three 2 s gain sets, flown and drawn on ``cores``
    (``mode = "sampled"``: streamed to their files, then drawn)."""
    for name in ("_fly", "_render"):
        work = getattr(runs, name)

        def recorded(*args, _work=work, _name=name):
            (made_by / f"{_name}-{os.getpid()}").touch()
            return _work(*args)

        monkeypatch.setattr(runs, name, recorded)
    scenarios = [paper_scenario(g).with_settings(duration=2.0, mode=mode) for g in (1, 2, 3)]
    stems = [f"gain-set-{g}" for g in (1, 2, 3)]
    figures = [f"{s}.{ext}" for s in ("errors", "paths") for ext in ("png", "pdf")]
    out = OutputDir(folder)
    with out.transaction([f"{s}.nc" for s in stems] + figures):
        results = runs.fly_and_draw(out, scenarios, stems, False, cores)
    monkeypatch.undo()
    return results, {name: (folder / name).read_bytes() for name in figures}


def _same_figures(serial_figures, side_figures):
    for name, data in serial_figures.items():
        if name.endswith(".pdf"):  # the one difference a PDF may have: when it was made
            data, other = (re.sub(rb"/CreationDate \(D:[^)]*\)", b"", d)
                           for d in (data, side_figures[name]))  # fmt: skip
            assert data == other, name
        else:
            assert data == side_figures[name], name


def test_side_by_side_gives_the_serial_files_bit_for_bit(tmp_path, monkeypatch):
    prepare([paper_scenario(1)])
    made_by = tmp_path / "pids"
    made_by.mkdir()
    serial, serial_figures = _paper_files(tmp_path / "serial", 1, monkeypatch, made_by)
    assert {p.name.split("-")[1] for p in made_by.iterdir()} == {str(os.getpid())}
    side, side_figures = _paper_files(tmp_path / "side", 2, monkeypatch, made_by)
    for work in ("_fly", "_render"):  # both parts were done in a child too
        assert {p.name for p in made_by.glob(f"{work}-*")} - {f"{work}-{os.getpid()}"}
    timing = {"wall_time_s", "history", "date_created"}
    for a, b in zip(serial, side):
        assert {k: v for k, v in a.attrs.items() if k not in timing} == {
            k: v for k, v in b.attrs.items() if k not in timing
        }
        for name, var in a.variables.items():
            other = b[name]
            assert var.dims == other.dims and var.attrs == other.attrs
            assert var.values.tobytes() == other.values.tobytes(), name
    _same_figures(serial_figures, side_figures)
    for g in (1, 3):  # a child's file (its bytes made there) and the command's own
        a, b = (load_dataset(tmp_path / d / f"gain-set-{g}.nc") for d in ("serial", "side"))
        assert all(a[v].values.tobytes() == b[v].values.tobytes() for v in a.variables)


def test_streamed_runs_are_drawn_side_by_side_from_memory(tmp_path, monkeypatch):
    """Sampled runs stream to their files; their figures are drawn by a child (errors)
    and the command (paths), the same bytes as the serial path's."""
    prepare([paper_scenario(1).with_settings(mode="sampled")])
    made_by = tmp_path / "pids"
    made_by.mkdir()
    _, serial = _paper_files(tmp_path / "serial", 1, monkeypatch, made_by, "sampled")
    assert {p.name.split("-")[1] for p in made_by.iterdir()} == {str(os.getpid())}
    results, side = _paper_files(tmp_path / "side", 2, monkeypatch, made_by, "sampled")
    # the runs themselves stay the command's (one stream at a time), the errors figure not
    assert {p.name for p in made_by.glob("_fly-*")} == set()
    assert {p.name for p in made_by.glob("_render-*")} - {f"_render-{os.getpid()}"}
    _same_figures(serial, side)
    views = runs._reduced(results)
    for ds in results:
        ds.close()  # what the figures draw no longer read from the files
    assert [name for name, _ in runs._render(runs._plot("paths"), views)] == [
        "paths.png",
        "paths.pdf",
    ]


def test_a_primed_part_primes_before_it_is_asked_and_then_works(tmp_path):
    """``prime`` runs in the child at once; ``work`` waits for the argument sent."""
    mark = tmp_path / "primed"
    part = forked.Primed(lambda: mark.write_text(str(os.getpid())), lambda a: (os.getpid(), a * 2))
    deadline = time.monotonic() + 30
    while not mark.exists() and time.monotonic() < deadline:  # primed before any send
        time.sleep(0.01)
    assert mark.exists()
    big = np.arange(300_000.0)  # more than a pipe holds at once, both ways
    part.send(big)
    pid, value = part.result()
    assert str(pid) == mark.read_text() and pid != os.getpid()
    assert np.array_equal(value, big * 2)
    with pytest.raises(RuntimeError):
        part.send(big)  # once


def test_a_primed_part_never_asked_leaves_and_a_later_child_does_not_hold_it():
    """A primed child never sent its argument ends (None); one sent it answers while a
    process forked after it, which shares its pipe, still runs."""
    unasked = forked.Primed(lambda: None, lambda a: a)
    unasked._close()  # the command's end of the pipe closed, nothing sent
    start = time.monotonic()
    assert unasked.result() is None and time.monotonic() - start < 30
    asked = forked.Primed(lambda: None, lambda a: a + 1)
    with Forked(lambda: time.sleep(60)) as later:  # holds a copy of the primed pipe
        start = time.monotonic()
        asked.send(41)
        assert asked.result() == 42
        assert time.monotonic() - start < 30
        later.cancel()
    killed = forked.Primed(lambda: time.sleep(60), lambda a: a)
    pid = killed._forked._pid
    killed.cancel()
    with pytest.raises(ChildProcessError):
        os.waitpid(pid, os.WNOHANG)  # killed and reaped


@pytest.mark.parametrize("mode", ["sampled", "continuous"])
def test_runs_are_drawn_by_the_primed_child_the_serial_bytes(mode, tmp_path, monkeypatch):
    """The primed child (forked before the flights) draws both figures, of streamed runs
    from their closed files, of runs in memory from the variables sent: the serial path's
    bytes; the command draws none of them."""
    prepare([paper_scenario(1).with_settings(mode=mode)])
    made_by = tmp_path / "pids"
    made_by.mkdir()
    _, serial = _paper_files(tmp_path / "serial", 1, monkeypatch, made_by, mode)
    for p in made_by.iterdir():
        p.unlink()
    render = runs._render

    def recorded(*args):
        (made_by / f"_render-{os.getpid()}").touch()
        return render(*args)

    monkeypatch.setattr(runs, "_render", recorded)  # before the fork: the child's too
    monkeypatch.setenv("FORMFLIGHT_THREADS", "2")
    with runs.figures_primed("run"):
        results, primed = _paper_files(tmp_path / "primed", 2, monkeypatch, made_by, mode)
        assert not runs._PRIMED  # taken by the drawing
    drawers = {p.name.split("-")[1] for p in made_by.glob("_render-*")}
    assert drawers and str(os.getpid()) not in drawers
    _same_figures(serial, primed)
    for ds in results:
        ds.close()


@pytest.mark.parametrize(
    ("args", "threads", "primed"),
    [
        (["run", "examples/paper.toml", "--mode", "sampled"], 2, 1),
        (["run", "examples/paper.toml", "--mode", "continuous"], 2, 1),
        (["paper", "--gain-set", "1"], 2, 1),
        (["paper", "--gain-set", "1"], 4, 1),
        (["run", "examples/paper.toml"], 1, 0),
        (["paper", "--gain-set", "1"], 1, 0),
    ],
)
def test_a_primed_child_draws_the_figures_given_the_cores(
    args, threads, primed, tmp_path, monkeypatch
):
    """``formflight run`` and ``paper`` fork the primed child first, from
    ``PRIME_FROM_CORES`` cores (none on one); it is waiting when the runs fly, and is asked,
    answers and is reaped by the command's end (a streamed run: sent its file; one in
    memory: sent its figure variables)."""
    from click.testing import CliRunner

    from formflight.cli.main import main

    monkeypatch.setenv("FORMFLIGHT_THREADS", str(threads))
    monkeypatch.chdir(Path(__file__).resolve().parents[1])
    waiting = []
    real = runs.fly_and_draw

    def flying(*args, **kwargs):
        waiting.append([child._forked._pid for child in runs._PRIMED])
        return real(*args, **kwargs)

    monkeypatch.setattr(runs, "fly_and_draw", flying)
    more = ["--duration", "1", "--out", str(tmp_path), "--force"]
    result = CliRunner().invoke(main, ["-q", *args, *more])
    assert result.exit_code == 0, result.output
    assert (tmp_path / "paths.png").exists() and not runs._PRIMED
    (pids,) = waiting
    assert len(pids) == primed and all(pids)
    for pid in pids:  # asked, answered and reaped
        with pytest.raises(ChildProcessError):
            os.waitpid(pid, os.WNOHANG)


def test_a_large_run_is_sent_to_the_primed_child_as_its_small_reduction(monkeypatch):
    """Whatever a run's size, the primed child is sent what its figures draw (MAX_DRAWN
    drones, the swarm's envelope and limits): 2,000 drones x 101 samples (10 MB of ``p``
    and ``e``) pickle to a tenth of that; the figures are those of the whole dataset."""
    import pickle

    import xarray as xr

    from formflight.engines import simulate
    from formflight.results.figure_data import MAX_DRAWN

    sc = paper_scenario(1).with_settings(mode="sampled", duration=10.0, sample_interval=0.1)
    ds = simulate(sc)
    n = 2000
    big = ds.isel(drone=np.arange(n) % ds.sizes["drone"]).assign_coords(drone=np.arange(1, n + 1))
    big["e"] = big["e"] * xr.DataArray(np.random.default_rng(3).uniform(0.5, 2.0, n), dims="drone")
    big["formation_offset"] = (("drone", "axis"), np.random.default_rng(4).normal(size=(n, 3)))
    sent = []
    real = forked.Primed.send
    monkeypatch.setattr(forked.Primed, "send", lambda self, x: (sent.append(x), real(self, x)))
    monkeypatch.setenv("FORMFLIGHT_THREADS", "2")
    with runs.figures_primed("run"):
        drawn = runs._draw([big], 2, lambda: None)
    (runs_sent,) = sent
    assert [r.ids.size for r in runs_sent] == [MAX_DRAWN]
    whole = big["p"].nbytes + big["e"].nbytes
    assert len(pickle.dumps(runs_sent)) < whole / 10
    alone = [*runs._render(runs._plot("errors"), [big]), *runs._render(runs._plot("paths"), [big])]
    _same_figures(dict(alone), dict(drawn))
