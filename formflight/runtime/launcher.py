"""``formflight swarm``: the leader, the plant and one OS process per drone, over Zenoh.

The launcher picks the run's session id and loopback ports, writes the run spec (no key)
and the scenario to a private temporary folder, hands the swarm key to each child through
an inherited pipe (never on a command line, on disk or in a child's environment; children
get only the variables of :func:`~formflight.runtime.spec.child_env`), waits until every
child reports its links up, gives them a common start epoch, injects the requested faults
(``--kill``, ``--restart-after``) and stops them; :mod:`~formflight.runtime.flight` then has
the children's logs read back into the same result dataset and figures as ``formflight
run``, plus per-link message statistics.

Across machines (``SwarmOptions.hosts``) a launcher runs only its share of the nodes, as
clients of Zenoh routers, and meets the other launchers through
:mod:`~formflight.runtime.rendezvous` for the session id, the start epoch and (at the
recorder, the launcher that runs the plant) their logs.

Children (:mod:`~formflight.runtime.child`) run in their own sessions (process groups):
the launcher stops them with SIGTERM then SIGKILL on every way out (normal end, error,
Ctrl-C, SIGTERM, interpreter exit). If the launcher itself is killed, each child sees its
stdin pipe close (and gets SIGTERM from the kernel on Linux) and stops at its next tick,
and the launcher's janitor (:mod:`~formflight.runtime.janitor`) removes the folder.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import queue
import secrets
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from ..blas import numerics
from ..scenario import Scenario
from .events import Event, SwarmError
from .forkserver import ForkServer
from .hosts import NodeSet
from .inputs import free_ports
from .janitor import Janitor
from .kept import KeptMeta, keep, kept_folder
from .options import Kill, SwarmOptions, node_transport
from .process import Child
from .rendezvous import Recorder, Rendezvous
from .silence import Silences
from .spec import SPAWNED_ENV, RunSpec, child_env, node_name, node_names, save_scenario

log = logging.getLogger(__name__)

#: Seconds between "all ready" and the start epoch.
START_MARGIN = 0.5
#: Seconds the launcher waits past the last tick before it stops the children.
END_GRACE = 10.0
#: Seconds without a tick record from a running node after which it is reported stalled
#: (every node logs a record each period: 20-100 ms; a node that loses the CPU on a loaded
#: box is late by milliseconds, one stopped by SIGSTOP or hung stays silent).
STALL_AFTER = 1.0


def exit_cause(rc: int, stopped_by: str | None) -> str:
    """Why a node process ended, from its exit status and its ``STOPPED`` line."""
    if rc < 0:
        try:
            return f"killed by {signal.Signals(-rc).name}"
        except ValueError:
            return f"killed by signal {-rc}"
    if stopped_by:
        return f"stopped by {stopped_by} (exit status {rc})"
    return f"exit status {rc}"


class Launcher:
    """Starts, supervises and stops the node processes of one run."""

    def __init__(
        self,
        scenario: Scenario,
        key: bytes,
        opts: SwarmOptions,
        rendezvous: Rendezvous | None = None,
    ) -> None:
        self.sc = scenario
        self.key = key
        self.opts = opts
        s = scenario.simulation
        self.rate = s.rate_hz
        self.dt = 1.0 / self.rate
        self.n_ticks = round(s.duration * self.rate)
        #: across machines: the other launchers, and the nodes this one runs
        self.rendezvous = rendezvous
        self.transport = node_transport(opts.transport, rendezvous is not None)
        self.local = (
            NodeSet.everything(scenario.n_drones) if rendezvous is None else rendezvous.plan.local
        )
        self.session = secrets.randbits(64) if rendezvous is None else rendezvous.session
        self.swarm = f"{self.session:016x}"
        self.children: list[Child] = []
        self.forkserver: ForkServer | None = None  # opts.fork_server: started with the nodes
        self.lines: queue.Queue[tuple[Child, str]] = queue.Queue()
        self.events: list[Event] = []
        self.failures: list[str] = []
        self.epoch: float | None = None
        self.plant_back = 0.0  # wall clock at which the plant resumed after a stall
        #: the links the drones found silent in flight
        self.silences = Silences(self.dt, max(1, round(opts.stale_after * self.rate)))
        self.run_dir = Path(tempfile.mkdtemp(prefix="formflight-swarm-"))
        os.chmod(self.run_dir, 0o700)
        self.spec_path = self.run_dir / "spec.json"
        self._cleaned = False
        self.keep_dir = opts.keep_logs  # the run folder outlives the launcher's clean-up
        #: removes the folder (keeping a helper's node logs) if this process is killed
        self.janitor = Janitor(self.run_dir, self._env())
        if rendezvous is not None:  # across machines no launcher loses its nodes' logs
            self.keep_if_killed()

    # -- processes ------------------------------------------------------------------------

    def _env(self) -> dict[str, str]:
        root = str(Path(__file__).resolve().parent.parent.parent)  # this checkout, not another
        return child_env(os.environ, self.key, root)

    def _key_pipe(self) -> int:
        """The read end of a pipe that holds the key (hex) and is closed for writing."""
        r, w = os.pipe()
        try:
            os.write(w, self.key.hex().encode())  # 64-odd bytes: far below a pipe's buffer
        finally:
            os.close(w)
        return r

    def spawn(
        self,
        role: str,
        index: int | None = None,
        incarnation: int = 0,
        floor: int = 0,
        standby: bool = False,
    ) -> Child:
        """Start one node process (``standby``: pre-imported, waiting for ``GO``)."""
        argv = [sys.executable, "-m", "formflight.runtime.child", role, str(self.spec_path)]
        if index is not None:
            argv += ["--index", str(index)]
        argv += ["--incarnation", str(incarnation), "--floor", str(floor)]
        if standby:
            argv.append("--standby")
        name = node_name(role, index)
        env = self._env()
        env[SPAWNED_ENV] = repr(time.time())
        key_fd = self._key_pipe()
        argv += ["--key-fd", str(key_fd)]
        try:
            child = Child(
                role,
                index,
                incarnation,
                argv,
                env,
                self.run_dir / f"{name}.{incarnation}.log",
                self.lines,
                pass_fds=(key_fd,),
                server=self.forkserver,
            )
        finally:
            os.close(key_fd)
        child.standby = standby
        self.children.append(child)
        self.janitor.node(child.proc.pid)
        return child

    @property
    def kept_dir(self) -> Path:
        """Where a launcher across machines keeps its nodes' logs that did not reach the
        recorder (:mod:`.kept`)."""
        assert self.rendezvous is not None
        return kept_folder(Path.cwd(), self.rendezvous.plan.host, self.session)

    def kept_meta(self, failures: list[str] | None = None) -> KeptMeta:
        """This launcher's :class:`~.kept.KeptMeta` as of now."""
        rv = self.rendezvous
        assert rv is not None
        events = [*self.events, *rv.events]
        return KeptMeta(
            session=self.session,
            host=rv.plan.host,
            nodes=str(self.local),
            events=[(e.t, e.what, e.fault) for e in sorted(events, key=lambda e: e.t)],
            failures=list(self.failures + rv.failures if failures is None else failures),
        )

    def keep_if_killed(self) -> None:
        """Have the janitor keep this launcher's node logs if it is killed from now on."""
        self.janitor.keep(self.kept_dir, self.kept_meta().to_dict())

    def keep_logs(self, failures: list[str], why: str) -> Path:
        """Keep this launcher's node logs (they did not reach the recorder)."""
        meta = self.kept_meta(failures)
        meta.why = why
        return keep(self.run_dir, self.kept_dir, meta)

    def cleanup(self) -> None:
        """Stop every child, remove the run folder (unless it is kept); idempotent."""
        if self._cleaned:
            return
        self._cleaned = True
        self.stop_children()
        if not self.keep_dir:
            shutil.rmtree(self.run_dir, ignore_errors=True)
        self.janitor.done()

    def stop_children(self) -> None:
        """Stop every child (SIGTERM, then SIGKILL after 3 s); idempotent."""
        live = [c for c in self.children if c.alive()]
        for c in live:
            c.signal(signal.SIGTERM)
        deadline = time.monotonic() + 3.0
        for c in live:
            with contextlib.suppress(subprocess.TimeoutExpired):
                c.proc.wait(max(0.0, deadline - time.monotonic()))
        for c in self.children:
            if c.alive():
                c.signal(signal.SIGKILL)
                with contextlib.suppress(subprocess.TimeoutExpired):
                    c.proc.wait(2.0)
            c.close()
        if self.forkserver is not None:
            self.forkserver.close()

    # -- the run ----------------------------------------------------------------------------

    def flight_time(self) -> float:
        """Seconds since the start epoch (0 before it)."""
        return time.time() - self.epoch if self.epoch is not None else 0.0

    def _event(self, what: str, t: float | None = None) -> None:
        self.events.append(Event(self.flight_time() if t is None else t, what))

    def _fault(self, what: str, detail: str = "", t: float | None = None) -> None:
        """Something nobody asked for: an event, and a failure of the run."""
        self.events.append(Event(self.flight_time() if t is None else t, what, fault=True))
        self.failures.append(what + (f"; {detail}" if detail else ""))

    def _pump(self, timeout: float) -> None:
        """Handle the children's stdout lines for up to ``timeout`` s."""
        end = time.monotonic() + timeout
        while True:
            try:
                child, line = self.lines.get(timeout=max(0.0, end - time.monotonic()))
            except queue.Empty:
                return
            if line.split(" ", 1)[0] == "READY":
                child.zid = line.split(" ", 1)[1] if " " in line else None
                child.ready = True
                child.ready_at = time.time()
                if self.epoch is not None:  # a restarted node joins the running swarm
                    child.send(f"START {self.epoch!r}")
                    self._event(f"{child.name} (restart {child.incarnation}) rejoined")
            elif line.startswith("LINK ") and child.index is not None:
                ev = self.silences.heard(child.index, line)
                if ev is not None:
                    self.events.append(ev)
            elif line == "DONE":
                child.done = True
            elif line.startswith("STOPPED "):
                child.stopped_by = line.split(None, 1)[1]
            if time.monotonic() >= end:
                return

    def _pump_queued(self) -> None:
        """Handle the lines already read from the children, without waiting."""
        while not self.lines.empty():
            self._pump(0.0)

    def _check_exits(self) -> None:
        """Every node that exited: expected (flew to the end, injected kill, retired by the
        launcher) or a fault, with its cause (signal or exit status)."""
        for c in self.children:
            rc = c.proc.poll()
            if rc is None or c.reported:
                continue
            c.reported = True
            if c.killed:
                self._event(f"{c.name} killed (SIGKILL, injected); exit status {rc}")
                continue
            if not c.done:  # its last line (DONE, STOPPED <cause>) may not be read yet
                c.drain(2.0)
                self._pump_queued()
            if (c.done and rc == 0) or c.retired:
                continue
            what = f"{c.name} stopped before the end: {exit_cause(rc, c.stopped_by)}"
            tail = c.log_tail()
            self._fault(what, f"last log lines:\n{tail}" if tail else "")
            if c.role == "plant":
                raise SwarmError(
                    f"the plant process {what.split(': ', 1)[1]} at t = "
                    f"{self.flight_time():.2f} s (no results without it): {tail}"
                )

    def _check_stalls(self) -> None:
        """Report a running node whose tick log has not grown for :data:`STALL_AFTER` s, and
        how long the silence lasted once it ticks again."""
        assert self.epoch is not None
        now = time.time()
        flying = now - self.epoch < self.sc.simulation.duration
        plant = self.plant
        for c in self.children:
            if c.standby or not c.ready or c.killed or c.retired or not c.alive():
                continue
            last = max(c.last_tick_at() or 0.0, self.epoch, c.ready_at or 0.0)
            if c.role == "drone":  # a drone ticks only once it has its state from the plant
                last = max(last, self.plant_back)
            if c.stalled_since is not None:
                if last > c.stalled_since:
                    self._stall_over(c, last)
            elif flying and now - last > STALL_AFTER:
                if c.role == "drone" and plant is not None and plant.stalled_since is not None:
                    continue  # it waits for the plant's state: the plant is the fault
                c.stalled_since = last
                self._event(
                    f"{c.name} silent: no tick for {STALL_AFTER:g} s (process alive)",
                    t=last - self.epoch,
                )

    def _stall_over(self, c: Child, resumed: float | None) -> None:
        assert self.epoch is not None and c.stalled_since is not None
        since = c.stalled_since - self.epoch
        if c.role == "plant":
            self.plant_back = resumed or time.time()
        if resumed is None:
            self._fault(f"{c.name} stalled from t = {since:.2f} s to the end", t=since)
        else:
            self._fault(
                f"{c.name} stalled {resumed - c.stalled_since:.2f} s (no tick logged)", t=since
            )
        c.stalled_since = None

    def _write_spec(self) -> RunSpec:
        """The scenario and the run spec, into the run folder."""
        scenario_file = self.run_dir / "scenario.pkl"
        save_scenario(scenario_file, self.sc)
        names = node_names(self.sc.n_drones)
        rv = self.rendezvous
        udp = self.transport == "udp"
        spec = RunSpec(
            session=self.session,
            swarm=self.swarm,
            n_ticks=self.n_ticks,
            rate_hz=self.rate,
            ports={} if rv is not None else dict(zip(names, free_ports(len(names), udp))),
            run_dir=str(self.run_dir),
            scenario_file=str(scenario_file),
            stale_after=max(1, round(self.opts.stale_after * self.rate)),
            hold=max(1, round(self.opts.hold * self.rate)),
            launcher_pid=os.getpid(),
            # across machines a node waits for its subscribers as long as its launcher does
            routers=[] if rv is None else list(rv.plan.routers),
            link_timeout=20.0 if rv is None else self.opts.ready_timeout,
            numerics=numerics(),
            transport=self.transport,
        )
        spec.save(self.spec_path)
        return spec

    def _spawn_all(self, kills: list[Kill]) -> dict[int, list[Child]]:
        """The plant, the leader, the drones (those this launcher runs), and a standby per
        restart to come."""
        if self.opts.fork_server and self.forkserver is None:
            self.forkserver = ForkServer(
                self.spec_path, self._env(), self.run_dir / "forkserver.log", 60.0
            )
        if self.local.plant:
            self.spawn("plant")
        if self.local.leader:
            self.spawn("leader")
        for i in sorted(self.local.drones):
            self.spawn("drone", i)
        spares: dict[int, list[Child]] = {}
        if self.opts.restart_after is not None:  # pre-imported interpreters for the restarts
            count: dict[int, int] = {}
            for k in kills:
                count[k.drone] = count.get(k.drone, 0) + 1
                spares.setdefault(k.drone, []).append(
                    self.spawn("drone", k.drone, count[k.drone], standby=True)
                )
        return spares

    @property
    def plant(self) -> Child | None:
        """The plant's process, if this launcher runs it."""
        return next((c for c in self.children if c.role == "plant"), None)

    def _epoch(self) -> float | None:
        """The start epoch once every local node (not the standbys) has its links up and,
        across machines, every other launcher's too."""
        if not all(c.ready for c in self.children if not c.standby):
            if self.rendezvous is not None:
                self.rendezvous.poll(None)
            return None
        if self.rendezvous is None:
            return time.time() + START_MARGIN
        zids = {c.name: c.zid or "" for c in self.children if not c.standby}
        return self.rendezvous.poll(zids)

    def _wait_ready(self) -> None:
        """Until :meth:`_epoch` gives the start epoch; then every local node gets it."""
        timeout = self.opts.ready_timeout
        deadline = time.monotonic() + timeout
        while (epoch := self._epoch()) is None:
            self._pump(0.1)
            for c in self.children:
                if not c.alive() and not c.ready:
                    raise SwarmError(
                        f"{c.name} exited during start-up (status {c.proc.returncode}):\n"
                        + c.log_tail()
                    )
            if time.monotonic() > deadline:
                late = [c.name for c in self.children if not c.ready and not c.standby]
                if not late and isinstance(self.rendezvous, Recorder):
                    late = self.rendezvous.missing() or ["the other launchers' nodes"]
                elif not late:
                    late = ["the recorder's start (another launcher's nodes are not up)"]
                raise SwarmError(f"nodes not ready after {timeout:g} s: {', '.join(late)}")
        self.epoch = epoch
        self.janitor.epoch(epoch)
        for c in self.children:
            if not c.standby:
                c.send(f"START {self.epoch!r}")

    def _kill(self, k: Kill) -> None:
        for c in self.children:
            if c.index == k.drone and c.alive() and not c.standby:
                c.killed = True
                c.signal(signal.SIGKILL)
                self._event(f"drone-{k.drone} process {c.proc.pid} sent SIGKILL")

    def _restart(self, i: int, spares: dict[int, list[Child]], ft: float) -> None:
        spare = spares[i].pop(0)
        spare.standby = False
        floor = max(0, math.floor(ft * self.rate))
        spare.send(f"GO {floor}")
        self._event(
            f"drone-{i} restarted (incarnation {spare.incarnation}, process {spare.proc.pid})"
        )

    def _supervise(self, kills: list[Kill], spares: dict[int, list[Child]], bar: Any) -> None:
        """Inject the faults on time and watch the children until the plant is done."""
        assert self.epoch is not None
        end = self.epoch + (self.n_ticks + 1) * self.dt
        restarts: list[tuple[float, int]] = []
        duration = self.sc.simulation.duration
        shown = 0.0
        plant = self.plant
        while True:
            now = time.time()
            ft = now - self.epoch
            while kills and ft >= kills[0].at:
                k = kills.pop(0)
                self._kill(k)
                if self.opts.restart_after is not None:
                    restarts.append((ft + self.opts.restart_after, k.drone))
            for at, i in list(restarts):
                if ft >= at:
                    restarts.remove((at, i))
                    self._restart(i, spares, ft)
            self._pump(0.02)
            if self.rendezvous is not None:
                self.rendezvous.poll(None)
            self._check_exits()
            self._check_stalls()
            if bar is not None and ft > shown + 0.1:
                step = min(ft, duration) - shown
                if step > 0:
                    bar.update(step)
                    shown += step
            if plant is not None and not plant.alive():
                return
            if plant is None and not any(c.alive() for c in self.children if not c.standby):
                return  # without the plant: when every node of this launcher is done
            if now > end + END_GRACE:
                self._fault(f"plant still running {END_GRACE:g} s after the end")
                return

    def _wind_down(self) -> None:
        """The flight is over: retire the nodes that never joined it, wait for the rest."""
        for c in self.children:
            if c.stalled_since is not None:
                self._stall_over(c, None)
        self._pump_queued()
        self.events += self.silences.close(self.sc.simulation.duration)
        for c in self.children:
            if c.alive() and (c.standby or not c.ready):
                c.retired = True
                c.signal(signal.SIGTERM)
                if not c.standby:
                    self._event(f"{c.name} (restart {c.incarnation}) was not up before the end")
        stop_by = time.time() + END_GRACE
        while any(c.alive() for c in self.children) and time.time() < stop_by:
            self._pump(0.05)
            if self.rendezvous is not None:
                self.rendezvous.poll(None)  # keep beating: the others are watching
            self._check_exits()
        for c in self.children:
            if c.alive():
                self._fault(f"{c.name} still running {END_GRACE:g} s after the end")
                c.retired = True
                c.signal(signal.SIGTERM)

    def _progress_bar(self) -> Any:
        from tqdm.auto import tqdm

        return tqdm(
            total=round(self.sc.simulation.duration, 3),
            unit="s",
            leave=False,
            desc=f"{self.sc.n_drones} drone processes",
            bar_format="{l_bar}{bar}| {n:.1f}/{total:.1f} s flight",
        )

    def run(self) -> tuple[float, RunSpec]:
        """Run the flight; returns the epoch and the spec. Children are stopped on exit."""
        spec = self._write_spec()
        kills = sorted(self.opts.kills, key=lambda k: k.at)
        spares = self._spawn_all(kills)
        self._wait_ready()
        assert self.epoch is not None
        bar = self._progress_bar() if self.opts.progress else None
        try:
            self._supervise(kills, spares, bar)
            self._wind_down()
        finally:
            if bar is not None:
                bar.close()
        time.sleep(0.1)
        self._check_exits()
        return self.epoch, spec
