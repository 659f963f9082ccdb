import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

from hypothesis import HealthCheck, settings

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
