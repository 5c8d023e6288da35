"""Golden traces: every preset reproduces the recorded signals of the loop they were saved from.

The files in ``tests/golden`` were written by ``tests/golden/make_golden.py`` when the robust
contact rule became the presets' default (issue 12); those in ``tests/golden/paper-rule`` from the
loop before it was split into stages (issue 9), and are now checked with ``contact_rule =
"paper"``, which gives that loop's rule back. Every signal must agree to 1e-9 relative (the
arithmetic is the same, so in practice exactly), on a subsample of rows and on full-rate
column statistics that catch a one-tick difference anywhere in the run. A deliberate change
of results regenerates them and is written in docs/deviations.md.
"""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from teleadapt.scenario import list_presets, load_scenario
from teleadapt.sim import simulate

HERE = Path(__file__).resolve().parent / "golden"
_spec = importlib.util.spec_from_file_location("make_golden", HERE / "make_golden.py")
make_golden = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(make_golden)

RTOL = 1e-9
#: tolerance against golden files written in another environment (another CPU or numeric
#: library version: make_golden.environment), relative to each signal's scale; measured
#: differences up to 8.3e-6 (make_golden's docstring)
RTOL_OTHER_ENV = 1e-4


def _close(a, b, atol, rtol=RTOL):
    a = np.asarray(a, float)
    b = np.asarray(b, float)
    same_nan = np.array_equal(np.isnan(a), np.isnan(b))
    same_inf = np.array_equal(np.isinf(a), np.isinf(b)) and np.array_equal(a[np.isinf(a)], b[np.isinf(b)])
    f = np.isfinite(a) & np.isfinite(b)
    ok = np.abs(a[f] - b[f]) <= rtol * np.abs(b[f]) + atol
    return same_nan and same_inf and bool(np.all(ok))


@pytest.mark.parametrize("rule", sorted(make_golden.SETS))
@pytest.mark.parametrize("name", sorted(list_presets()))
def test_preset_matches_golden_trace(name, rule):
    folder, override = make_golden.SETS[rule]
    path = folder / f"{name}.npz"
    assert path.is_file(), f"no golden trace for preset {name}: run tests/golden/make_golden.py {rule}"
    gold = np.load(path)
    tr = simulate(load_scenario(name).override(override))
    assert tr.meta["ticks"] == int(gold["meta/ticks"])
    now = make_golden.summarize(tr)
    names = {k.split("/", 1)[1] for k in gold.files if k.startswith("rows/")}
    assert names <= set(tr.names()), f"signals lost: {sorted(names - set(tr.names()))}"
    # the writer's environment: rounding for rounding; another CPU or library version: RTOL_OTHER_ENV
    env = make_golden.environment()
    written = str(gold["meta/environment"]) if "meta/environment" in gold.files else "unknown"
    rtol = RTOL if written == env else RTOL_OTHER_ENV
    bad = []
    for sig in sorted(names):
        g_rows, g_stat = gold[f"rows/{sig}"], gold[f"stat/{sig}"]
        # absolute floor: rtol of the signal's own scale (a zero crossing has no relative error)
        scale = np.nanmax(np.abs(np.where(np.isfinite(g_rows), g_rows, 0.0))) if g_rows.size else 0.0
        atol = rtol * max(scale, 1e-300)
        if not _close(now[f"rows/{sig}"], g_rows, atol, rtol):
            bad.append(f"{sig} (rows)")
        n = len(tr)
        st_atol = np.array([atol * n, atol * atol * n + 2 * atol * scale * n, atol, atol, 0.0])[:, None]
        if not _close(now[f"stat/{sig}"], g_stat, st_atol, rtol):
            bad.append(f"{sig} (full-rate statistics)")
    assert not bad, (f"{name}: signals differ from the golden trace (relative tolerance {rtol:g}; written in "
                     f"{written}, run in {env}): {', '.join(bad)}")
