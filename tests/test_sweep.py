"""``teleadapt sweep`` (issue 11): specs, sampling, the Dask engine, resume, killed workers, figures.

One reference sweep (random sample, local cluster of two worker processes) is run once per
module; the cluster of separate ``dask scheduler`` / ``dask worker`` processes, the sweep killed
with SIGKILL and resumed, and the sweep that loses a worker must each give the same table (every
column but the timings). Variants are 2 s long: the point is the bookkeeping, not the physics.
"""

from __future__ import annotations

import csv
import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from teleadapt.cli import app
from teleadapt.plots_sweep import HEALTH_ORDER, pivot
from teleadapt.sweep import TIMING_COLUMNS, SweepError, load_spec, plan, read_results, run_sweep, sample_variants

runner = CliRunner()

SHARED_SPEC = """
base = "paper-ideal-object1"
name = "shared"
sample = "random"
n = 16
seed = 7
chunk = 1
keep = "failed"

[set]
duration = 2.0

[vary."follower.gains.kp"]
min = 400.0
max = 1200.0

[vary."leader.compensator.enabled"]
values = [true, false]

[vary."mapping.force_scale"]
min = 0.5
max = 2.0
log = true
"""


def _flat(text: str) -> str:
    return " ".join(text.split())


def _same(a, b) -> bool:
    if isinstance(b, (list, dict)) and isinstance(a, str):  # the table keeps lists as JSON (docs/sweeps.md)
        return json.loads(a) == json.loads(json.dumps(b))
    na = a is None or (isinstance(a, float) and math.isnan(a))
    nb = b is None or (isinstance(b, float) and math.isnan(b))
    return (na and nb) if (na or nb) else a == b


def _comparable(rows):
    return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in rows]


def assert_same_table(got, want):
    got, want = _comparable(got), _comparable(want)
    assert [r["index"] for r in got] == [r["index"] for r in want]
    assert set(got[0]) == set(want[0])
    for g, w in zip(got, want):
        bad = {k: (g[k], w[k]) for k in w if not _same(g[k], w[k])}
        assert not bad, f"variant {w['index']} differs: {bad}"


@pytest.fixture(scope="module")
def shared_spec(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("spec") / "shared.toml"
    p.write_text(SHARED_SPEC)
    return p


@pytest.fixture(scope="module")
def reference(shared_spec, tmp_path_factory):
    """The uninterrupted local sweep (2 worker processes) every other run must equal."""
    out = tmp_path_factory.mktemp("ref") / "sweep"
    res = run_sweep(shared_spec, out, workers=2)
    return out, res, read_results(out)


# ----------------------------------------------------------------------------- spec and sampling


def test_same_seed_same_variants_lhs_strata(shared_spec):
    spec, _ = load_spec(shared_spec)
    a, b = sample_variants(spec), sample_variants(spec)
    assert a == b and len(a) == 16
    other = sample_variants(spec.model_copy(update={"seed": 8}))
    assert other != a
    lhs = spec.model_copy(update={"sample": "lhs", "n": 40})
    v = sample_variants(lhs)
    kp = np.array([x["follower.gains.kp"] for x in v])
    # Latin hypercube: exactly one draw in each of the 40 equal strata of [400, 1200]
    assert sorted(np.floor((kp - 400.0) / 800.0 * 40).astype(int).tolist()) == list(range(40))
    fs = np.log(np.array([x["mapping.force_scale"] for x in v]) / 0.5) / np.log(4.0)
    assert sorted(np.floor(fs * 40).astype(int).tolist()) == list(range(40))
    # a values list is stratified too: 40 draws over two values, 20 each
    assert sum(x["leader.compensator.enabled"] for x in v) == 20


def test_booleans_lists_integers_and_grid_groups(tmp_path):
    spec = tmp_path / "s.toml"
    spec.write_text("""
base = "paper-ideal-object1"
sample = "grid"
grids = [["follower.compensator.enabled", "operator.actions.2.profile"], ["filter.order"]]
[vary."follower.compensator.enabled"]
values = [true, false]
[vary."operator.actions.2.profile"]
values = [[[0.0, 0.5], [2.0, 0.5]], [[0.0, 3.0], [2.0, 3.0], [3.0, 0.0]]]
[vary."filter.order"]
min = 3
max = 6
count = 4
""")
    p = plan(spec)
    assert len(p) == 2 * 2 + 4
    assert p.group == [0, 0, 0, 0, 1, 1, 1, 1]
    for v, sc in zip(p.variants, p.scenarios):
        assert sc.follower.compensator.enabled is v["follower.compensator.enabled"]
        assert sc.operator.actions[2].profile == v["operator.actions.2.profile"]
        assert sc.filter.order == v["filter.order"] and isinstance(v["filter.order"], int)
    assert [v["filter.order"] for v in p.variants[4:]] == [3, 4, 5, 6]
    # keys a group does not vary stay at the base scenario's value
    assert all(v["filter.order"] == 3 for v in p.variants[:4])
    assert all(v["follower.compensator.enabled"] is True for v in p.variants[4:])


def test_bad_variant_refused_before_running(tmp_path):
    spec = tmp_path / "bad.toml"
    spec.write_text("""
base = "paper-ideal-object1"
[vary."objects.0.stiffness"]
values = [500.0, -5.0, 800.0]
""")
    out = tmp_path / "out"
    r = runner.invoke(app, ["sweep", str(spec), "--out", str(out)])
    assert r.exit_code == 2, r.output
    msg = _flat(r.output)
    assert "variant 1 (objects.0.stiffness = -5.0)" in msg and "greater than or equal to 0" in msg
    assert "variant 0" not in msg and "variant 2" not in msg
    assert not out.exists()
    # an unknown key and a bad spec field are refused by name too
    spec.write_text('base = "paper-ideal-object1"\n[vary."objects.0.stifness"]\nvalues = [1.0]\n')
    r = runner.invoke(app, ["sweep", str(spec), "--out", str(out)])
    assert r.exit_code == 2 and "objects.0.stifness" in _flat(r.output)
    spec.write_text('base = "paper-ideal-object1"\nsample = "random"\n[vary."sensor.noise_std"]\nmin = 0.0\n'
                    'max = 0.1\n')
    r = runner.invoke(app, ["sweep", str(spec), "--out", str(out)])
    assert r.exit_code == 2 and "needs the number of variants n" in _flat(r.output)
    assert not out.exists()


def test_set_option_adds_to_the_specs_set(tmp_path):
    """``--set`` adds to the spec's [set]: the same row as the [set] line, a bad value refused by name."""
    spec = tmp_path / "one.toml"
    spec.write_text('base = "paper-ideal-object1"\n[set]\nduration = 1.0\n[vary."objects.0.stiffness"]\n'
                    "values = [800.0]\n")
    r = runner.invoke(app, ["sweep", str(spec), "--out", str(tmp_path / "a"), "--workers", "1", "--quiet",
                            "--set", "duration=0.5", "--set", "channel.delay_s=0.01"])
    assert r.exit_code == 0, r.output
    (row,) = read_results(tmp_path / "a")
    assert row["ticks"] == 500 and row["delay_seen_round_trip_mean_s"] > 0.0
    r = runner.invoke(app, ["sweep", str(spec), "--out", str(tmp_path / "b"), "--set", "channel.passivity=wave"])
    assert r.exit_code == 2 and "channel.passivity" in _flat(r.output) and not (tmp_path / "b").exists()


def test_pivot_worst_over_other_keys():
    rows = [
        {"a": 1.0, "b": True, "m": 0.5, "health": "ok"},
        {"a": 1.0, "b": True, "m": 0.7, "health": "degraded"},
        {"a": 2.0, "b": True, "m": math.nan, "health": "unstable"},
        {"a": 1.0, "b": False, "m": 0.1, "health": "ok"},
    ]
    xs, ys, M, H, n = pivot(rows, "a", "b", "m")
    assert xs == [1.0, 2.0] and ys == [False, True]
    assert M[1, 0] == 0.7 and M[0, 0] == 0.1 and np.isnan(M[1, 1]) and np.isnan(M[0, 1])
    assert H[1, 0] == HEALTH_ORDER.index("degraded") and H[1, 1] == HEALTH_ORDER.index("unstable")
    assert H[0, 1] == -1 and n[1, 0] == 2


# ----------------------------------------------------------------------------- runs


def test_one_variant_equals_teleadapt_run(tmp_path):
    """The sweep's row holds exactly the metrics.json of ``teleadapt run`` (bar the loop's wall time)."""
    r = runner.invoke(app, ["run", "paper-ideal-object1", "--set", "duration=5.5", "--set",
                            "objects.0.stiffness=800.0", "--json", "--no-svg", "--out", str(tmp_path / "run")])
    assert r.exit_code == 0, r.output
    ran = json.loads((tmp_path / "run" / "metrics.json").read_text())
    spec = tmp_path / "one.toml"
    spec.write_text('base = "paper-ideal-object1"\n[set]\nduration = 5.5\n[vary."objects.0.stiffness"]\n'
                    "values = [800.0]\n")
    r = runner.invoke(app, ["sweep", str(spec), "--out", str(tmp_path / "sw"), "--workers", "1", "--quiet"])
    assert r.exit_code == 0, r.output
    (row,) = read_results(tmp_path / "sw")
    assert row["index"] == 0 and row["objects.0.stiffness"] == 800.0 and row["status"] == "ok"
    assert ran["finite"] is True and math.isfinite(ran["K_hat_contact"])  # the run reached contact
    for k, v in ran.items():
        if k != "wall_s":
            assert _same(row[k], v), (k, row[k], v)


def test_reference_sweep_table_csv_summary_report(reference):
    out, res, rows = reference
    assert len(rows) == 16 and [r["index"] for r in rows] == list(range(16))
    assert {r["status"] for r in rows} <= {"ok", "unstable", "failed"}
    assert all(r["ticks"] == 2000 for r in rows if r["status"] == "ok")
    spec, _ = load_spec(out / "spec.toml")
    variants = sample_variants(spec)
    for r, v in zip(rows, variants):
        assert all(r[k] == v[k] for k in v)
    with open(out / "results.csv") as f:
        csv_rows = list(csv.DictReader(f))
    assert len(csv_rows) == 16
    for c, r in zip(csv_rows, rows):
        assert float(c["follower.gains.kp"]) == r["follower.gains.kp"]
        x = r["position_error_max_m"]
        assert (c["position_error_max_m"] == "") if math.isnan(x) else float(c["position_error_max_m"]) == x
    meta = json.loads((out / "sweep.json").read_text())
    assert meta["state"] == "complete" and meta["counts"]["done"] == 16
    assert meta["counts"]["ok"] + meta["counts"]["unstable"] + meta["counts"]["failed"] == 16
    assert meta["throughput"]["ticks"] == sum(r["ticks"] for r in rows if r["status"] != "failed")
    assert meta["variant_ticks_per_s"] > 0
    # the report inlines its figures (nothing external); redraw rewrites it from the table
    (out / "report.html").unlink()
    r = runner.invoke(app, ["sweep", "--redraw", str(out)])
    assert r.exit_code == 0, r.output
    html = (out / "report.html").read_text()
    assert html.count("data:image/png;base64,") >= 2 and "src='http" not in html and 'src="http' not in html
    for stem in ("distributions", "scatter_position_error_max_m"):
        assert (out / "figures" / f"{stem}.png").stat().st_size > 0
        assert (out / "figures" / f"{stem}.svg").stat().st_size > 0


def test_existing_out_refused_without_resume(reference, shared_spec):
    out, _, _ = reference
    r = runner.invoke(app, ["sweep", str(shared_spec), "--out", str(out), "--quiet"])
    assert r.exit_code == 2 and "--resume" in _flat(r.output)
    with pytest.raises(SweepError, match="different sweep"):
        other = shared_spec.parent / "other.toml"
        other.write_text(SHARED_SPEC.replace("seed = 7", "seed = 8"))
        run_sweep(other, out, resume=True)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _stop(procs) -> None:
    for p in procs:
        if p.poll() is None:
            p.terminate()
    for p in procs:
        try:
            p.wait(10)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(10)


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """A scheduler and two workers, each its own process, on 127.0.0.1 (workers without nannies)."""
    port = _free_port()
    addr = f"tcp://127.0.0.1:{port}"
    log = tmp_path_factory.mktemp("cluster")
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    procs = []
    try:
        procs.append(subprocess.Popen([sys.executable, "-m", "dask", "scheduler", "--host", "127.0.0.1", "--port",
                                       str(port), "--no-dashboard"], stdout=open(log / "scheduler.log", "w"),
                                      stderr=subprocess.STDOUT, env=env))
        for i in range(2):
            procs.append(subprocess.Popen([sys.executable, "-m", "dask", "worker", addr, "--nthreads", "1",
                                           "--no-nanny", "--host", "127.0.0.1", "--no-dashboard",
                                           "--death-timeout", "60", "--name", f"w{i}"],
                                          stdout=open(log / f"worker{i}.log", "w"), stderr=subprocess.STDOUT,
                                          env=env))
        from distributed import Client

        client = Client(addr, timeout="60s")
        client.wait_for_workers(2, timeout=120)
        pids = client.run(os.getpid)
        yield addr, client, procs, pids
        client.close()
    finally:
        _stop(procs)


@pytest.mark.slow
def test_cluster_of_processes_equals_local(reference, shared_spec, cluster, tmp_path):
    addr, _, procs, _ = cluster
    out = tmp_path / "remote"
    r = runner.invoke(app, ["sweep", str(shared_spec), "--out", str(out), "--scheduler", addr, "--quiet"])
    assert r.exit_code == 0, r.output
    assert_same_table(read_results(out), reference[2])
    meta = json.loads((out / "sweep.json").read_text())
    assert meta["throughput"]["scheduler"] == addr and meta["throughput"]["workers"] == 2
    assert all(p.poll() is None for p in procs)  # the sweep leaves the cluster running


@pytest.mark.slow
def test_killed_worker_loses_no_variant(reference, shared_spec, cluster, tmp_path):
    addr, client, procs, pids = cluster
    by_pid = {p.pid: p for p in procs[1:]}
    killed = []

    def on_event(e):
        if e.kind == "chunk" and not killed:
            # the worker that did not just report is (or soon will be) running a task: kill it
            busy = client.processing()
            victims = [a for a, tasks in busy.items() if tasks] or list(pids)
            victim = by_pid[pids[victims[0]]]
            os.kill(victim.pid, signal.SIGKILL)
            victim.wait(10)
            killed.append(victims[0])

    out = tmp_path / "killed"
    run_sweep(shared_spec, out, scheduler=addr, on_event=on_event)
    assert killed and sum(p.poll() is None for p in procs[1:]) == 1
    assert_same_table(read_results(out), reference[2])


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
        return True
    except ProcessLookupError:
        return False


@pytest.mark.slow
def test_sigkill_then_resume_equals_uninterrupted(reference, shared_spec, tmp_path):
    out = tmp_path / "resumed"
    cmd = [sys.executable, "-m", "teleadapt.cli", "sweep", str(shared_spec), "--out", str(out), "--workers", "2",
           "--quiet"]
    proc = subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 300
        while len(list((out / "parts").glob("part-*.parquet"))) < 2:
            assert proc.poll() is None, proc.stderr.read().decode()
            assert time.monotonic() < deadline, "no variant finished"
            time.sleep(0.01)
        os.killpg(proc.pid, signal.SIGKILL)  # the sweep and its cluster's processes
        proc.wait(10)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(10)
    for _ in range(100):
        if not _group_alive(proc.pid):
            break
        time.sleep(0.1)
    assert not _group_alive(proc.pid)
    done = read_results(out) if (out / "results.parquet").is_file() else []
    from teleadapt.sweep import _read_parts

    parts = _read_parts(out).to_pylist()
    assert 2 <= len(parts) < 16, "the sweep was killed after it ended: nothing to resume"
    assert len(done) <= len(parts)  # the table is rebuilt from the parts, never ahead of them
    r = subprocess.run(cmd + ["--resume"], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert_same_table(read_results(out), reference[2])
    meta = json.loads((out / "sweep.json").read_text())
    assert meta["state"] == "complete"
    assert meta["sessions"][-1]["variants_run"] == 16 - len(parts)
