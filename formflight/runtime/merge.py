"""``formflight swarm-merge``: the logs a launcher kept (:mod:`.kept`) merged into the
results of the recorder that lacked them, as if they had arrived in time.

The recorder's results folder holds its own kept logs in ``logs/`` (the run spec, the
scenario, its events and the launchers it missed); each folder given is a launcher's
kept logs of the same session. The merged run is built from all the logs by the same
code as the flight's (:func:`~.report.gather`, :func:`~.report.swarm_run`), its files
replace the recorder's (they are formflight's own: :class:`~formflight.results.output.OutputDir`'s
rule), and ``logs/`` takes the merged logs, so that another launcher's can follow later.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import tempfile
from pathlib import Path

from ..errors import OutputExistsError
from ..results.output import OutputDir
from ..scenario import Scenario
from .hosts import parse_nodes
from .kept import (
    META,
    SCENARIO_JSON,
    SPEC_JSON,
    KeptMeta,
    bounded_text,
    keep,
    log_files,
    read_meta,
)
from .outputs import LOGS_DIR, SWARM_FILES, stage_results
from .readback import gather
from .report import Event, SwarmError, SwarmRun, swarm_run
from .spec import RunSpec

#: Largest scenario or spec file of a kept folder read back (bytes).
DOC_MAX = 256 << 20


def _recorded(results: Path) -> tuple[Path, KeptMeta, Scenario, RunSpec]:
    """The recorder's kept folder of ``results``: its meta, scenario and run spec."""
    rec_dir = results / LOGS_DIR
    if not rec_dir.is_dir():
        raise SwarmError(
            f"{results} has no {LOGS_DIR}/ folder: give the --out folder of the launcher that "
            "ran the plant (it keeps its logs there when some launcher's logs never arrived)"
        )
    if not (rec_dir / META).is_file():
        raise SwarmError(
            f"{rec_dir} has no {META}: that run lacked no launcher's logs (its logs/ is "
            "--keep-logs' copy); there is nothing to merge into it"
        )
    rec = read_meta(rec_dir)
    if not rec.recorder:
        raise SwarmError(f"{rec_dir} holds a helper's logs, not the recorder's results")
    try:
        sc = Scenario.from_dict(json.loads(bounded_text(rec_dir / SCENARIO_JSON, DOC_MAX)))
        spec = RunSpec(**json.loads(bounded_text(rec_dir / SPEC_JSON, DOC_MAX)))
    except (ValueError, TypeError, KeyError, RecursionError) as exc:
        raise SwarmError(f"{rec_dir}: its scenario or run spec cannot be read ({exc})") from None
    if spec.session != rec.session:
        raise SwarmError(f"{rec_dir}: its run spec is of another session")
    return rec_dir, rec, sc, spec


Recorded = tuple[Path, KeptMeta, Scenario, RunSpec]


def merged_run(
    recorded: Recorded, kept: list[tuple[Path, KeptMeta]]
) -> tuple[SwarmRun, KeptMeta, Path]:
    """The recorder's run (:func:`_recorded`) with the ``kept`` logs (each folder and its
    meta); the new recorder meta and the folder (temporary: the caller removes it) that
    holds all the logs."""
    rec_dir, rec, sc, spec = recorded
    missing = {m.host: m for m in rec.missing}
    events = rec.event_list()
    failures = list(rec.failures)
    staging = Path(tempfile.mkdtemp(prefix="formflight-merge-"))
    try:
        for name, p in log_files(rec_dir).items():
            shutil.copy2(p, staging / name)
        for folder, meta in kept:
            if meta.session != rec.session:
                raise SwarmError(
                    f"{folder} holds the logs of session {meta.session:016x}, not of this run "
                    f"({rec.session:016x})"
                )
            m = missing.pop(meta.host, None)
            if m is None:
                raise SwarmError(
                    f"{folder}: the logs of the launcher on {meta.host} are in the results "
                    f"already (missing: {', '.join(missing) or 'none'})"
                )
            allowed = set(parse_nodes(m.nodes, sc.n_drones, str(folder)).names())
            for name, p in log_files(folder).items():
                if name.split(".")[0] not in allowed:
                    raise SwarmError(f"{p} is not a log of the nodes {m.nodes} of {meta.host}")
                shutil.copy2(p, staging / name)
            events += [Event(t, f"[{meta.host}] {w}", f) for t, w, f in meta.events]
            failures += [f"[{meta.host}] {f}" for f in meta.failures]
            events.append(
                Event(
                    sc.simulation.duration,
                    f"logs of the launcher on {meta.host} ({m.nodes}) merged after the flight "
                    f"from {folder}",
                )
            )
        merged = dataclasses.replace(rec, missing=list(missing.values()))
        merged.events = [(e.t, e.what, e.fault) for e in sorted(events, key=lambda e: e.t)]
        merged.failures = list(failures)
        for m in missing.values():
            events.append(Event(m.lost_at or 0.0, m.fault(), True))
            failures.append(m.fault())
        logs = gather(sc, staging, spec)
        run = swarm_run(sc, spec, logs, events, failures, rec.key_source, rec.wall, rec_dir)
        run.routing = rec.routing
        for extra in (SCENARIO_JSON, SPEC_JSON):
            shutil.copy2(rec_dir / extra, staging / extra)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return run, merged, staging


def merge_logs(
    results: Path, folders: list[Path], compare: bool, replay: bool, progress: bool
) -> str:
    """``formflight swarm-merge``: rewrite ``results``' files with the kept logs of
    ``folders`` merged in; the new summary."""
    import click

    recorded = _recorded(results)  # the results first, every folder's meta, before any work
    kept = [(f, read_meta(f)) for f in folders]
    changed = OutputDir(results).changed(SWARM_FILES)
    if changed:
        raise OutputExistsError(
            f"{results} holds files formflight did not write or that changed since "
            f"({', '.join(changed)}): the merge replaces the results; move them away first"
        )
    run, merged, staging = merged_run(recorded, kept)
    sc = recorded[2]
    try:
        outdir = OutputDir(results, force=True)  # formflight's own results, to be completed
        with outdir.transaction(SWARM_FILES) as tx:
            text, faults, _, _ = stage_results(outdir, sc, run, compare, replay, progress)
        keep(staging, results / LOGS_DIR, merged, extra=(SCENARIO_JSON, SPEC_JSON))
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    for path in tx.committed:
        click.echo(f"wrote {path}", err=True)
    click.echo(text)
    if faults is not None:
        click.echo(f"the flight's faults (in the summary): {faults}", err=True)
    return text
