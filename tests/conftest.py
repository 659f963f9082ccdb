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


def pytest_configure(config):
    """Compile the numba kernels once, before any test starts drone processes."""
    from formflight.engines import warm_up

    warm_up()


@pytest.fixture(autouse=True, scope="session")
def _one_blas_thread():
    """The tests run their small LAPACK calls as formflight's own commands do."""
    with single_threaded():
        yield
