"""Every process of a swarm computes with the same numerics: the variables that select
them reach the node processes, and a node whose numerics differ refuses to fly."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from formflight.runtime.spec import child_env

ROOT = Path(__file__).resolve().parent.parent
PROBE = "import json; from formflight.blas import numerics; print(json.dumps(numerics()))"
#: variables that change which kernels the BLAS libraries pick (OpenBLAS reads both)
SELECTING = {"OPENBLAS_CORETYPE": "Prescott", "OPENBLAS_L2_SIZE": "256"}


def _numerics_of(env: dict[str, str]) -> list[str]:
    out = subprocess.run(
        [sys.executable, "-c", PROBE], env=env, capture_output=True, text=True, check=True
    )
    return json.loads(out.stdout)


def test_numerics_selecting_variables_reach_a_node_process():
    """A launcher whose environment picks another OpenBLAS kernel hands it to its nodes:
    the node's numerics are the launcher's, and differ from the default's (else the test
    proves nothing)."""
    launcher = {**os.environ, **SELECTING, "PYTHONPATH": str(ROOT)}
    node = child_env(launcher, b"\x01" * 32, str(ROOT))
    assert {k: node.get(k) for k in SELECTING} == SELECTING
    assert _numerics_of(node) == _numerics_of(launcher)
    if not any("openblas" in line for line in _numerics_of(launcher)):
        pytest.skip("no OpenBLAS here: OPENBLAS_CORETYPE selects nothing")
    default = {k: v for k, v in launcher.items() if not k.startswith("OPENBLAS_")}
    assert _numerics_of(default) != _numerics_of(launcher)


def test_a_node_whose_numerics_differ_refuses_to_fly(tmp_path):
    """The check itself: a run spec whose launcher picked another kernel in a library the
    node loads too stops the node at once with a line saying why (exit status 2), before
    it builds anything; a library only the launcher loaded is no difference."""
    from formflight.runtime.spec import RunSpec

    env = child_env({**os.environ}, b"\x02" * 32, str(ROOT))
    mine = _numerics_of(env)  # a node's (this process may have loaded more libraries)
    other = [mine[0].rsplit(" kernel ", 1)[0] + " kernel Katmai", *mine[1:]]
    other.append("libonlythelauncher.so openblas 0.3.15 kernel Haswell")

    spec = RunSpec(
        session=1, swarm="t", n_ticks=1, rate_hz=10.0, ports={}, run_dir=str(tmp_path),
        scenario_file=str(tmp_path / "none.pickle"), stale_after=1, hold=1,
        launcher_pid=os.getpid(), numerics=other,
    )  # fmt: skip
    path = tmp_path / "spec.json"
    spec.save(path)
    r, w = os.pipe()
    os.write(w, (b"\x02" * 32).hex().encode())
    os.close(w)
    res = subprocess.run(
        [sys.executable, "-m", "formflight.runtime.child", "leader", str(path),
         "--key-fd", str(r)],
        env=env, capture_output=True, text=True, pass_fds=(r,), timeout=120,
    )  # fmt: skip
    os.close(r)
    assert res.returncode == 2
    assert "numerics differ from its launcher's" in res.stderr
    assert "kernel Katmai" in res.stderr and "libonlythelauncher" not in res.stderr
