"""The live loop at 1 kHz, scripted device, headless: lateness (10 s) and tick time (60 s).

Writes benchmarks/results/live.json. Issue 13's targets: fewer than 0.1 % of ticks late by
more than one period over 10 s; ``p999_tick_us`` below 200 over 60 s. The load average of
the machine is recorded beside the numbers (this 2-core machine is shared).

    .venv/bin/python benchmarks/bench_live.py [--short]
"""

from __future__ import annotations

import os
import sys

from _util import machine, write_results

from teleadapt.devices.runner import run_headless
from teleadapt.scenario import load_scenario

_KEYS = ("ticks", "late_ticks", "late_fraction", "worst_late_ms", "skipped_periods", "mean_tick_us", "p50_tick_us",
         "p99_tick_us", "p999_tick_us", "max_tick_us", "p99_late_us", "p999_late_us", "priority", "warm_tick",
         "warm_ticks")


def one(duration: float) -> dict:
    # the object-1 case, its operator script repeated past 13 s by holding the last intent
    sc = load_scenario("paper-ideal-object1").override({"duration": max(13.0, duration), "record_every": 10})
    la0 = os.getloadavg()
    res = run_headless(sc, "scripted", duration=duration)
    la1 = os.getloadavg()
    t = res.timing
    return {**{k: t.get(k) for k in _KEYS}, "duration_s": duration, "loadavg_before": la0, "loadavg_after": la1}


def main() -> None:
    short = "--short" in sys.argv
    runs = {"10s": one(2.0 if short else 10.0), "60s": one(5.0 if short else 60.0)}
    data = {
        "scenario": "paper-ideal-object1 (scripted device), dt = 1 ms, one tick per period",
        "targets": {"10s.late_fraction": "< 0.001", "60s.p999_tick_us": "< 200"},
        "met": {"10s.late_fraction": runs["10s"]["late_fraction"] < 1e-3,
                "60s.p999_tick_us": runs["60s"]["p999_tick_us"] < 200},
        "runs": runs,
        "machine": machine(),
        "note": "tick time: from waking at the deadline to the output written (device read, one compiled tick, "
                "bookkeeping); lateness: start after the deadline",
    }
    if not short:
        write_results("live", data)
    for k, r in runs.items():
        print(f"{k}: late {100 * r['late_fraction']:.3f} % ({r['late_ticks']}/{r['ticks']}), worst "
              f"{r['worst_late_ms']:.2f} ms, tick mean {r['mean_tick_us']:.1f} us, p99.9 {r['p999_tick_us']:.1f} us, "
              f"load {r['loadavg_before'][0]:.2f}")


if __name__ == "__main__":
    main()
