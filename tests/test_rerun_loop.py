"""The tick loop's Rerun record carries the MPC internals and the planner's strategy."""

import numpy as np

from ecoheat_server.rerun_log import ENTITIES
from ecoheat_server.runtime import FreeClock, Runtime, make_source, make_stack
from ecoheat_server.sinks import RerunSink
from ecoheat_server.sources import RunParams
from tests.test_rerun_log import read_rrd


def test_eco_heating_run_records_beta_targets_and_strategy(tmp_path):
    params = RunParams(mode="sim", scenario="default", heating="eco", ambient_c=-8.0)
    stack, scen = make_stack(params)
    sink = RerunSink(tmp_path / "run.rrd")
    rt = Runtime(params=params, stack=stack, source=make_source(params, scenario=scen), clock=FreeClock(),
                 log_path=tmp_path / "run.jsonl", max_ticks=101, sinks=(sink,))
    rt.run()
    assert rt.error is None and sink.errors == 0
    rrd = read_rrd(tmp_path / "run.rrd")
    beta = np.ravel(rrd[ENTITIES["beta"].path]["v"])
    assert len(beta) == 11  # one per 1 Hz MPC solve over 10 s
    assert np.all(beta >= 0.0) and np.all(np.isfinite(beta))
    targ = np.ravel(rrd[ENTITIES["p_dahp_targ_w"].path]["v"])
    assert np.all(targ > 1000.0)  # -8 C: the baseline delivers kilowatts of heat
    assert len(rrd[ENTITIES["v_mps"].path]["v"]) == 101
    assert ENTITIES["strategy"].path in rrd
