"""``formflight run``'s check of its scenario, in a thread beside the run's set-up.

:func:`formflight.scenario.checks.check` takes seconds for large swarms (10,000 drones'
closed loops: ~1 s on two cores, 100,000: ~7 s), and what the run does before its first
tick (the output folder opened, the kernels loaded, the swarm's first gains and plant set
up) does not depend on it. So the check starts once the scenario is read, in a thread of
its own (its eigenvalue work is LAPACK's, which releases the GIL), and the run waits for
it only before its first tick (:meth:`CheckBeside.settle`, the engine's ``ready``): a
standing assumption that fails refuses the run there, with nothing written (exit status
2, as before any work); a sufficient condition that fails is a warning, and the run goes
on. The folder's opening and the kernels' loading look first (:meth:`CheckBeside.poll`),
so that a refusal found by then stops the command before more work.
"""

from __future__ import annotations

import logging
import threading
from pathlib import Path
from typing import TYPE_CHECKING

from ..errors import ScenarioError
from .exits import doing_meanwhile
from .waits import AFTER_S, Wait

if TYPE_CHECKING:
    from ..scenario.check_data import CheckReport
    from ..scenario.spec import ScenarioSpec

log = logging.getLogger(__name__)


class CheckBeside:
    """The check of ``spec`` (read from ``file``; a built-in scenario: its name), started
    now in a daemon thread (an interrupted command does not wait for it) over ``threads``
    threads of its own."""

    def __init__(
        self,
        spec: ScenarioSpec,
        file: Path | str,
        threads: int,
        progress: bool,
        overridden: bool = False,
    ) -> None:
        self.file = file
        #: whether ``spec`` has settings of the command line's (``check FILE`` sees none)
        self.overridden = overridden
        self.n_drones = spec.n_drones
        self.progress = progress
        self._report: CheckReport | None = None
        self._error: BaseException | None = None
        self._settled = False
        self._thread = threading.Thread(
            target=self._work, args=(spec, threads), name="formflight-check", daemon=True
        )
        self._thread.start()

    def _work(self, spec: ScenarioSpec, threads: int) -> None:
        from ..scenario.checks import check

        try:
            self._report = check(spec, margins=False, threads=threads)
        except BaseException as exc:  # raised in the command's thread, by settle
            self._error = exc

    def poll(self) -> None:
        """:meth:`settle` if the check is done (it refuses the run then), else nothing."""
        if not self._thread.is_alive():
            self.settle()

    def settle(self) -> None:
        """Wait for the check (said when it takes seconds), then: its error raised; a
        standing assumption that fails a :class:`ScenarioError` naming it; a sufficient
        condition that fails one warning line each. Once; later calls return at once."""
        if self._settled:
            return
        if self._thread.is_alive():
            said = f"checking {self.file} (the paper's conditions for {self.n_drones} drones)"
            with doing_meanwhile(f"checking {self.file}"), Wait(self.progress, after=AFTER_S) as w:
                w(said)
                self._thread.join()
        self._settled = True
        if self._error is not None:
            raise self._error
        report = self._report
        assert report is not None
        if report.status == 2:
            failed = [c for c in report.failures("standing") if c.ok is False]
            raise ScenarioError(
                "; ".join(c.name for c in failed),
                f"a standing assumption fails ({'; '.join(c.detail for c in failed)}): "
                f"nothing was run ({self._see()})",
                str(self.file),
            )
        if report.status == 1:
            for c in report.failures("sufficient"):
                log.warning("%s: %s: %s", self.file, c.name, c.detail)
            log.warning(
                "the paper's sufficient conditions do not all hold, so convergence is "
                "not guaranteed; running anyway (%s)",
                self._see(),
            )

    def _see(self) -> str:
        """Where the user reads every condition."""
        if not isinstance(self.file, Path):  # a built-in scenario with the command's settings
            return "checked with the command line's settings"
        report = f"`formflight check {self.file}` reports every condition"
        if self.overridden:
            return f"checked with the command line's settings; {report} of the file's own"
        return report
