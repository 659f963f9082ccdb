import os
import time

import pytest
from hypothesis import HealthCheck, settings

from formflight.blas import single_threaded

settings.register_profile(
    "formflight",
    deadline=None,
    max_examples=40,
    suppress_health_check=[HealthCheck.too_slow],
    derandomize=True,
)
settings.load_profile("formflight")

# The suite's commands run in their own processes: a warm server the developer keeps
# (`formflight serve`) would serve them otherwise (tests/test_server.py starts its own).
os.environ["FORMFLIGHT_SERVER"] = "0"


def pytest_collection_finish(session):
    """Compile the numba kernels once, before any test starts drone processes: after
    pytest's header, said with its estimate and then with the time it took."""
    from formflight.engines import warm_up as warm_up_all
    from formflight.engines.compile import MODES, warm_up

    terminal = session.config.pluginmanager.get_plugin("terminalreporter")
    said = []

    def notice(line: str) -> None:
        said.append(time.monotonic())
        if terminal is not None:
            terminal.write_line(f"{line} (before the first test)")

    warm_up(MODES, notice)
    warm_up_all(notice=False)  # and the stacked Riccati iteration (the modes are loaded)
    if said and terminal is not None:
        terminal.write_line(f"compiled the kernels in {time.monotonic() - said[0]:.0f} s")


@pytest.fixture(autouse=True, scope="session")
def _one_blas_thread():
    """The tests run their small LAPACK calls as formflight's own commands do."""
    with single_threaded():
        yield
