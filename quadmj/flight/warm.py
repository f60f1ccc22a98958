"""``python -m quadmj.flight.warm``: compile the flight loop into numba's on-disk cache (the install step).

The first flight after an install compiles the compiled loop and every role's compiled step (2-3 minutes on
two cores); ``make`` runs this once after installing, so that ``make run``'s first flight starts at once. A tiny
hover (50 ms, no run directory) is flown through the one set-up; nothing is written but the cache.
"""

from __future__ import annotations

import sys
import time

__all__ = ["main"]


def main() -> int:
    """Compile (or find compiled) the flight loop; print one line saying which and how long it took."""
    from quadmj.config import load_scenario
    from quadmj.flight.loop import cache_ready
    from quadmj.flight.setup import build
    from quadmj.flight.sim import fly

    if cache_ready():
        print("quadmj: the flight loop is compiled already", flush=True)
        return 0
    print("quadmj: compiling the flight loop (once per install: 2-3 minutes)...", flush=True)
    t0 = time.perf_counter()
    fly(build(load_scenario("hover", overrides=["run.duration=0.05"])), keep_log=False)
    print(f"quadmj: compiled in {time.perf_counter() - t0:.0f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
