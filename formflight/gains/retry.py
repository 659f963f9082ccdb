"""The one retry policy after a failed Riccati iteration."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np


def restart_once(
    run: Callable[[], np.ndarray], restart: Callable[[np.ndarray], None]
) -> np.ndarray:
    """Run warm-started Riccati iterations; restart the failures once and run again.

    ``run()`` iterates and returns the positions whose iteration failed (non-finite,
    not converged, or converged to a solution that is not stabilising); those ``restart``
    from the checked Hamiltonian solution (which raises :class:`RiccatiError` if even that
    fails) and ``run()`` once more. Returns the positions that failed again (empty when
    all converged): the caller raises for them, naming the first.
    """
    failed = run()
    if failed.size:
        restart(failed)
        failed = run()
    return failed
