"""Loop speed of the presets, old tree against new, in the same run (warm numba caches).

    python benchmarks/bench_rule_speed.py OLD_TREE [NEW_TREE] [--name NAME] [--set KEY=VALUE ...]

Written for the change of the default contact rule (docs/deviations.md, "Contact rule"): the
presets now run the robust branch of the reference stage. Each tree runs in fresh subprocesses
with ``PYTHONPATH=<tree>/src``; the first run of a tree warms its cache and is not counted; old
and new alternate. Ticks/s: the loop's own wall time (``trace.meta['loop_wall_s']``), best of
``REPEAT`` per preset. Results and new/old ratios: ``benchmarks/results/rule_speed.json``
(``--name NAME``: ``NAME.json``; ``force_limit_speed.json`` is the torque-level force limit's
change, old tree f4a9202). ``--set KEY=VALUE`` (a TOML value) overrides every preset in both
trees, e.g. a channel with the passivity layer on.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, os.path.dirname(__file__))
from _util import write_results  # noqa: E402

REPEAT = 3
_CHILD = r"""
import json, sys
from teleadapt.scenario import list_presets, load_scenario
from teleadapt.sim import simulate
over = json.loads(sys.argv[1])
out = {}
for name in sorted(list_presets()):
    tr = simulate(load_scenario(name).override(over))
    out[name] = tr.meta["ticks"] / tr.meta["loop_wall_s"]
print(json.dumps(out))
"""


def _run(tree: Path, over: dict) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree / "src"))
    r = subprocess.run([sys.executable, "-c", _CHILD, json.dumps(over)], env=env, capture_output=True, text=True,
                       check=True)
    return json.loads(r.stdout.strip().splitlines()[-1])


def main() -> None:
    args = sys.argv[1:]
    name = "rule_speed"
    if "--name" in args:
        i = args.index("--name")
        name = args[i + 1]
        del args[i:i + 2]
    over = {}
    while "--set" in args:
        import tomllib

        i = args.index("--set")
        key, raw = args[i + 1].split("=", 1)
        over[key] = tomllib.loads(f"v = {raw}")["v"]
        del args[i:i + 2]
    old = Path(args[0]).resolve()
    new = Path(args[1]).resolve() if len(args) > 1 else Path(__file__).resolve().parents[1]
    for tree in (old, new):
        _run(tree, over)  # warm the cache
    best = {"old": {}, "new": {}}
    for _ in range(REPEAT):
        for label, tree in (("old", old), ("new", new)):
            for k, v in _run(tree, over).items():
                best[label][k] = max(best[label].get(k, 0.0), v)
    ratio = {k: best["new"][k] / best["old"][k] for k in best["new"]}
    res = {"old_tree": str(old), "new_tree": str(new), "repeat": REPEAT, "overrides": over, "ticks_per_s": best,
           "new_over_old": ratio}
    write_results(name, res)
    for k in sorted(ratio):
        print(f"{k:28s} old {best['old'][k]:9.0f}  new {best['new'][k]:9.0f}  ratio {ratio[k]:.2f}")


if __name__ == "__main__":
    main()
