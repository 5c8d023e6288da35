"""The issue-12 failure cases, paper contact rule against the default (robust) rule.

    python benchmarks/robustness_cases.py [--sweep DIR]

Runs each named case of docs/robustness.md ("The issue's failures, before and after") on
docs/robustness-session.toml twice: "before" with the sensor, selection and safety keys at the
paper rule (``contact_rule = "paper"`` values, the session's estimator settings kept), "after"
as the session is. Writes the table to ``benchmarks/results/robustness_cases.md``. With
``--sweep DIR`` (a finished ``teleadapt sweep paper-envelope --out DIR``) it also writes that
sweep's per-variant table to ``benchmarks/results/robustness_envelope.md``.
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

from teleadapt.metrics import compute_metrics
from teleadapt.scenario import PAPER_CONTACT_RULE, load_scenario
from teleadapt.sim import simulate

ROOT = Path(__file__).resolve().parents[1]
SESSION = ROOT / "docs" / "robustness-session.toml"
OUT = ROOT / "benchmarks" / "results"
#: the paper rule's values for the keys that are not the estimator's
BEFORE = {f"{sec}.{k}": v for sec, keys in PAPER_CONTACT_RULE.items() if sec != "estimator" for k, v in keys.items()}
APPROACH = {"slow": 0.000357, "fast": 0.0357}  # leader frame: 1 mm/s and 0.1 m/s on the follower


def _push(f):
    return {"operator.actions.2.profile": [[0.0, f], [13.5, f], [14.0, 0.0]]}


CASES = {
    "nominal": {},
    "noise0.2": {"sensor.noise_std": 0.2},
    "noise0.3_bias1_drift": {"sensor.noise_std": 0.3, "sensor.bias": 1.0, "sensor.drift": 0.05},
    "bias-1_drift": {"sensor.bias": -1.0, "sensor.drift": 0.05},
    "tool8_nofcomp": {"follower.perturbation.payload_kg": 8.0, "follower.compensator.enabled": False},
    "tool10_nocomp": {"follower.perturbation.payload_kg": 10.0, "follower.compensator.enabled": False,
                      "leader.compensator.enabled": False},
    "K50k_slow": {"objects.0.stiffness": 50000.0, "operator.approach_speed": APPROACH["slow"]},
    "K50k_fast": {"objects.0.stiffness": 50000.0, "operator.approach_speed": APPROACH["fast"]},
    "K50_slow_F0.5": {"objects.0.stiffness": 50.0, "operator.approach_speed": APPROACH["slow"], **_push(0.5)},
    "K20k_F5": {"objects.0.stiffness": 20000.0, **_push(5.0)},
}


def _row(name, m):
    return (f"| {name} | {'yes' if m['healthy'] else '**no**'} | {m['sustained_force_max_N']:.3g} | "
            f"{m['peak_force_N']:.3g} | {m['unhandled_contact_max_s']:.3g} | {m['false_contact_max_s']:.3g} | "
            f"{m['contacts_n']} ({sum(bool(c['admittance']) for c in m['contacts'])} adm.) | "
            f"{max((c['K_rel_error_end'] for c in m['contacts']), default=float('nan')) * 100:.3g} % |")


def cases() -> str:
    base = load_scenario(SESSION)
    lines = ["| case | healthy | sustained N | peak N | unhandled max s | false contact max s | contacts | K err max |",
             "|---|---|---:|---:|---:|---:|---|---:|"]
    for name, ov in CASES.items():
        for label, extra in (("before", BEFORE), ("after", {})):
            m = compute_metrics(simulate(base.override({**extra, **ov})))
            lines.append(_row(f"{name} ({label})", m))
            print(lines[-1], flush=True)
    return "\n".join(lines) + "\n"


def envelope(folder: Path) -> str:
    rows = list(csv.DictReader(open(folder / "results.csv")))
    lines = ["| # | grid | noise | bias | drift | tool | f.comp | l.comp | K | v_app | push | healthy | sustained N | "
             "unhandled max s | false max s | contacts | problems |", "|" + "---|" * 17]
    for r in rows:
        push = json.loads(r["operator.actions.2.profile"])[0][1] if r["operator.actions.2.profile"] else 2.0
        v = float(r["operator.approach_speed"] or 0.00357) * 2.8e3
        probs = "; ".join(p[:110] for p in json.loads(r["problems"] or "[]"))
        lines.append(f"| {r['index']} | {r['grid']} | {r['sensor.noise_std'] or 0} | {r['sensor.bias'] or 0} | "
                     f"{r['sensor.drift'] or 0} | {r['follower.perturbation.payload_kg'] or 5} | "
                     f"{'off' if r['follower.compensator.enabled'] == 'False' else 'on'} | "
                     f"{'off' if r['leader.compensator.enabled'] == 'False' else 'on'} | "
                     f"{r['objects.0.stiffness'] or 500} | {v:.3g} | {push:g} | "
                     f"{'yes' if r['healthy'] == 'True' else '**no**'} | {float(r['sustained_force_max_N']):.3g} | "
                     f"{float(r['unhandled_contact_max_s']):.3g} | {float(r['false_contact_max_s']):.3g} | "
                     f"{r['contacts_n']} | {probs} |")
    healthy = sum(r["healthy"] == "True" for r in rows)
    return "\n".join(lines) + f"\n\n{healthy} of {len(rows)} healthy\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sweep", type=Path, help="a finished paper-envelope sweep folder")
    ap.add_argument("--no-cases", action="store_true", help="only the sweep table")
    a = ap.parse_args()
    OUT.mkdir(parents=True, exist_ok=True)
    if not a.no_cases:
        (OUT / "robustness_cases.md").write_text(cases())
    if a.sweep:
        (OUT / "robustness_envelope.md").write_text(envelope(a.sweep))


if __name__ == "__main__":
    main()
