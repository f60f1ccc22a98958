"""``quadmj bench``'s re-planning keys (quadmj.guidance.bench.bench_replan), on a short run."""

from __future__ import annotations

import math

from quadmj.guidance.bench import bench_replan
from quadmj.guidance.limits import Limits

FLIGHT = Limits(mass=0.65, thrust_min=4.46355, thrust_max=12.64536, tilt_max_deg=45.0, jerk_max=29.43,
                snap_max=86.5731)  # fmt: skip


def test_bench_replan_keys_and_the_fast_path_beats_cvxpy_in_the_same_run():
    res = bench_replan(FLIGHT, seeds=1, steps=6)
    keys = ("replan_ms_n50", "replan_ms_n100", "replan_ms_n100_cvxpy", "replan_free_tf_ms", "replan_free_tf_guess_ms",
            "scvx_replan_ms")  # fmt: skip
    for key in keys:
        assert math.isfinite(res[key]) and res[key] > 0, key
    assert res["replan_fallbacks"] == 0
    # A ratio measured side by side (10x here); 2x leaves room for a loaded machine.
    assert res["replan_speedup_n100"] > 2.0 and res["replan_speedup_n50"] > 2.0
