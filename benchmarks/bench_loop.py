"""Ticks per second of the full closed loop, single run, after compilation.

Runs each embedded preset's loop (``loop.advance``) from a fresh state, best of N repeats,
and the ideal object-1 case with the compensators on and off, to
``benchmarks/results/loop.json``. Run: ``python benchmarks/bench_loop.py``.
"""

from __future__ import annotations

import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(__file__))
from _util import write_results  # noqa: E402

from teleadapt.loop import N_REC, advance  # noqa: E402
from teleadapt.scenario import list_presets, load_scenario  # noqa: E402
from teleadapt.sim import build  # noqa: E402

REPEAT = 5


def ticks_per_second(sc, repeat=REPEAT, record=True):
    best = float("inf")
    n = None
    for _ in range(repeat):
        b = build(sc)
        n = b.n_ticks
        rec = np.empty((n if record else 1, N_REC))
        t = time.thread_time()  # CPU time of this thread: robust to other load on the machine
        advance(b.params, b.state, rec, n, 1 if record else n + 1, 0)
        best = min(best, time.thread_time() - t)
    return n / best, 1e6 * best / n


def main():
    t0 = time.perf_counter()
    first = load_scenario("paper-ideal-object1")
    b = build(first)
    advance(b.params, b.state, np.empty((10, N_REC)), 10, 1, 0)
    compile_s = time.perf_counter() - t0
    out = {"compile_or_cache_load_s": compile_s, "presets": {}}
    for name in list_presets():
        tps, us = ticks_per_second(load_scenario(name))
        out["presets"][name] = {"ticks_per_s": tps, "us_per_tick": us}
        print(f"{name:32s} {tps:10.0f} ticks/s  {us:6.2f} us/tick")
    sc = load_scenario("paper-ideal-object1")
    for label, changes in (
        ("compensators_off", {"leader.compensator.enabled": False, "follower.compensator.enabled": False}),
        ("compensators_on", {"leader.compensator.enabled": True, "follower.compensator.enabled": True}),
    ):
        tps, us = ticks_per_second(sc.override(changes))
        out[label] = {"ticks_per_s": tps, "us_per_tick": us}
        print(f"{label:32s} {tps:10.0f} ticks/s  {us:6.2f} us/tick")
    cost = out["compensators_on"]["us_per_tick"] - out["compensators_off"]["us_per_tick"]
    out["compensator_cost_us_per_tick"] = cost
    out["compensator_cost_fraction_of_tick"] = cost / out["compensators_on"]["us_per_tick"]
    print(f"compensators cost {cost:.2f} us per tick ({100 * cost / out['compensators_on']['us_per_tick']:.0f} % of it)")
    tps, us = ticks_per_second(sc, record=False)
    out["no_recording"] = {"ticks_per_s": tps, "us_per_tick": us}
    print(f"{'no_recording':32s} {tps:10.0f} ticks/s  {us:6.2f} us/tick")
    out["goal_ticks_per_s"] = 100_000
    print("written", write_results("loop", out))


if __name__ == "__main__":
    main()
