"""The real-time live loop: scripted equals batch, headless outputs, force estimate, OpenHaptics stand-in."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from teleadapt.cli import app
from teleadapt.devices import _rt
from teleadapt.devices.base import DeviceError, open_device
from teleadapt.devices.runner import RealtimeRunner, prepare_device_params, run_headless, timing_summary
from teleadapt.loop import N_REC, V
from teleadapt.scenario import load_scenario
from teleadapt.sim import build, simulate
from teleadapt.trace import load_trace

STANDIN = Path(__file__).parent / "standin"


@pytest.fixture(scope="module")
def sc():
    # the moves toward object 1 and the start of the push (contact from 5.16 s)
    return load_scenario("paper-ideal-object1").override({"duration": 6.0, "record_every": 1})


@pytest.fixture(scope="module")
def batch(sc):
    return simulate(sc)


def test_scripted_live_run_equals_the_batch_run_tick_for_tick(sc, batch):
    # 4x faster than real time (period 0.25 ms): the ticks and inputs do not depend on the clock
    res = run_headless(sc, "scripted", period=2.5e-4, priority=False)
    tr = res.trace
    assert res.timing["ticks"] == 6000 and res.timing["stop_reason"] == "done"
    assert tr.names() == batch.names() and len(tr) == len(batch) == 6000
    for name in batch.names():
        np.testing.assert_array_equal(tr[name], batch[name], err_msg=name)
    assert np.max(batch["F_e"][:, 0]) > 0.5  # the run reached contact: the comparison covers it
    assert tr.meta["live"] is True and tr.meta["device"] == "scripted"


def test_a_blocking_run_gives_its_caller_its_own_priority_back(sc):
    """``RealtimeRunner.run`` raises the calling thread's priority (SCHED_FIFO where allowed) and
    puts it back when it returns: a process started from that thread later would inherit it (a
    browser spinning at SCHED_FIFO on both cores hung a CI run for 15 min)."""
    import os

    from teleadapt.devices.runner import priority_state, raise_priority, restore_priority

    before = priority_state()
    res = run_headless(sc, "scripted", duration=0.05, priority=True)
    assert res.timing["ticks"] == 50
    assert priority_state() == before
    got = raise_priority()  # and the pair by hand: whatever the OS allowed, restore undoes it
    try:
        if got.startswith("SCHED_FIFO"):
            assert os.sched_getscheduler(0) == os.SCHED_FIFO
    finally:
        restore_priority(before)
    assert priority_state() == before


def test_a_pinned_run_keeps_one_cpu_and_gives_the_caller_its_set_back(sc, batch):
    """``pin_cpu=True`` keeps the tick thread on one CPU (the last allowed one) while it runs,
    says which in ``timing.json``, changes no tick, and leaves the caller its own CPU set."""
    import os

    if not hasattr(os, "sched_getaffinity") or len(os.sched_getaffinity(0)) < 2:
        pytest.skip("one CPU (or no affinity control): nothing to pin")
    before = os.sched_getaffinity(0)
    res = run_headless(sc, "scripted", duration=0.3, period=5e-4, priority=False, pin_cpu=True)
    assert res.timing["cpu"] == max(before)
    assert os.sched_getaffinity(0) == before
    for name in batch.names():
        np.testing.assert_array_equal(res.trace[name], batch[name][:300], err_msg=name)
    off = run_headless(sc, "scripted", duration=0.05, priority=False)
    assert off.timing["cpu"] is None  # off by default


def test_the_warming_tick_leaves_the_run_unchanged(sc, batch):
    """At 1 kHz the runner runs a warming tick on a copy of the state before each deadline
    (``warm_tick``); the ticks of the state itself stay those of ``teleadapt run``."""
    res = run_headless(sc, "scripted", duration=1.5, priority=False)
    assert res.timing["warm_tick"] is True and res.timing["ticks"] == 1500
    assert res.timing["warm_ticks"] > 0  # on a loaded machine some are left out (no time before the deadline)
    for name in batch.names():
        np.testing.assert_array_equal(res.trace[name], batch[name][:1500], err_msg=name)
    off = run_headless(sc, "scripted", duration=0.2, priority=False, warm_tick=False)
    assert off.timing["warm_tick"] is False and off.timing["warm_ticks"] == 0


def test_the_shadow_state_is_a_copy_of_the_same_type():
    import numba

    b = build(load_scenario("paper-ideal-object1"))
    sh = _rt.make_shadow(b.state)
    assert numba.typeof(sh.S2) == numba.typeof(b.state)
    # every view of the bus in the state is the same view of the shadow's bus
    assert np.shares_memory(sh.S2.leader.X, sh.S2.v) and not np.shares_memory(sh.S2.v, b.state.v)
    b.state.v[:] = 7.0
    b.state.tick[0] = 42
    for s, d in zip(sh.src, sh.dst):
        d[:] = s
    assert np.all(sh.S2.v == 7.0) and sh.S2.tick[0] == 42 and np.all(sh.S2.leader.X == 7.0)
    assert sum(a.size for a in sh.src) >= b.state.v.nbytes


def test_headless_cli_writes_trace_metrics_and_timing(tmp_path):
    out = tmp_path / "live"
    r = CliRunner().invoke(app, ["live", "paper-ideal-object1", "--device", "scripted", "--duration", "0.5",
                                 "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert sorted(p.name for p in out.iterdir()) == ["metrics.json", "scenario.toml", "timing.json", "timing.png",
                                                     "trace.npz"]
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # staging folder gone
    t = json.loads((out / "timing.json").read_text())
    assert t["ticks"] == 500 and t["recorded_ticks"] == 500
    for k in ("late_fraction", "worst_late_ms", "mean_tick_us", "p999_tick_us"):
        assert np.isfinite(t[k]) and t[k] >= 0, k
    assert 0 <= t["late_fraction"] <= 1 and t["late_ticks"] == round(t["late_fraction"] * 500)
    assert sum(t["histogram"]["counts"]) == 500
    assert t["p999_tick_us"] <= t["max_tick_us"] and t["mean_tick_us"] <= t["max_tick_us"]
    assert len(load_trace(out / "trace.npz")) == 500  # the scenario's record_every (1), as teleadapt run
    m = json.loads((out / "metrics.json").read_text())
    assert m["finite"] is True
    # bad input: exit 2, nothing written
    for args in (["--device", "joystick"], ["--device", "scripted", "--duration", "-1"],
                 ["--device", "browser", "--duration", "1"]):
        r = CliRunner().invoke(app, ["live", "paper-ideal-object1", *args, "--out", str(tmp_path / "bad")])
        assert r.exit_code == 2, (args, r.output)
    assert not (tmp_path / "bad").exists()


def test_timing_summary_counts_late_ticks():
    from teleadapt.devices.runner import TickTimes

    t = TickTimes(10)
    late = [0.0, 1e-4, 2.5e-3, 0.0, 1.5e-3]
    for i, x in enumerate(late):
        t.late[i] = x
        t.work[i] = 1e-5 * (i + 1)
        t.work_sum += 1e-5 * (i + 1)
        t.n += 1
        if x > 1e-3:
            t.late_count += 1
        t.worst_late = max(t.worst_late, x)
    s = timing_summary(t, 1e-3)
    assert s["late_ticks"] == 2 and s["late_fraction"] == pytest.approx(0.4)
    assert s["worst_late_ms"] == pytest.approx(2.5)
    assert s["mean_tick_us"] == pytest.approx(30.0)
    assert s["histogram"]["counts"][-1] == 1  # beyond two periods
    assert sum(s["histogram"]["counts"]) == 5


def test_force_estimate_on_the_simulated_omni(sc, batch):
    """F_h from the leader's dynamics (encoder angles only) against eq. 1's force of the loop."""
    b = build(sc)
    n = b.n_ticks
    ep = _rt.est_params(b.params.leader.nominal, b.params.dt, derive_qd=True, write_meas=False, accel_hz=30.0)
    log = np.zeros((n, 3))

    class Free:
        k = 0

        def between(self, pos, phase):
            self.k += 1
            return 1 if self.k <= n else 0

    _rt.DRIVERS[99] = Free()
    rec = np.full((n, N_REC), np.nan)
    _rt.rt_run(b.params, b.state, rec, 1, 0, 99, ep, _rt.est_state(), log, _rt.make_shadow(b.state))
    F = batch["F_h"]
    err = log[10:] - F[10:]  # after the differences have two samples
    rms = np.sqrt(np.mean(np.sum(err**2, axis=1)))
    peak = np.max(np.linalg.norm(F, axis=1))
    assert peak > 1.0
    assert rms < 0.1 * peak, (rms, peak)
    # and the estimate follows the force (correlation per axis where the force moves)
    for i in range(3):
        if np.std(F[:, i]) > 0.1:
            assert np.corrcoef(log[10:, i], F[10:, i])[0, 1] > 0.95


# ----------------------------------------------------------------------------- openhaptics (stand-in)


@pytest.fixture
def standin(monkeypatch):
    monkeypatch.syspath_prepend(str(STANDIN))
    for m in [m for m in sys.modules if m.split(".")[0] == "pyOpenHaptics"]:
        monkeypatch.delitem(sys.modules, m)
    from pyOpenHaptics._state import STANDIN as st

    st.reset()
    st.rate_hz = 2000.0
    yield st
    st.stop.set()
    for m in [m for m in sys.modules if m.split(".")[0] == "pyOpenHaptics"]:
        sys.modules.pop(m, None)


def test_openhaptics_without_the_package_says_how_to_install():
    assert "pyOpenHaptics" not in sys.modules
    with pytest.raises(DeviceError, match=r"pip install 'teleadapt\[haptics\]'"):
        from teleadapt.devices.openhaptics import import_pyopenhaptics

        import_pyopenhaptics()


def _schedule_jitter_ms(n=300):
    """p99 overshoot of a 1 ms sleep on this machine right now, ms."""
    over = []
    for _ in range(n):
        t = time.perf_counter()
        time.sleep(1e-3)
        over.append(time.perf_counter() - t - 1e-3)
    return 1e3 * float(np.percentile(over, 99))


@pytest.fixture
def periods():
    """Schedules to try, fastest first: 1 kHz where this machine holds it now, then 10 ms (a
    virtual machine with CPU steal, a loaded host: a stall there reads as a device that stopped
    answering; 50 ms on a machine under heavy load). The properties checked (force within the device's limit, a stop within two
    periods of the last answer) hold for any period; the stand-in's servo runs at twice the
    loop's rate, as a real Omni's 1 kHz servo would beside a slower loop."""
    j = _schedule_jitter_ms()
    print(f"p99 overshoot of a 1 ms sleep: {j:.2f} ms")
    return ([1e-3] if j <= 0.5 else []) + [10e-3, 50e-3]


def _stand_in_at(standin, period):
    standin.stop.set()  # the servo thread of an earlier try
    if standin.thread is not None:
        standin.thread.join(1.0)
    standin.reset()
    standin.rate_hz = 2.0 / period


def _omni_runner(sc, dev, n_ticks=None, period=1e-3):
    b = build(sc)
    P = prepare_device_params(b.params, dev)
    assert P.leader.external and P.external_force and not b.params.external_force
    return RealtimeRunner(P, b.state, dev, n_ticks=n_ticks, built=b, period=period), b


def test_openhaptics_forces_stay_within_the_device_limit(sc, standin, periods):
    for period in periods:
        _stand_in_at(standin, period)
        dev = open_device("openhaptics", max_force=0.3, period=period)
        runner, b = _omni_runner(sc, dev, n_ticks=400 if period < 0.02 else 150, period=period)
        runner.run()
        if runner.reason != "done" and "stopped answering" in runner.reason and period != periods[-1]:
            print(f"at {1e3 * period:g} ms: {runner.reason} (the machine stalled); slower")
            continue
        break
    assert runner.reason == "done", runner.reason
    f = np.array([x for _, x in standin.forces])
    norms = np.linalg.norm(f, axis=1)
    assert len(f) > 100
    assert norms.max() <= 0.3 + 1e-12
    assert norms.max() > 0.29  # the leader's command asked for more: the limit acted
    # the device's joints are the leader's: the model's q1 = -HD joint 1
    q_dev = standin.joints(time.perf_counter() - standin.t0)
    np.testing.assert_allclose(b.state.v[V.q_l, 1:], q_dev[1:], atol=1e-12)
    assert np.all(np.isfinite(b.state.v[V.F_h]))
    assert standin.forces[-1][1] == (0.0, 0.0, 0.0)  # left at zero force


def test_openhaptics_device_that_stops_answering_stops_the_loop_with_zero_force(sc, standin, periods):
    for period in periods:
        _stand_in_at(standin, period)
        dev = open_device("openhaptics", max_force=3.3, period=period)
        runner, b = _omni_runner(sc, dev, period=period)
        runner.start()
        time.sleep(max(0.4, 40 * period))
        if not runner.running and period != periods[-1]:
            print(f"at {1e3 * period:g} ms: {runner.reason} before the unplug (the machine stalled); slower")
            continue
        break
    assert runner.running, runner.reason
    standin.unplug()
    t_unplug = time.perf_counter()
    runner.join(2.0)
    assert not runner.running
    assert runner.reason.startswith("device:") and "stopped answering" in runner.reason
    # stopped at the second tick without a new sample, or at the first one where a late tick
    # (a loaded machine) already found the last answer over two periods old
    assert dev._misses in (1, 2), dev._misses
    last = standin.last_callback_t
    print(f"period {1e3 * period:g} ms: stopped {1e3 * (runner.t_end - last):.2f} ms after the device's last answer")
    # within two periods of the first tick that found no new sample; from the last answer that is
    # under three periods (worst case: the last answer lands just after a tick's read, the next
    # tick still sees it as new, the two after it find none), plus this machine's scheduling: a
    # fixed slack and the latest tick the runner saw
    slack = (2e-3 if period < 5e-3 else 5e-3) + runner.times.worst_late
    assert runner.t_end - last < 3 * runner.period + slack, (runner.t_end - last, runner.times.worst_late)
    assert runner.t_end - t_unplug < 0.1 + 5 * period
    # zero force from then on: the command, and the last force handed to the device
    np.testing.assert_array_equal(dev._cmd, 0.0)
    assert standin.forces[-1][1] == (0.0, 0.0, 0.0)
    assert [x for t, x in standin.forces if t > runner.t_end] in ([], [(0.0, 0.0, 0.0)])
