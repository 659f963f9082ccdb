"""Node processes forked from one warm interpreter (``SwarmOptions.fork_server``) fly the
same run as started ones: real processes, over UDP and over Zenoh, the replay bit for bit."""

import os
import shutil

import numpy as np
import pytest

from formflight.engines.sampled import simulate_sampled
from formflight.runtime.flight import run_swarm
from formflight.runtime.options import SwarmOptions, swarm_settings
from formflight.runtime.report import SwarmRun, compare_positions, replay_dataset
from formflight.scenario.model import paper_scenario


@pytest.mark.parametrize("transport", ["udp", "zenoh"])
def test_forked_nodes_fly_the_run_and_its_replay(transport):
    sc = swarm_settings(paper_scenario(1), 2.0, 50.0)
    opts = SwarmOptions(progress=False, fork_server=True, keep_logs=True, transport=transport)
    run = run_swarm(sc, os.urandom(32), "test", opts)
    assert isinstance(run, SwarmRun)
    assert run.transport == transport
    assert run.failures == []
    assert run.run_dir is not None
    metas = sorted(run.run_dir.glob("*.0.json"))
    server_log = (run.run_dir / "forkserver.log").read_text()
    assert len(metas) == sc.n_drones + 2  # every node wrote its metadata: none was lost
    assert "Traceback" not in server_log
    shutil.rmtree(run.run_dir)
    rep = replay_dataset(sc, run)
    assert float(np.nanmax(compare_positions(run.dataset, rep))) == 0.0
    if sum(int(r.deadline_misses) for r in run.links) == 0:
        assert float(np.nanmax(compare_positions(run.dataset, simulate_sampled(sc)))) == 0.0
