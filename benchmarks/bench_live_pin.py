"""The live loop's thread kept on one CPU (``pin_cpu``, the default) against free to move, in
the same run, alternating (ABAB...).

    python benchmarks/bench_live_pin.py [--seconds S] [--rounds R]

Each measurement is a headless scripted live run of ``paper-ideal-object1`` at 1 kHz for ``S``
seconds (``run_headless``) in a fresh subprocess; the load average is recorded beside it.
Results, medians and pinned/free ratios go to ``benchmarks/results/live_pin.json``.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys

sys.path.insert(0, os.path.dirname(__file__))
from _util import machine, write_results  # noqa: E402

_CHILD = r"""
import json, os, sys
from teleadapt.devices.runner import run_headless
from teleadapt.scenario import load_scenario
d, pin = float(sys.argv[1]), sys.argv[2] == "1"
sc = load_scenario("paper-ideal-object1").override({"duration": max(13.0, d), "record_every": 10})
la = os.getloadavg()[0]
t = run_headless(sc, "scripted", duration=d, pin_cpu=pin).timing
keys = ("late_fraction", "worst_late_ms", "mean_tick_us", "p50_tick_us", "p99_tick_us", "p999_tick_us",
        "max_tick_us", "priority", "cpu")
print(json.dumps({**{k: t.get(k) for k in keys}, "loadavg": la}))
"""

_KEYS = ("mean_tick_us", "p99_tick_us", "p999_tick_us", "late_fraction")


def main() -> None:
    args = sys.argv[1:]
    seconds = float(args[args.index("--seconds") + 1]) if "--seconds" in args else 60.0
    rounds = int(args[args.index("--rounds") + 1]) if "--rounds" in args else 2
    runs = {"pinned": [], "free": []}
    for r in range(rounds):
        for name, pin in (("free", "0"), ("pinned", "1")) if r % 2 == 0 else (("pinned", "1"), ("free", "0")):
            out = subprocess.run([sys.executable, "-c", _CHILD, str(seconds), pin], capture_output=True, text=True,
                                 check=True)
            res = json.loads(out.stdout.strip().splitlines()[-1])
            runs[name].append(res)
            print(f"round {r + 1} {name:6s}: tick mean {res['mean_tick_us']:.1f} us, p99.9 {res['p999_tick_us']:.1f} us, "
                  f"late {100 * res['late_fraction']:.3f} %, load {res['loadavg']:.2f}", flush=True)
    med = {n: {k: statistics.median(x[k] for x in v) for k in _KEYS} for n, v in runs.items()}
    ratio = {k: med["pinned"][k] / med["free"][k] if med["free"][k] else None for k in _KEYS}
    write_results("live_pin", {"scenario": "paper-ideal-object1 (scripted device), dt = 1 ms, one tick per period",
                               "seconds": seconds, "rounds": rounds, "runs": runs, "median": med,
                               "pinned_over_free": ratio, "machine": machine()})
    print("pinned/free (medians):", {k: (round(v, 3) if v is not None else None) for k, v in ratio.items()})


if __name__ == "__main__":
    main()
