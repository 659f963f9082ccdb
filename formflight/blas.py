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
from pathlib import Path

#: Prefixes of the environment variables that select numerics: the BLAS and LAPACK
#: libraries' kernels, cache sizes and threads (OpenBLAS, GotoBLAS, BLIS, MKL, OpenMP),
#: NumPy's CPU dispatch, numba's cache and code generation. Two processes whose variables
#: of these prefixes are equal compute the same numbers the same way (the node processes
#: of a swarm inherit them; the warm server serves only a command whose variables are its).
NUMERICS_ENV_PREFIXES = (
    "NUMBA_",
    "OPENBLAS_",
    "GOTO",
    "BLIS_",
    "MKL_",
    "OMP_",
    "GOMP_",
    "KMP_",
    "FLEXIBLAS",
    "NPY_",
    "VECLIB_",
    "NVPL_",
)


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


def numerics() -> list[str]:
    """What selects this process's numerics, one line per loaded BLAS library (its file,
    version and the kernel it picked for this CPU) and NumPy's CPU dispatch: equal lists
    compute the same numbers from the same inputs. Loads numpy and scipy.linalg."""
    import numpy
    import scipy.linalg  # noqa: F401
    from threadpoolctl import threadpool_info

    lines = sorted(
        f"{Path(str(i.get('filepath', '?'))).name} {i.get('internal_api', '?')} "
        f"{i.get('version', '?')} kernel {i.get('architecture', '?')}"
        for i in threadpool_info()
        if i.get("user_api") == "blas"  # (OpenMP runtimes: only threads; loaded by role)
    )
    config = getattr(numpy, "_core", None)
    umath = getattr(config, "_multiarray_umath", None)
    found = getattr(umath, "__cpu_features__", None)
    if isinstance(found, dict):
        lines.append("numpy cpu " + " ".join(k for k, on in sorted(found.items()) if on))
    return lines


def numerics_differ(mine: list[str], theirs: list[str]) -> list[str]:
    """The lines of two :func:`numerics` that disagree on what both processes loaded (a
    library one of them never loaded computes nothing there): each library by its file,
    and NumPy's CPU dispatch."""
    a = {line.split(" ", 1)[0]: line for line in mine}
    b = {line.split(" ", 1)[0]: line for line in theirs}
    differ = [k for k in a.keys() & b.keys() if a[k] != b[k]]
    return sorted([a[k] for k in differ] + [b[k] for k in differ])
