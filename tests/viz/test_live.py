"""Real-time pacing and the live session, driven by a fake clock."""

from __future__ import annotations

import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from teleadapt.sim import build
from teleadapt.trace import load_trace
from teleadapt.viz.live import LiveSession, RealtimePacer

DT = 1e-3


# ----------------------------------------------------------------------------- the pacer


def test_steady_steps_run_what_real_time_asks(clock):
    p = RealtimePacer(DT, clock=clock)
    p.start()
    got = []
    for _ in range(100):
        clock.advance(0.01)
        got.append(p.due())
    assert got == [10] * 100
    s = p.stats()
    assert s.sim_time == pytest.approx(1.0) and s.overruns == 0 and s.dropped == 0
    assert s.realtime_factor == pytest.approx(1.0, rel=1e-9)
    assert -1e-6 * DT <= s.lag < DT  # (clock rounding: 1000.0 + 100 * 0.01 != 1001.0)


def test_first_call_starts_and_runs_nothing(clock):
    p = RealtimePacer(DT, clock=clock)
    assert not p.started
    assert p.due() == 0 and p.started
    clock.advance(0.0105)
    assert p.due() == 10  # the 11th tick ends in the future: not yet


def test_catches_up_after_a_short_stall(clock):
    p = RealtimePacer(DT, clock=clock, max_catchup=0.1)
    p.start()
    clock.advance(0.01)
    assert p.due() == 10
    clock.advance(0.05)  # a 50 ms hiccup: within the catch-up limit
    assert p.due() == 50
    assert p.stats().overruns == 0


def test_long_stall_is_an_overrun_and_drops_the_excess(clock):
    p = RealtimePacer(DT, clock=clock, max_catchup=0.1)
    p.start()
    clock.advance(0.5)
    assert p.due() == 100  # at most 0.1 s of ticks in one call
    s = p.stats()
    assert s.overruns == 1 and s.dropped == pytest.approx(0.4)
    assert -1e-6 * DT <= s.lag < DT  # (clock rounding: 1000.0 + 100 * 0.01 != 1001.0)
    for _ in range(5):  # then back to real time, not a fast-forward
        clock.advance(0.01)
        assert p.due() == 10
    assert p.stats().overruns == 1


def test_pause_excludes_the_paused_time(clock):
    p = RealtimePacer(DT, clock=clock)
    p.start()
    clock.advance(0.2)
    assert p.due() == 100  # capped: 0.1 s catch-up
    p.pause()
    clock.advance(5.0)
    assert p.due() == 0
    p.resume()
    clock.advance(0.01)
    assert p.due() == 10
    assert p.stats().wall_time == pytest.approx(0.21)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(min_value=0.0, max_value=0.3, allow_nan=False), min_size=1, max_size=60),
       st.sampled_from([1e-3, 5e-4, 2e-3]))
def test_never_ahead_of_the_clock(clock_factory, steps, dt):
    clock = clock_factory()
    p = RealtimePacer(dt, clock=clock, max_catchup=0.1)
    p.start()
    for h in steps:
        clock.advance(h)
        n = p.due()
        assert 0 <= n <= p.max_ticks
        s = p.stats()
        assert s.sim_time <= s.wall_time + 1e-6 * dt
        assert -1e-6 * dt <= s.lag < dt


def test_pacer_checks_its_arguments():
    with pytest.raises(ValueError, match="dt"):
        RealtimePacer(0.0)
    with pytest.raises(ValueError, match="max_catchup"):
        RealtimePacer(1e-3, max_catchup=1e-4)


# ----------------------------------------------------------------------------- the session


def _min_jerk(tau):
    tau = min(max(tau, 0.0), 1.0)
    return tau**3 * (10 - 15 * tau + 6 * tau**2)


def test_session_follows_a_scripted_person_to_object_1(scenario, short_trace, clock, tmp_path):
    """A person moves their aim toward object 1 and, as people do, corrects it by eye."""
    s = LiveSession(build(scenario), clock=clock)
    snap0 = s.snapshot()
    np.testing.assert_allclose(snap0.X_f, [0.3934, -0.1113, 0.0432], atol=2e-4)  # fkine(q0), before a tick
    s.start()
    s.start_recording()
    p0 = s.intent_follower_frame()
    target = np.array([0.57, 0.0, 0.0])  # 3 cm in front of object 1's surface (x = 0.60)
    aim = np.zeros(3)
    for k in range(200):  # 2 s of wall-clock time in 10 ms steps
        clock.advance(0.01)
        goal = p0 + (target - p0) * _min_jerk(k * 0.01 / 1.0)
        aim += 0.01 * 3.0 * (goal - s.snapshot().X_f)
        s.set_intent_follower_frame(goal + aim)
        assert s.step_realtime() == 10
    snap = s.snapshot()
    assert snap.ticks == 2000 and not snap.failed
    assert np.linalg.norm(snap.X_f - target) < 5e-3, snap.X_f
    assert np.all(snap.sel == 0)  # in free space
    assert snap.pacer.overruns == 0 and snap.pacer.realtime_factor == pytest.approx(1.0)
    np.testing.assert_allclose(snap.X_h, s.mapping.inverse(goal + aim))

    tr = load_trace(s.save(tmp_path / "live.npz"))
    assert tr.names() == short_trace.names()  # the channels of sim.run_built
    assert tr.units == short_trace.units
    assert len(tr) == 2000
    np.testing.assert_allclose(np.diff(tr.t), DT, atol=1e-12)
    for name in ("X_f", "q_f", "q_l", "F_h", "F_e", "X_h"):
        assert np.all(np.isfinite(tr[name])), name
    np.testing.assert_allclose(tr["X_h"][-1], snap.X_h)
    assert np.all(tr["action"] == -1)  # no scripted operator: the person is the script
    assert tr.meta["live"] is True and tr.scenario["operator"]["actions"] == []

    # then push into object 1 with the buttons: contact, and the selection leaves "free"
    s.stop_recording()
    for k in range(150):
        clock.advance(0.01)
        if k % 10 == 0 and k < 80:
            s.push(0, +1, 0.5)
        s.step_realtime()
    snap = s.snapshot()
    assert snap.F_e[0] > 0.1 and snap.X_f[0] > 0.60
    assert snap.sel[0] >= 1
    assert len(s.to_trace()) == 2000  # recording had stopped


def test_push_moves_the_intent_by_force_over_arm_stiffness(scenario, clock):
    s = LiveSession(build(scenario), clock=clock)
    x0 = s.state.ext_xh.copy()
    s.push(2, -1, 1.0)  # 1 N more, down into object 3
    dx = s.state.ext_xh - x0
    nl = s.mapping.inverse_rate(np.array([0.0, 0.0, -1.0]))
    nl /= np.linalg.norm(nl)
    np.testing.assert_allclose(np.cross(dx, nl), 0.0, atol=1e-15)  # along the leader-frame normal
    assert float(scenario.operator.kh) * dx @ nl == pytest.approx(1.0)


def test_session_edges(scenario, clock):
    s = LiveSession(build(scenario), clock=clock)
    assert s.params.external_intent and not s.built.params.external_intent
    with pytest.raises(ValueError, match="nothing recorded"):
        s.to_trace()
    with pytest.raises(ValueError, match="finite"):
        s.set_intent_follower_frame([np.nan, 0, 0])
    s.start()
    s.pause()
    clock.advance(1.0)
    assert s.step_realtime() == 0
    s.resume()
    clock.advance(0.02)
    assert s.step_realtime() == 20
    assert s.step(0) == 0
    with pytest.raises(ValueError, match="record_every"):
        LiveSession(build(scenario), record_every=0)


def test_recording_grows_and_stops_at_its_limit(scenario, clock):
    s = LiveSession(build(scenario), clock=clock, record_every=2, max_record_s=0.5)
    s.start_recording()
    for _ in range(10):
        s.step(100)  # 1 s in all
    assert not s.recording
    tr = s.to_trace()
    assert len(tr) == 250 and tr.meta["record_every"] == 2


# ----------------------------------------------------------------------------- the page (viser, no browser)


def test_live_app_steps_in_real_time(scenario, free_port, tmp_path):
    pytest.importorskip("viser")
    from teleadapt.viz.live import LiveApp

    s = LiveSession(build(scenario), record_every=5)
    s.compile()
    out = tmp_path / "rec.npz"
    t0 = time.perf_counter()
    app = LiveApp(s, port=free_port, out=out, verbose=False)
    try:
        app.cb_record.value = True
        time.sleep(0.5)
        app.let_go()
        # a stalled machine may run behind for a while: wait (bounded) for 0.3 s of loop time
        t_end = time.perf_counter() + 20.0
        while s.snapshot().t <= 0.3 and time.perf_counter() < t_end:
            time.sleep(0.05)
        snap = s.snapshot()
        assert 0.3 < snap.t <= time.perf_counter() - t0  # paced: never ahead of the clock
        assert snap.pacer.sim_time <= snap.pacer.wall_time + 1e-6
        app.cb_record.value = False  # saves
        assert app.last_saved == out and len(load_trace(out)) > 10
        assert "real-time factor" in app.status.content
        assert "admittance" in app.readout.content or "free" in app.readout.content
        assert app.draws > 3
        t_restart = time.perf_counter()
        app.restart()
        t_end = time.perf_counter() + 20.0
        while app.session.snapshot().t <= 0 and time.perf_counter() < t_end:
            time.sleep(0.02)
        assert app.session is not s and 0 < app.session.snapshot().t <= time.perf_counter() - t_restart
    finally:
        app.stop()


def test_recording_to_an_unwritable_path_goes_to_a_fallback(scenario, free_port, tmp_path):
    """A recording is never lost (issue 10): a path that cannot be written falls back to one
    that can, and the page says where. (Beside the other live-page tests, so that one worker
    compiles the real-time loop once.)"""
    pytest.importorskip("viser")
    from teleadapt.viz.live import LiveApp

    s = LiveSession(build(scenario), record_every=5)
    s.compile()
    (tmp_path / "file").write_text("x")
    bad = tmp_path / "file" / "rec.npz"  # a file where a folder should be: unwritable even for root
    live = LiveApp(s, port=free_port, out=bad, verbose=False)
    try:
        live.cb_record.value = True
        time.sleep(0.4)
        live.cb_record.value = False  # saves
        p = live.last_saved
        assert p is not None and p != bad and p.is_file()
        assert str(p) in live.message and "instead" in live.message
        assert len(load_trace(p)) > 5
        p.unlink()
    finally:
        live.stop()


@pytest.mark.filterwarnings("ignore::pytest.PytestUnhandledThreadExceptionWarning")
def test_live_app_survives_visers_cross_thread_race(scenario, free_port, tmp_path, monkeypatch):
    """viser's Event.set from the page thread can raise 'deque mutated during iteration'
    (seen in CI, it killed the page thread): the frame is skipped and counted, the page lives
    on; any other error still stops the loop and shows on the page."""
    pytest.importorskip("viser")
    from teleadapt.viz.live import LiveApp

    s = LiveSession(build(scenario), record_every=5)
    s.compile()
    app = LiveApp(s, port=free_port, out=tmp_path / "rec.npz", verbose=False)
    try:
        real_draw = app.draw
        calls = {"n": 0}

        def racy_draw():
            calls["n"] += 1
            if calls["n"] % 2:
                raise RuntimeError("deque mutated during iteration")
            real_draw()

        monkeypatch.setattr(app, "draw", racy_draw)
        t_end = time.perf_counter() + 20.0
        while calls["n"] < 8 and time.perf_counter() < t_end:
            time.sleep(0.05)
        assert calls["n"] >= 8 and app._thread.is_alive()
        assert app.draw_races >= 4 and app.draws >= 3

        def broken_draw():
            raise RuntimeError("something else")

        monkeypatch.setattr(app, "draw", broken_draw)
        app._thread.join(timeout=20.0)
        assert not app._thread.is_alive()
        assert "something else" in app.message
    finally:
        app.stop()
