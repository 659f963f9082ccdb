"""The kernels compiled before a run are the ones the run calls: no second compile inside it.

``engines.compile.warm_up`` compiles on the paper's preset; numba compiles a kernel again
for arguments of another layout (a strided or read-only array), which once hid 14-20 s of
compiling inside the first run of a scenario read from a file, after the notice had said
"done".
"""

from pathlib import Path

import numpy as np
from numba.core.registry import CPUDispatcher

from formflight import kernels
from formflight.engines import simulate
from formflight.engines.compile import warm_up
from formflight.gains import solver_for
from formflight.scenario import load_scenario, paper_scenario

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def _overloads() -> dict[str, int]:
    return {
        name: len(d.overloads)
        for name in dir(kernels)
        if isinstance(d := getattr(kernels, name), CPUDispatcher)
    }


def test_the_nominal_arrays_have_one_layout():
    for sc in (paper_scenario(1), load_scenario(EXAMPLES / "paper.toml")):
        params = solver_for(sc.plant.E_nom, sc.plant.Gamma_nom, sc.gains.kappa)._params
        for a in (params.E, params.Gamma):
            assert a.flags.c_contiguous and a.flags.writeable and a.dtype == np.float64


def test_a_file_runs_on_the_warmed_up_kernels():
    warm_up(["continuous"], notice=None)
    before = _overloads()
    for name in ("paper.toml", "random-uncertainty.toml"):
        simulate(load_scenario(EXAMPLES / name).with_settings(duration=0.2))
    assert _overloads() == before
