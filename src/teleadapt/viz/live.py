"""The live session: the compiled loop paced to wall-clock time, with a person as the operator.

The paper's experiment had a human moving the leader in real time. Here the person's
*intent* (the ``X_h`` of eq. 1, the point their central nervous system aims the hand at)
comes from the browser: they drag a gizmo in the follower's space, "where the PUMA should
go"; the session maps it back to the leader (inverse of eq. 9) into ``LoopState.ext_xh``,
and the loop's model of the operator's arm (eq. 1, ``F_h = K_h (X_h - X_l) - B_h Xd_l``)
turns it into the force on the simulated Omni. Everything else is the batch loop, unchanged:
:func:`teleadapt.loop.advance` run in small chunks.

Three layers:

* :class:`RealtimePacer`: how many ticks wall-clock time asks for (pure; any clock);
* :class:`LiveSession`: the loop state, the intent, pacing, recording to a
  :class:`~teleadapt.trace.Trace`, snapshots (no viser);
* :class:`LiveApp`: the viser page (gizmo, buttons, readouts) over a session.

No physical device is driven: the Omni is the simulated one of the scenario. A real
device would replace the simulated leader's measured pose and render ``F_h``; that is not
part of this module (``docs/viz.md``).
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from teleadapt import __version__
from teleadapt.blocks.operator import operator_params, operator_state
from teleadapt.loop import N_REC, V, advance
from teleadapt.sim import records_to_trace
from teleadapt.trace import Trace

__all__ = ["RealtimePacer", "PacerStats", "LiveSession", "LiveSnapshot", "LiveApp", "records_to_trace"]


# ======================================================================================
# pacing
# ======================================================================================


_EPS = 1e-6


@dataclass(frozen=True)
class PacerStats:
    """What the pacer measured (wall-clock seconds exclude pauses).

    Attributes
    ----------
    sim_time : float
        Simulated time run so far, s.
    wall_time : float
        Wall-clock time since :meth:`RealtimePacer.start`, pauses excluded, s.
    lag : float
        ``wall_time - dropped - sim_time``: how far the loop trails real time, s
        (``0 <= lag < dt``, up to the clock's rounding).
    realtime_factor : float
        Simulated seconds per wall-clock second over the last ``window`` seconds (1.0 when
        the loop keeps up; below 1 after overruns).
    overruns : int
        Calls that found more than ``max_catchup`` of simulated time owed; the excess
        was dropped (the loop does not try to run faster than real time to make it up).
    dropped : float
        Total simulated time given up by overruns, s.
    """

    sim_time: float
    wall_time: float
    lag: float
    realtime_factor: float
    overruns: int
    dropped: float


class RealtimePacer:
    """How many loop ticks real time asks for: never ahead of the clock, bounded catch-up.

    At each call of :meth:`due` the pacer returns the ticks whose end time has passed on
    the clock, so the simulated time never exceeds the elapsed wall-clock time. After a
    stall (a slow frame, a GC pause, a dragged window) it returns the missed ticks at once,
    up to ``max_catchup`` seconds of them; beyond that it counts an *overrun*, drops the
    excess and carries on from the present (a live operator wants the present, not a
    fast-forward through the past).

    Parameters
    ----------
    dt : float
        The loop's tick, s.
    clock : callable, optional
        Returns the time in seconds (default :func:`time.perf_counter`). Tests pass a fake.
    max_catchup : float
        Most simulated time run in one call, s.
    window : float
        Span of the moving real-time factor, s.
    """

    def __init__(self, dt: float, *, clock: Callable[[], float] = time.perf_counter, max_catchup: float = 0.1,
                 window: float = 1.0):
        if not (dt > 0 and math.isfinite(dt)):
            raise ValueError(f"RealtimePacer: dt must be a positive number of seconds, got {dt}")
        if not max_catchup >= dt:
            raise ValueError(f"RealtimePacer: max_catchup ({max_catchup} s) must be at least one tick ({dt} s)")
        self.dt = float(dt)
        self.clock = clock
        self.max_catchup = float(max_catchup)
        self.max_ticks = max(1, int(math.floor(self.max_catchup / self.dt + 1e-9)))
        self.window = float(window)
        self._t0: float | None = None
        self._paused_at: float | None = None
        self._paused_total = 0.0
        self.ticks = 0
        self.overruns = 0
        self._dropped_ticks = 0
        self._hist: deque[tuple[float, int]] = deque()

    # ------------------------------------------------------------------ control
    @property
    def started(self) -> bool:
        return self._t0 is not None

    @property
    def paused(self) -> bool:
        return self._paused_at is not None

    def _now(self, now):
        return float(self.clock() if now is None else now)

    def start(self, now: float | None = None) -> None:
        """Anchor simulated time zero (of this pacer) to the clock's ``now``."""
        now = self._now(now)
        self._t0 = now
        self._paused_at = None
        self._paused_total = 0.0
        self.ticks = 0
        self.overruns = 0
        self._dropped_ticks = 0
        self._hist = deque([(0.0, 0)])

    def pause(self, now: float | None = None) -> None:
        if self._t0 is None:
            raise RuntimeError("RealtimePacer.pause: call start() first")
        if self._paused_at is None:
            self._paused_at = self._now(now)

    def resume(self, now: float | None = None) -> None:
        if self._paused_at is not None:
            self._paused_total += self._now(now) - self._paused_at
            self._paused_at = None

    def wall_time(self, now: float | None = None) -> float:
        """Wall-clock time since :meth:`start`, pauses excluded, s."""
        if self._t0 is None:
            return 0.0
        now = self._now(now)
        end = self._paused_at if self._paused_at is not None else now
        return max(0.0, end - self._t0 - self._paused_total)

    # ------------------------------------------------------------------ the question
    def due(self, now: float | None = None) -> int:
        """Ticks to run now (they count as run once returned).

        Starts the pacer on the first call if :meth:`start` was not called.
        """
        now = self._now(now)
        if self._t0 is None:
            self.start(now)
            return 0
        if self._paused_at is not None:
            return 0
        wall = self.wall_time(now)
        # a tick is due once its end has passed; _EPS absorbs the clock's rounding (a fake
        # clock 1000.0 + 0.01 + ... is not exact), at most 1e-6 of a tick early
        owed = int(math.floor(wall / self.dt + _EPS)) - self._dropped_ticks - self.ticks
        if owed > self.max_ticks:
            self.overruns += 1
            self._dropped_ticks += owed - self.max_ticks
            owed = self.max_ticks
        n = max(0, owed)
        self.ticks += n
        self._hist.append((wall, self.ticks))
        while len(self._hist) > 2 and self._hist[1][0] <= wall - self.window:
            self._hist.popleft()
        return n

    def stats(self, now: float | None = None) -> PacerStats:
        wall = self.wall_time(now)
        sim = self.ticks * self.dt
        dropped = self._dropped_ticks * self.dt
        if len(self._hist) >= 2 and self._hist[-1][0] > self._hist[0][0]:
            (w0, k0), (w1, k1) = self._hist[0], self._hist[-1]
            rtf = (k1 - k0) * self.dt / (w1 - w0)
        else:
            rtf = float("nan")
        return PacerStats(sim_time=sim, wall_time=wall, lag=wall - dropped - sim, realtime_factor=rtf,
                          overruns=self.overruns, dropped=dropped)


# ======================================================================================
# the session
# ======================================================================================


@dataclass(frozen=True)
class LiveSnapshot:
    """The loop's state at one instant, copied (frames: leader = Omni corrected frame, eq. 5;
    follower = PUMA560 base; m, N, N/m, N s/m).

    ``X_h`` is the operator's intent at the leader; ``intent_follower`` the same point
    mapped to the follower's space (where the gizmo is). ``sel`` per axis: 0 free,
    1 learning, 2 admittance.
    """

    t: float
    ticks: int
    q_f: np.ndarray
    q_l: np.ndarray
    X_f: np.ndarray
    X_l: np.ndarray
    X_m: np.ndarray
    X_h: np.ndarray
    intent_follower: np.ndarray
    F_h: np.ndarray
    F_hf: np.ndarray
    F_e: np.ndarray
    sel: np.ndarray
    K_hat: np.ndarray
    B_hat: np.ndarray
    xe_hat: np.ndarray
    pacer: PacerStats
    load: float
    recording: bool
    recorded_rows: int
    failed: bool


class LiveSession:
    """The closed loop of fig. 5 with an external operator intent, paced to real time.

    Parameters
    ----------
    built : teleadapt.sim.Built
        A scenario packed by :func:`teleadapt.sim.build`. Its state is advanced in place;
        its operator script is replaced by no actions (the person is the script), and the
        loop is switched to ``external_intent``.
    clock : callable, optional
        Seconds (default :func:`time.perf_counter`); tests pass a fake clock.
    max_catchup : float
        Most simulated time one :meth:`step_realtime` call runs, s (see :class:`RealtimePacer`).
    record_every : int, optional
        Record every n-th tick (default: the scenario's ``record_every``).
    max_record_s : float
        Recording stops by itself after this much simulated time, s (memory: about
        1.2 MB per simulated second at ``record_every = 1``).
    """

    def __init__(self, built, *, clock: Callable[[], float] = time.perf_counter, max_catchup: float = 0.1,
                 record_every: int | None = None, max_record_s: float = 600.0):
        sc = built.scenario
        P = built.params
        # the person replaces the scripted operator: no actions, intent from outside
        op = P.op
        op_live = operator_params(kh=op.kh, bh=op.bh, actions=(), x0=op.x0, gain=op.gain, vmax=op.vmax,
                                  approach_speed=op.approach_speed, touch_force=op.touch_force)
        self.params = P._replace(op=op_live, external_intent=True)
        self.state = built.state
        self.state.op[:] = operator_state(op_live)
        self.built = built
        self.mapping = built.mapping
        self.dt = float(P.dt)
        self.kh = np.asarray(op.kh, float)
        self.clock = clock
        self.pacer = RealtimePacer(self.dt, clock=clock, max_catchup=max_catchup)
        self.record_every = int(record_every if record_every is not None else sc.record_every)
        if self.record_every < 1:
            raise ValueError(f"record_every must be >= 1, got {self.record_every}")
        self.max_record_s = float(max_record_s)
        self._scenario_dict = sc.to_dict()
        self._scenario_dict["operator"]["actions"] = []
        self._lock = threading.RLock()
        self._no_rec = np.zeros((0, N_REC))
        self._rec = self._no_rec
        self._rec_pos = 0
        self._recording = False
        self._rec_t0_tick = 0
        self._compute: deque[tuple[float, float]] = deque()  # (wall, compute seconds) per step
        self.compute_s = 0.0
        self.ext_xh0 = self.state.ext_xh.copy()
        self.runner = None  # a RealtimeRunner while start_realtime runs
        self._seg_recording = False
        self._seg_done = threading.Event()

    # ------------------------------------------------------------------ real time (one tick per period)
    def start_realtime(self, device=None, **kw):
        """Tick on a real-time thread, one tick per period (:class:`teleadapt.devices.runner.RealtimeRunner`).

        ``device``: default a :class:`~teleadapt.devices.browser.BrowserDevice` fed by
        :meth:`set_intent_follower_frame`; a leader device (``openhaptics``) makes the device
        the Omni. The page reads :meth:`snapshot` (published by the thread, never blocking a
        tick); recording goes on in segments of the record array.
        """
        from teleadapt.devices.browser import BrowserDevice
        from teleadapt.devices.runner import RealtimeRunner, prepare_device_params

        if self.runner is not None and self.runner.running:
            raise RuntimeError("the real-time loop already runs")
        if device is None:
            device = BrowserDevice(intent=self.state.ext_xh.copy())
        P = prepare_device_params(self.params, device)
        self.runner = RealtimeRunner(P, self.state, device, rec=self._no_rec, rec_every=self.record_every,
                                     built=self.built, segment=self._segment, **kw)
        self.pacer.start()
        self.runner.start()
        return self.runner

    def stop_realtime(self, timeout: float = 2.0) -> None:
        r = self.runner
        if r is not None:
            r.stop()
            r.join(timeout)

    _SEGMENT_S = 10.0  # s of ticks per record array segment

    def _segment(self, pos):
        """Between compiled runs of the real-time loop: ``(record array, row, tick budget)`` for
        the next segment (``pos``: the row the segment that just ended reached)."""
        with self._lock:
            if self._seg_recording:
                self._rec_pos = pos
            self._seg_recording = False
            self._seg_done.set()
            if self._recording:
                left = int(round(self.max_record_s / self.dt)) - (int(self.state.tick[0]) - self._rec_t0_tick)
                if left <= 0:
                    self._recording = False
                else:
                    n = min(int(round(self._SEGMENT_S / self.dt)), left)
                    self._ensure_capacity(n)
                    self._seg_recording = True
                    self._seg_done.clear()
                    return self._rec, self._rec_pos, n
            return self._no_rec, 0, None

    def _end_segment_and_wait(self, timeout: float = 0.5) -> None:
        r = self.runner
        if r is not None and r.running:
            self._seg_done.clear()
            r.end_segment()
            self._seg_done.wait(timeout)

    # ------------------------------------------------------------------ intent
    @property
    def failed(self) -> bool:
        """True once a state turned non-finite (the loop stops advancing)."""
        return bool(self.state.flags[0])

    def set_intent_leader_frame(self, x) -> None:
        """The operator's intent ``X_h`` at the Omni (corrected frame, eq. 5), m."""
        x = np.asarray(x, float).reshape(3)
        if not np.all(np.isfinite(x)):
            raise ValueError(f"intent must be finite, got {x}")
        dev = self._intent_device()
        if dev is not None:
            dev.set_intent(x)
            return
        with self._lock:
            self.state.ext_xh[:] = x

    def _intent_device(self):
        r = self.runner
        return r.device if r is not None and hasattr(r.device, "set_intent") else None

    def set_intent_follower_frame(self, p) -> None:
        """The operator's intent given where the follower should go (PUMA560 base), m."""
        self.set_intent_leader_frame(self.mapping.inverse(np.asarray(p, float).reshape(3)))

    def intent_follower_frame(self) -> np.ndarray:
        dev = self._intent_device()
        return self.mapping.forward(dev.intent() if dev is not None else self.state.ext_xh.copy())

    def normal_shift(self, axis: int, normal: int, force: float) -> np.ndarray:
        """Follower-frame shift of the intent that adds ``force`` N along an object's normal.

        At rest eq. 1 gives ``F_h = K_h (X_h - X_l)``; moving the intent by ``F / k_n`` along
        the leader-frame normal (``k_n`` the arm stiffness along it) asks for ``F`` more.
        """
        nf = np.zeros(3)
        nf[int(axis)] = float(normal)
        nl = self.mapping.inverse_rate(nf)
        nl = nl / np.linalg.norm(nl)
        kn = float(np.sum(nl * nl * self.kh))
        if kn <= 0:
            raise ValueError("the operator's arm has no stiffness along this normal (kh = 0)")
        return self.mapping.forward_rate(nl * (force / kn))

    def push(self, axis: int, normal: int, force: float) -> np.ndarray:
        """Shift the intent to push ``force`` N more along an object's inward normal; returns
        the new intent in the follower frame."""
        with self._lock:
            p = self.intent_follower_frame() + self.normal_shift(axis, normal, force)
            self.set_intent_follower_frame(p)
            return p

    # ------------------------------------------------------------------ running
    def _ensure_capacity(self, n_ticks: int) -> None:
        need = self._rec_pos + n_ticks // self.record_every + 2
        if need > self._rec.shape[0]:
            new = np.full((max(need, 2 * self._rec.shape[0], 4096), N_REC), np.nan)
            new[: self._rec_pos] = self._rec[: self._rec_pos]
            self._rec = new

    def step(self, n_ticks: int) -> int:
        """Run ``n_ticks`` ticks now, whatever the clock says (records if recording); returns
        the ticks run (0 once the loop has failed)."""
        n_ticks = int(n_ticks)
        if n_ticks <= 0 or self.failed:
            return 0
        with self._lock:
            if self._recording:
                left = int(round(self.max_record_s / self.dt)) - (int(self.state.tick[0]) - self._rec_t0_tick)
                if left <= 0:
                    self._recording = False
            rec = self._no_rec
            if self._recording:
                self._ensure_capacity(n_ticks)
                rec = self._rec
            c0 = time.perf_counter()
            pos = advance(self.params, self.state, rec, n_ticks, self.record_every, self._rec_pos)
            c1 = time.perf_counter()
            if self._recording:
                self._rec_pos = pos
        self.compute_s += c1 - c0
        self._compute.append((c1, c1 - c0))
        while self._compute and self._compute[0][0] < c1 - 1.0:
            self._compute.popleft()
        return n_ticks

    def compile(self) -> float:
        """Compile the loop (or load numba's cached kernel) without running a tick; returns the
        seconds it took. Call it before :meth:`start`, so compilation is not an overrun."""
        from teleadapt.devices import _rt
        from teleadapt.devices.runner import warm_up

        t0 = time.perf_counter()
        with self._lock:
            advance(self.params, self.state, self._no_rec, 0, self.record_every, 0)
            # and the real-time thread's compiled loop (start_realtime)
            warm_up(self.params, self.state, self._no_rec, self.record_every,
                    _rt.est_params(self.params.leader.nominal, self.dt, on=False), _rt.est_state(), np.zeros((0, 3)))
        return time.perf_counter() - t0

    def start(self, now: float | None = None) -> None:
        """Anchor the session's simulated time to the clock (called by the first step if not)."""
        self.pacer.start(now)

    def step_realtime(self, now: float | None = None) -> int:
        """Run the ticks real time asks for (see :class:`RealtimePacer`); returns how many."""
        return self.step(self.pacer.due(now))

    def pause(self, now: float | None = None) -> None:
        if self.runner is not None:
            self.runner.pause()
        if not self.pacer.started:
            self.pacer.start(now)
        self.pacer.pause(now)

    def resume(self, now: float | None = None) -> None:
        if self.runner is not None:
            self.runner.resume()
        self.pacer.resume(now)

    def run_for(self, seconds: float, *, period: float = 0.01, sleep: Callable[[float], None] = time.sleep,
                on_step: Callable[["LiveSession"], None] | None = None) -> None:
        """Run paced to the clock for ``seconds`` of wall-clock time (a blocking helper)."""
        if not self.pacer.started:
            self.start()
        end = self.clock() + seconds
        while self.clock() < end and not self.failed:
            self.step_realtime()
            if on_step is not None:
                on_step(self)
            sleep(period)

    @property
    def load(self) -> float:
        """Share of wall-clock time spent in the compiled loop over the last second (0..1)."""
        hist = tuple(self._compute)  # one copy, atomic under the GIL: the loop's thread appends to it
        if len(hist) < 2:
            return float("nan")
        span = hist[-1][0] - hist[0][0] + hist[0][1]
        return sum(c for _, c in hist) / span if span > 0 else float("nan")

    # ------------------------------------------------------------------ recording
    @property
    def recording(self) -> bool:
        return self._recording

    def start_recording(self) -> None:
        """Start (or restart) recording; previous rows are discarded."""
        with self._lock:
            self._rec = self._no_rec
            self._rec_pos = 0
            self._rec_t0_tick = int(self.state.tick[0])
            self._recording = True
        self._end_segment_and_wait()

    def stop_recording(self) -> None:
        with self._lock:
            self._recording = False
        self._end_segment_and_wait()

    def to_trace(self) -> Trace:
        """The recorded rows as a :class:`Trace` with the channels of ``sim.run_built``.

        The scenario recorded is the session's (operator actions empty: the intent came
        from outside, it is the ``X_h`` channel).
        """
        with self._lock:
            rec = self._rec[: self._rec_pos].copy()
        if rec.shape[0] == 0:
            raise ValueError("nothing recorded: call start_recording() before running")
        st = self.pacer.stats()
        meta = {
            "ticks": int(rec.shape[0] * self.record_every),
            "live": True,
            "intent": "external (person via teleadapt live)",
            "loop_wall_s": self.compute_s,
            "ticks_per_s": float(self.state.tick[0]) / self.compute_s if self.compute_s > 0 else float("nan"),
            "stopped_nonfinite": self.failed,
            "teleadapt": __version__,
            "dt": self.dt,
            "record_every": self.record_every,
            "realtime_overruns": st.overruns,
            "realtime_dropped_s": st.dropped,
        }
        return records_to_trace(rec, scenario=self._scenario_dict, meta=meta)

    def save(self, path) -> Path:
        """Write :meth:`to_trace` to ``path`` (``.npz``)."""
        return self.to_trace().save(path)

    # ------------------------------------------------------------------ reading
    def _rt_stats(self) -> PacerStats:
        r = self.runner
        t = r.times
        wall = (time.perf_counter() if r.running else r.t_end) - r.t_start if math.isfinite(r.t_start) else 0.0
        sim = r.ticks * self.dt
        return PacerStats(sim_time=sim, wall_time=wall, lag=wall - t.skipped * self.dt - sim,
                          realtime_factor=float("nan") if wall <= 0 else sim / wall, overruns=t.late_count,
                          dropped=t.skipped * self.dt)

    def snapshot(self) -> LiveSnapshot:
        """A copy of what the page shows (with a real-time thread: its newest published copy)."""
        r = self.runner
        if r is not None and r.snapshot is not None and r.snapshot.tick > 0:
            sn = r.snapshot
            v = sn.v
            X_h = sn.ext_xh
            dev = self._intent_device()
            intent = self.mapping.forward(dev.intent() if dev is not None else X_h)
            t = r.times
            load = t.work_sum / max(1e-9, (time.perf_counter() - r.t_start)) if math.isfinite(r.t_start) else math.nan
            return LiveSnapshot(
                t=sn.tick * self.dt, ticks=sn.tick, q_f=v[V.q_f], q_l=v[V.q_l], X_f=v[V.X_f], X_l=v[V.X_l],
                X_m=v[V.X_m], X_h=X_h, intent_follower=intent, F_h=v[V.F_h], F_hf=v[V.F_hf], F_e=v[V.F_e],
                sel=v[V.sel], K_hat=v[V.K_hat], B_hat=v[V.B_hat], xe_hat=v[V.xe_hat], pacer=self._rt_stats(),
                load=load, recording=self._recording, recorded_rows=self._rec_pos, failed=sn.failed)
        with self._lock:
            v = self.state.v
            g = lambda r: v[r].copy()  # noqa: E731
            X_f, X_l, X_m = g(V.X_f), g(V.X_l), g(V.X_m)
            if self.state.tick[0] == 0:
                # nothing measured yet: the loop measures at the start of a tick
                X_f = self.built.models["follower_nominal"].fkine(v[V.q_f])
                X_l = self.built.models["leader_nominal"].fkine(v[V.q_l])
                X_m = self.mapping.forward(X_l)
            return LiveSnapshot(
                t=float(self.state.tick[0]) * self.dt, ticks=int(self.state.tick[0]), q_f=g(V.q_f), q_l=g(V.q_l),
                X_f=X_f, X_l=X_l, X_m=X_m, X_h=self.state.ext_xh.copy(),
                intent_follower=self.intent_follower_frame(), F_h=g(V.F_h), F_hf=g(V.F_hf), F_e=g(V.F_e),
                sel=g(V.sel), K_hat=g(V.K_hat), B_hat=g(V.B_hat), xe_hat=g(V.xe_hat), pacer=self.pacer.stats(),
                load=self.load, recording=self._recording, recorded_rows=self._rec_pos, failed=self.failed)


# ======================================================================================
# the page
# ======================================================================================


def _fmt(v) -> str:
    return "(" + ", ".join(f"{x:+.3f}" for x in v) + ")"


class LiveApp:
    """``teleadapt live``: the viser page over a :class:`LiveSession`.

    A daemon thread steps the session every ``period`` seconds and redraws at ``fps``;
    the gizmo, buttons and checkboxes act on the session from viser's callback threads
    (the session locks around the loop).

    Parameters
    ----------
    session : LiveSession
    host, port : str, int
    out : path
        Where "Stop & save" writes the recorded trace (``.npz``).
    period : float
        Stepping period, s (10 ms: 10 ticks per step at ``dt = 1 ms``).
    fps : float
        Redraws per second.
    """

    def __init__(self, session: LiveSession, *, host: str = "127.0.0.1", port: int = 8080,
                 out="teleadapt-live.npz", period: float = 0.01, fps: float = 25.0, verbose: bool = True,
                 realtime: bool = True, device=None):
        from teleadapt.viz.scene import (
            C_PATH_F,
            SceneNodes,
            _viser,
            follower_arm,
            leader_arm,
            make_frame,
            object_boxes,
            selection_table,
        )

        viser = _viser()
        self._viser = viser
        self._make_frame = make_frame
        self._selection_table = selection_table
        self.session = session
        self.realtime = bool(realtime)
        self.device = device  # None: the page's gizmo (BrowserDevice); a leader device: a real Omni
        self.out = Path(out)
        self.period = float(period)
        self.fps = float(fps)
        self.follower = follower_arm()
        self.leader = leader_arm()
        self.objects = object_boxes(session.built.scenario.objects)
        from teleadapt.viz._serve import viser_server

        self.server = viser_server(host, port, verbose=verbose)
        self.url = f"http://{host}:{self.server.get_port()}"
        self.server.gui.configure_theme(control_width="medium", dark_mode=False)
        self.last_saved: Path | None = None
        self.message = ""
        self.draws = 0
        self.draw_races = 0  # frames skipped by viser's cross-thread race (_draw_safely)
        s0 = session.snapshot()
        self.nodes = SceneNodes(self.server, self._frame(s0), self.objects)
        self._trail: deque = deque(maxlen=600)
        self._trail_node = None
        self._trail_color = C_PATH_F
        sc = self.server.scene
        self.gizmo = sc.add_transform_controls("/intent", scale=0.25, disable_rotations=True,
                                               position=tuple(s0.intent_follower), depth_test=False)
        sc.add_icosphere("/intent/ball", radius=0.015, color=(30, 160, 70), opacity=0.6)
        sc.add_label("/intent/label", "intent (drag me)", position=(0.0, 0.0, 0.05))

        @self.gizmo.on_update
        def _(ev) -> None:
            self.session.set_intent_follower_frame(np.asarray(ev.target.position, float))

        gui = self.server.gui
        name = session.built.scenario.name
        gui.add_markdown(f"### live: {name}\nDrag the **gizmo** (green ball): it is where you want the PUMA's "
                         "wrist to go. Your arm (eq. 1, K_h, B_h) pulls the simulated Omni toward it; the follower "
                         "follows the mapped Omni (eq. 9) and the admittance takes over in contact. "
                         "<span style='color:#c81eaa'>magenta: F_e</span>, "
                         "<span style='color:#00968c'>teal: F_h</span>, "
                         "<span style='color:#285ae6'>blue ball: mapped Omni X_m</span>.")
        self.status = gui.add_markdown("")
        self.readout = gui.add_markdown("")
        with gui.add_folder("operator"):
            self.obj_choice = gui.add_dropdown("push on", options=tuple(b.name for b in self.objects) or ("(none)",))
            self.btn_push = gui.add_button("push deeper (+0.5 N of hand force)", icon=viser.Icon.ARROW_BIG_RIGHT,
                                           hint="moves the intent 0.5 N / K_h along the object's inward normal")
            self.btn_ease = gui.add_button("ease off (-0.5 N)", icon=viser.Icon.ARROW_BIG_LEFT)
            self.btn_snap = gui.add_button("let go (intent to the follower)", icon=viser.Icon.HAND_STOP)
        with gui.add_folder("session"):
            self.cb_pause = gui.add_checkbox("pause", False)
            self.btn_restart = gui.add_button("restart from the scenario's start", icon=viser.Icon.REFRESH)
            self.cb_record = gui.add_checkbox("record (uncheck to save)", False)
            self.out_text = gui.add_text("save to", str(self.out))
            self.cb_trail = gui.add_checkbox("follower trail", True)

        def _obj():
            names = [b.name for b in self.objects]
            if self.obj_choice.value not in names:
                return None
            return self.objects[names.index(self.obj_choice.value)]

        @self.btn_push.on_click
        def _(_ev) -> None:
            b = _obj()
            if b is not None:
                self.gizmo.position = tuple(self.session.push(b.axis, b.normal, +0.5))

        @self.btn_ease.on_click
        def _(_ev) -> None:
            b = _obj()
            if b is not None:
                self.gizmo.position = tuple(self.session.push(b.axis, b.normal, -0.5))

        @self.btn_snap.on_click
        def _(_ev) -> None:
            self.let_go()

        @self.btn_restart.on_click
        def _(_ev) -> None:
            self.restart()

        @self.cb_pause.on_update
        def _(_ev) -> None:
            if self.cb_pause.value:
                self.session.pause()
            else:
                self.session.resume()

        @self.cb_record.on_update
        def _(_ev) -> None:
            if self.cb_record.value:
                self.session.start_recording()
                self.message = "recording…"
            else:
                self.save_recording(self.out_text.value)

        self._swap = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="teleadapt-live", daemon=True)
        self._thread.start()

    def _frame(self, s: LiveSnapshot):
        return self._make_frame(t=s.t, q_f=s.q_f, q_l=s.q_l, X_m=s.X_m, X_h=s.X_h, F_e=s.F_e, F_h=s.F_h, sel=s.sel,
                                K_hat=s.K_hat, B_hat=s.B_hat, follower=self.follower, leader=self.leader)

    # ------------------------------------------------------------------ actions
    def let_go(self) -> None:
        """Put the intent where the follower is (the hand relaxes: F_h goes to zero at rest)."""
        s = self.session.snapshot()
        self.session.set_intent_follower_frame(s.X_f)
        self.gizmo.position = tuple(s.X_f)

    def restart(self) -> None:
        """A fresh session from the same scenario (a recording in progress is discarded)."""
        from teleadapt.sim import build

        old = self.session
        new = LiveSession(build(old.built.scenario), record_every=old.record_every,
                          max_catchup=old.pacer.max_catchup, max_record_s=old.max_record_s)
        new.compile()
        if self.realtime:
            old.stop_realtime()
            new.start_realtime(self.device)
        else:
            new.start()
        with self._swap:
            self.session = new
        self._trail.clear()
        self.cb_pause.value = False
        if self.cb_record.value:
            new.start_recording()
        self.gizmo.position = tuple(new.intent_follower_frame())
        self.message = "restarted"

    def save_recording(self, path=None) -> Path | None:
        """Save the recording to ``path`` (default ``out``); where that cannot be written, to
        a fallback file in the temporary folder (the message says where). Never loses it."""
        self.session.stop_recording()
        want = Path(path or self.out)
        try:
            p = self.session.save(want)
        except ValueError as e:
            self.message = f"not saved: {e}"
            return None
        except OSError as e:
            import tempfile

            fallback = Path(tempfile.gettempdir()) / f"teleadapt-live-{time.strftime('%Y%m%d-%H%M%S')}-{id(self):x}.npz"
            try:
                p = self.session.save(fallback)
            except OSError as e2:
                self.message = f"not saved: {want}: {e.strerror or e}; fallback {fallback}: {e2.strerror or e2}"
                return None
            self.message = f"could not write {want} ({e.strerror or e}); saved to {p} instead"
            print(f"teleadapt live: {self.message}", flush=True)
            self.last_saved = p
            return p
        self.last_saved = p
        self.message = f"saved {p}"
        return p

    # ------------------------------------------------------------------ loop
    def status_markdown(self, s: LiveSnapshot) -> str:
        st = s.pacer
        rtf = "–" if not math.isfinite(st.realtime_factor) else f"{st.realtime_factor:.3f}"
        load = "–" if not math.isfinite(s.load) else f"{100 * s.load:.1f} %"
        state = "**FAILED (non-finite state)**" if s.failed else ("paused" if self.session.pacer.paused else "running")
        rec = f"recording {s.recorded_rows} rows" if s.recording else "not recording"
        return (f"**{state}**, t = {s.t:.2f} s  \n"
                f"real-time factor {rtf} (loop load {load} of one core)  \n"
                f"overruns {st.overruns}, dropped {st.dropped:.3f} s, lag {1000 * st.lag:.1f} ms  \n"
                f"{rec}. {self.message}")

    def readout_markdown(self, s: LiveSnapshot) -> str:
        return (f"F_h = {_fmt(s.F_h)} N (your hand on the Omni)  \n"
                f"F_e = {_fmt(s.F_e)} N, |F_e| = {np.linalg.norm(s.F_e):.2f} N (follower on the objects)  \n"
                f"X_f = {_fmt(s.X_f)} m  \nintent {_fmt(s.intent_follower)} m\n\n"
                + self._selection_table(s.sel, s.K_hat, s.B_hat, self.objects))

    def draw(self) -> None:
        s = self.session.snapshot()
        fr = self._frame(s)
        self.nodes.show(fr)
        if self.cb_trail.value:
            if not self._trail or np.linalg.norm(self._trail[-1] - s.X_f) > 2e-3:
                self._trail.append(s.X_f.copy())
            if len(self._trail) >= 2 and self.draws % 5 == 0:
                segs = np.stack([np.array(self._trail)[:-1], np.array(self._trail)[1:]], axis=1)
                self._trail_node = self.server.scene.add_line_segments("/paths/trail", segs, self._trail_color,
                                                                       thickness=0.004)
        elif self._trail_node is not None:
            self._trail_node.remove()
            self._trail_node = None
            self._trail.clear()
        self.status.content = self.status_markdown(s)
        self.readout.content = self.readout_markdown(s)
        self.draws += 1

    def _draw_safely(self) -> None:
        """:meth:`draw`, surviving viser's cross-thread race.

        viser (1.1) wakes its asyncio message event from the calling thread as well as through
        ``call_soon_threadsafe``; when the event loop adds a waiter at that moment, ``Event.set``
        raises ``RuntimeError: deque mutated during iteration`` in this thread (seen in CI: it
        killed the page thread). The message is already in viser's buffer when that is raised
        and the next frame redraws everything, so the frame is counted in ``draw_races`` and
        skipped.
        """
        try:
            self.draw()
        except RuntimeError as e:
            if "mutated during iteration" not in str(e):
                raise
            self.draw_races += 1

    def _run(self) -> None:
        if self.realtime:
            return self._run_realtime()
        next_draw = 0.0
        try:
            self.session.start()
            while not self._stop.is_set():
                t0 = time.perf_counter()
                with self._swap:
                    self.session.step_realtime()
                    if t0 >= next_draw:
                        self._draw_safely()
                        next_draw = t0 + 1.0 / self.fps
                if not self.session.recording and self.cb_record.value:
                    # recording stopped by itself (max_record_s): save what it has
                    self.cb_record.value = False
                self._stop.wait(max(0.0, self.period - (time.perf_counter() - t0)))
        except Exception as e:  # pragma: no cover - shown on the page
            self._show_loop_error(e)
            raise

    def _show_loop_error(self, e: Exception) -> None:
        self.message = f"loop stopped: {type(e).__name__}: {e}"
        try:
            self.status.content = self.message
        except Exception:
            pass

    def _run_realtime(self) -> None:
        """The ticks run on the session's real-time thread; this thread only draws snapshots."""
        try:
            self.session.start_realtime(self.device)
            while not self._stop.is_set():
                t0 = time.perf_counter()
                with self._swap:
                    r = self.session.runner
                    if r is not None and not r.running and r.reason and "stopped" not in self.message:
                        self.message = f"loop stopped ({r.reason})"
                    self._draw_safely()
                if not self.session.recording and self.cb_record.value:
                    self.cb_record.value = False
                self._stop.wait(max(0.0, 1.0 / self.fps - (time.perf_counter() - t0)))
        except Exception as e:  # pragma: no cover - shown on the page
            self._show_loop_error(e)
            raise

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.session.stop_realtime()
        self.server.stop()

    def serve_forever(self) -> None:  # pragma: no cover - interactive
        try:
            while self._thread.is_alive():
                time.sleep(0.5)
        except KeyboardInterrupt:
            pass
        finally:
            if self.session.recording:
                p = self.save_recording()
                if p is not None:
                    print(f"saved {p}")
            self.stop()
