"""The live loop's tick, old tree against new, measured in the same run (ABAB...).

    python benchmarks/bench_live_compare.py OLD_TREE [NEW_TREE] [--seconds S] [--rounds R]

Each measurement is a fresh subprocess with ``PYTHONPATH=<tree>/src`` and that tree's warm
kernel cache: a headless scripted live run of ``paper-ideal-object1`` at 1 kHz for ``S``
seconds (``run_headless``), then the batch loop's CPU time per tick over the same session, so
that the machine's state at that moment is on record beside the live numbers, then the compiled
tick alone (``_rt.rt_run`` with a driver that returns at once, and one that sleeps 0.8 ms). Results and
new/old ratios go to ``benchmarks/results/live_compare.json``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, os.path.dirname(__file__))
from _util import write_results  # noqa: E402

_CHILD = r"""
import json, sys, time
import numpy as np
from teleadapt.devices.runner import run_headless
from teleadapt.loop import N_REC, advance
from teleadapt.scenario import load_scenario
from teleadapt.sim import build
secs = float(sys.argv[1])
sc = load_scenario("paper-ideal-object1").override({"duration": max(13.0, secs), "record_every": 10})
b = build(sc)
advance(b.params, b.state, np.empty((1, N_REC)), 0, 1, 0)  # load the cached kernel
res = run_headless(sc, "scripted", duration=secs)
t = res.timing
b = build(sc)
n = b.n_ticks
rec = np.empty((n // 10 + 1, N_REC))
c = time.thread_time()
advance(b.params, b.state, rec, n, 10, 0)
batch_us = 1e6 * (time.thread_time() - c) / n
# the compiled tick alone: a driver that returns at once, then one that sleeps 0.8 ms (the
# median time from the driver's return to its next call, 3000 ticks)
import inspect
from teleadapt.devices import _rt
def compiled_tick_us(sleep):
    b = build(sc)
    if "chain" in inspect.signature(_rt.est_params).parameters:  # older trees
        ep = _rt.est_params(b.params.leader.nominal, sc.dt, on=False)
    else:
        ep = _rt.est_params(sc.dt, on=False)
    n, ent, ex = 3000, [], []
    class Driver:
        k = 0
        def between(self, pos, phase=0):
            ent.append(time.perf_counter())
            self.k += 1
            if sleep:
                time.sleep(8e-4)
            ex.append(time.perf_counter())
            return 1 if self.k <= n else 0
    _rt.DRIVERS[7] = Driver()
    args = (b.params, b.state, np.empty((n, N_REC)), 10, 0, 7, ep, _rt.est_state(), np.zeros((0, 3)))
    if hasattr(_rt, "make_shadow"):  # newer trees: the warming tick's shadow state (never used here)
        args += (_rt.make_shadow(b.state),)
    _rt.rt_run(*args)
    return 1e6 * float(np.median((np.array(ent[1:]) - np.array(ex[:-1]))[100:]))
extra = {"compiled_tick_us_no_wait": compiled_tick_us(False), "compiled_tick_us_sleep_0p8ms": compiled_tick_us(True)}
keys = ("ticks", "late_fraction", "worst_late_ms", "mean_tick_us", "p50_tick_us", "p99_tick_us", "p999_tick_us",
        "max_tick_us", "priority")
print(json.dumps({**{k: t[k] for k in keys}, "batch_cpu_us_per_tick": batch_us, **extra}))
"""


def _one(tree: Path, secs: float) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree / "src"))
    r = subprocess.run([sys.executable, "-c", _CHILD, str(secs)], env=env, capture_output=True, text=True,
                       timeout=1800)
    if r.returncode != 0:
        raise RuntimeError(f"{tree}: {r.stderr[-2000:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def main() -> None:
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    opts = dict(zip(sys.argv[1::1], sys.argv[2::1]))
    secs = float(opts.get("--seconds", 15))
    rounds = int(opts.get("--rounds", 3))
    old = Path(args[0]).resolve()
    new = Path(args[1]).resolve() if len(args) > 1 else Path(__file__).resolve().parents[1]
    runs: dict[str, list] = {"old": [], "new": []}
    for k in range(rounds):
        for name, tree in (("old", old), ("new", new)):
            m = _one(tree, secs)
            m["loadavg"] = os.getloadavg()[0]
            runs[name].append(m)
            print(f"round {k + 1} {name}: tick mean {m['mean_tick_us']:.0f} us, p99.9 {m['p999_tick_us']:.0f} us, "
                  f"late {100 * m['late_fraction']:.3f} %, batch {m['batch_cpu_us_per_tick']:.1f} us/tick, compiled tick "
                  f"{m['compiled_tick_us_no_wait']:.0f} us (no wait) {m['compiled_tick_us_sleep_0p8ms']:.0f} us (after "
                  "0.8 ms asleep)", flush=True)

    def med(name, key):
        v = sorted(r[key] for r in runs[name])
        return v[len(v) // 2]

    keys = ("mean_tick_us", "p99_tick_us", "p999_tick_us", "late_fraction", "batch_cpu_us_per_tick",
            "compiled_tick_us_no_wait", "compiled_tick_us_sleep_0p8ms")
    summary = {k: {"old_median": med("old", k), "new_median": med("new", k),
                   "new_over_old": med("new", k) / med("old", k) if med("old", k) else None} for k in keys}
    git = lambda t: subprocess.run(["git", "-C", str(t), "rev-parse", "--short", "HEAD"],  # noqa: E731
                                   capture_output=True, text=True).stdout.strip()
    write_results("live_compare", {"old": {"tree": str(old), "commit": git(old)},
                                   "new": {"tree": str(new), "commit": git(new), "dirty": bool(
                                       subprocess.run(["git", "-C", str(new), "status", "--porcelain", "src"],
                                                      capture_output=True, text=True).stdout.strip())},
                                   "seconds": secs, "rounds": rounds, "summary": summary, "runs": runs})
    for k, v in summary.items():
        print(f"{k}: old {v['old_median']:.4g}, new {v['new_median']:.4g}, new/old {v['new_over_old']:.3g}")


if __name__ == "__main__":
    main()
