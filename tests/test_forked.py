"""The command's parts in forked processes: the same files as the serial path, bit for bit."""

import os
import re
import signal
import time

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
    views = [runs._in_memory(ds) for ds in results]
    for ds in results:
        ds.close()  # the figures' variables no longer read from the files
    assert [name for name, _ in runs._render(runs._plot("paths"), views)] == [
        "paths.png",
        "paths.pdf",
    ]
