"""Seconds to sample the paper's 7000-point clouds and measure their volumes (sec. 3.1).

After a warm-up run that compiles the kernels, each step is timed as the best of 5:
sampling 7000 points per robot, the convex hull and alpha-shape volumes of each cloud,
and for context the reference IK volume and the follower's boundary field.
Run: ``python benchmarks/bench_workspace.py``. Writes ``benchmarks/results/workspace.json``.
"""

from __future__ import annotations

import os
import sys
import time

from teleadapt.robots import omni, puma560
from teleadapt.workspace import Mapping, WorkspaceField, ik_volume, mapped_inside_fraction, sample, volume

sys.path.insert(0, os.path.dirname(__file__))
from _util import best_of, write_results  # noqa: E402

N = 7000


def main():
    arms = {"omni": omni(), "puma560_3dof": puma560().locked(3)}
    t0 = time.perf_counter()
    for arm in arms.values():  # compile (or load the cache) once
        P = sample(arm, 100, 0)
        volume(P)
        ik_volume(arm, 100)
    mapped_inside_fraction(Mapping(), sample(arms["omni"], 100, 0), arms["puma560_3dof"])
    warm_up = time.perf_counter() - t0

    res = {"n_points": N, "unit": "seconds, best of 5, after compilation", "warm_up_s": warm_up}
    total = 0.0
    for name, arm in arms.items():
        P = sample(arm, N, 0)
        r = {
            "sample_s": best_of(lambda arm=arm: sample(arm, N, 0)),
            "volume_hull_s": best_of(lambda P=P: volume(P, "hull")),
            "volume_alpha_s": best_of(lambda P=P: volume(P, "alpha")),
        }
        r["sample_and_both_volumes_s"] = r["sample_s"] + r["volume_hull_s"] + r["volume_alpha_s"]
        total += r["sample_and_both_volumes_s"]
        r["ik_volume_200k_s"] = best_of(lambda arm=arm: ik_volume(arm, 200_000), repeat=3)
        res[name] = r
    res["both_robots_sample_and_volumes_s"] = total
    PL = sample(arms["omni"], N, 0)
    res["mapped_inside_fraction_7000_s"] = best_of(lambda: mapped_inside_fraction(Mapping(), PL, arms["puma560_3dof"]))
    res["follower_field_64_cells_s"] = best_of(lambda: WorkspaceField.of_arm(arms["puma560_3dof"]), repeat=3)
    path = write_results("workspace", res)
    for k, v in res.items():
        print(k, v)
    print("written", path)


if __name__ == "__main__":
    main()
