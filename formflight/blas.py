"""The one place that limits the BLAS libraries' threads.

formflight's linear algebra is many small LAPACK calls (Riccati equations, matrix
exponentials of a few dozen rows), not large products: with several BLAS threads each
call pays for waking and synchronising them, and on a loaded box (the node processes of a
swarm share the cores) such calls get 10-25x slower. :func:`single_threaded` limits the
BLAS libraries for a scope instead of changing the user's environment.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager


@contextmanager
def single_threaded() -> Iterator[None]:
    """One BLAS thread inside the ``with`` block, the previous limits restored after it.

    A limit reaches only the BLAS libraries loaded when it is set, so numpy's and scipy's
    are loaded here (on entry, not when this module is imported).
    """
    import numpy  # noqa: F401
    import scipy.linalg  # noqa: F401
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        yield
