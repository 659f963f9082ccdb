"""A long step is said when it starts, counted while it runs and timed when it ends."""

import io
import logging
import time

import pytest

from formflight.cli import waits
from formflight.cli.logs import command_logging


class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_on_a_terminal_the_seconds_count_in_place(monkeypatch):
    monkeypatch.setattr(waits, "TICK_S", 0.05)
    screen = Terminal()
    with command_logging(logging.INFO), waits.Wait(stream=screen) as wait:
        wait("compiling the kernels once (about 40 s)")
        time.sleep(0.3)
    text = screen.getvalue()
    assert text.startswith("compiling the kernels once (about 40 s) [0 s]")
    assert text.count("\rcompiling the kernels once (about 40 s) [0 s]") >= 2
    assert text.endswith("\rcompiling the kernels once (about 40 s) [done in 0 s]\n")


def test_in_a_log_a_line_now_and_then(monkeypatch, capsys):
    monkeypatch.setattr(waits, "EVERY_S", 0.1)
    with command_logging(logging.INFO), waits.Wait(stream=io.StringIO()) as wait:
        wait("drawing the figures (errors and paths)")
        time.sleep(0.35)
    lines = capsys.readouterr().err.splitlines()
    assert lines[0] == "drawing the figures (errors and paths)"
    assert lines[1] == "still drawing the figures: 0 s so far"
    assert lines[-1] == "drawing the figures: done in 0 s"


def test_quiet_unsaid_and_stopped(capsys):
    with command_logging(logging.WARNING), waits.Wait() as wait:
        wait("compiling")
    with command_logging(logging.INFO), waits.Wait():
        pass  # a warm cache: the step is never said
    with pytest.raises(KeyboardInterrupt), command_logging(logging.INFO):
        with waits.Wait(stream=io.StringIO()) as wait:
            wait("simulating")
            raise KeyboardInterrupt
    assert capsys.readouterr().err.splitlines() == ["simulating"]  # then the error's line
