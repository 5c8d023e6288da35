"""The real-time loop: one tick per period against absolute deadlines, on its own thread.

Each period: write the previous tick's output to the device, wait for the next deadline
(sleep until ``spin_s`` before it, then spin on the clock), read the device into the loop's
state, run one tick of the batch kernel (compiled, without the GIL:
:func:`teleadapt.devices._rt.rt_run`). Deadlines are absolute (``t0 + k period``); a tick
that starts more than one period after its deadline counts as *late*, and the schedule is
taken up again from the present (the skipped periods are counted). Every tick's lateness
and work time is recorded (:class:`TickTimes`).

The thread raises its scheduling priority where the OS allows (``SCHED_FIFO``, else
``nice``), never failing where it may not; the GIL switch interval is shortened while it
runs, the garbage collector paused.

>>> from teleadapt.devices.runner import run_headless
>>> res = run_headless(load_scenario("paper-ideal-object1"), "scripted", duration=2.0, out="live-out")
"""

from __future__ import annotations

import gc
import itertools
import math
import os
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import warnings

import numpy as np
from numba.core.errors import NumbaWarning

# the objmode block between ticks is intended (compile-time note of numba)
warnings.filterwarnings("ignore", message="Code running in object mode", category=NumbaWarning)

from teleadapt.devices import _rt  # noqa: E402
from teleadapt.devices.base import Device, DeviceError, open_device  # noqa: E402
from teleadapt.loop import N_REC, V  # noqa: E402

__all__ = ["RealtimeRunner", "TickTimes", "Snapshot", "raise_priority", "priority_state", "restore_priority",
           "timing_summary", "run_headless",
           "LiveResult", "write_timing_figure", "prepare_device_params"]

_SLOTS = itertools.count(1)


def priority_state():
    """The calling thread's scheduling policy, its priority and its nice value (``None`` for what
    the OS does not tell), for :func:`restore_priority`."""
    pol = prio = None
    if hasattr(os, "sched_getscheduler"):
        try:
            pol, prio = os.sched_getscheduler(0), os.sched_getparam(0).sched_priority
        except OSError:
            pass
    try:
        niceness = os.nice(0)
    except OSError:
        niceness = None
    return pol, prio, niceness


def restore_priority(state) -> None:
    """Put the calling thread back to a :func:`priority_state`. A blocking :meth:`RealtimeRunner.run`
    must not leave its caller at real-time priority: processes started from that thread inherit it,
    and a browser that spins at ``SCHED_FIFO`` on both cores of a 2-core machine starves everything
    else (a CI run hung 15 min on the live page's test after a stand-in test ran a runner on the
    same pytest worker's main thread)."""
    pol, prio, niceness = state
    if pol is not None:
        try:
            if (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority) != (pol, prio):
                os.sched_setscheduler(0, pol, os.sched_param(prio))
        except OSError:
            pass
    if niceness is not None:
        try:
            d = niceness - os.nice(0)
            if d:
                os.nice(d)
        except OSError:
            pass


def pin_to_one_cpu():
    """Pin the calling thread to the last CPU it may run on; returns ``(cpu, previous set)``, or
    ``(None, None)`` where it cannot (one CPU, no ``sched_setaffinity``, refused). The idea: a
    thread that sleeps most of each period may wake on the other core, away from its caches.
    Measured on this 2-core machine it gained nothing (docs/live.md), so the runner leaves it off."""
    if not hasattr(os, "sched_setaffinity"):
        return None, None
    try:
        allowed = os.sched_getaffinity(0)
        if len(allowed) < 2:
            return None, None
        cpu = max(allowed)
        os.sched_setaffinity(0, {cpu})
        return cpu, allowed
    except OSError:
        return None, None


def raise_priority(fifo_priority: int = 50, nice: int = -10) -> str:
    """Raise the calling thread's scheduling priority as far as allowed; says what it got."""
    if hasattr(os, "sched_setscheduler") and hasattr(os, "SCHED_FIFO"):
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(fifo_priority))
            return f"SCHED_FIFO {fifo_priority}"
        except (PermissionError, OSError):
            pass
    try:
        os.nice(nice)
        return f"nice {nice}"
    except (PermissionError, OSError):
        return "default (raising the priority was not permitted)"


class TickTimes:
    """Lateness and work time of every tick (a ring of the last ``capacity``; totals of all)."""

    def __init__(self, capacity: int):
        self.capacity = max(1, int(capacity))
        self.late = np.zeros(self.capacity)  # s, start - deadline
        self.work = np.zeros(self.capacity)  # s, start -> output written
        self.n = 0
        self.late_count = 0
        self.worst_late = 0.0
        self.work_sum = 0.0
        self.skipped = 0

    def arrays(self):
        m = min(self.n, self.capacity)
        if self.n <= self.capacity:
            return self.late[:m].copy(), self.work[:m].copy()
        i = self.n % self.capacity
        return np.roll(self.late, -i), np.roll(self.work, -i)


def timing_summary(times: TickTimes, period: float, *, bins: int = 60) -> dict:
    """The numbers of ``timing.json`` (see docs/live.md)."""
    late, work = times.arrays()
    n = times.n
    out = {
        "period_s": period,
        "ticks": int(n),
        "late_ticks": int(times.late_count),
        "late_fraction": times.late_count / n if n else float("nan"),
        "worst_late_ms": 1e3 * times.worst_late,
        "skipped_periods": int(times.skipped),
        "mean_tick_us": 1e6 * times.work_sum / n if n else float("nan"),
    }
    if late.size:
        out.update({
            "p50_tick_us": 1e6 * float(np.percentile(work, 50)),
            "p99_tick_us": 1e6 * float(np.percentile(work, 99)),
            "p999_tick_us": 1e6 * float(np.percentile(work, 99.9)),
            "max_tick_us": 1e6 * float(work.max()),
            "mean_late_us": 1e6 * float(late.mean()),
            "p99_late_us": 1e6 * float(np.percentile(late, 99)),
            "p999_late_us": 1e6 * float(np.percentile(late, 99.9)),
        })
        hi = max(float(late.max()), 2 * period)
        edges = np.concatenate([np.linspace(0.0, 2 * period, bins + 1), [hi + 1e-12]])
        counts, _ = np.histogram(np.clip(late, 0.0, None), bins=edges)
        out["histogram"] = {"late_edges_ms": (1e3 * edges).tolist(), "counts": counts.astype(int).tolist(),
                            "note": "lateness of each tick's start after its deadline; last bin: beyond 2 periods"}
        wedges = np.linspace(0.0, max(float(work.max()), 1e-6), bins + 1)
        wc, _ = np.histogram(work, bins=wedges)
        out["work_histogram"] = {"tick_edges_us": (1e6 * wedges).tolist(), "counts": wc.astype(int).tolist()}
        out["recorded_ticks"] = int(late.size)
    return out


@dataclass(frozen=True)
class Snapshot:
    """A copy of the loop's bus at one tick, published by the real-time thread."""

    tick: int
    wall: float
    v: np.ndarray
    sc: np.ndarray
    ext_xh: np.ndarray
    failed: bool


def prepare_device_params(P, device: Device):
    """Loop parameters for a device: an intent device sets ``external_intent``; a leader device
    makes the Omni external (no integration) and ``F_h`` the estimate (``external_force``)."""
    if device.kind == "intent":
        return P._replace(external_intent=True)
    if device.kind == "leader":
        return P._replace(leader=P.leader._replace(external=True), external_force=True)
    raise ValueError(f"device {device.name!r}: kind must be 'intent' or 'leader', got {device.kind!r}")


class _NoTicks:
    def between(self, rec_pos, phase):
        return 0


def warm_up(P, S, rec, rec_every, ep, es, log, shadow=None) -> float:
    """Compile or load the compiled loop without running a tick; returns the seconds it took."""
    t0 = time.perf_counter()
    slot = next(_SLOTS)
    _rt.DRIVERS[slot] = _NoTicks()
    try:
        _rt.rt_run(P, S, rec[:0], rec_every, 0, slot, ep, es, log[:0],
                   shadow if shadow is not None else _rt.make_shadow(S))
    finally:
        _rt.DRIVERS.pop(slot, None)
    return time.perf_counter() - t0


class RealtimeRunner:
    """Runs the loop of ``built`` with ``device`` at one tick per ``period``.

    Parameters
    ----------
    params, state : LoopParams, LoopState
        As prepared for the device (:func:`prepare_device_params`); the state is advanced in place.
    device : Device
    period : float
        s, default the scenario's ``dt``.
    n_ticks : int, optional
        Stop after this many ticks (``None``: until :meth:`stop`).
    rec, rec_every : record array and its stride (``None``: no recording)
    estimator : (EstParams, EstState), optional
        The leader measurement and hand-force estimate (leader devices need it).
    snapshot_hz : float
        Snapshots published per second for the page.
    spin_s : float
        How long before a deadline the thread stops sleeping and spins, s.
    warm_tick : bool
        On waking (``spin_s`` before the deadline) run the tick once on a copy of the state
        (:class:`teleadapt.devices._rt.Shadow`), so that the real tick finds its code and data
        in the caches; the state itself is not touched (docs/live.md, measured).
    priority : bool
        Try to raise the thread's scheduling priority.
    pin_cpu : bool
        Keep the thread on one CPU while it runs (:func:`pin_to_one_cpu`; its own set back after).
        Off by default: on this 2-core machine it gained nothing (benchmarks/results/live_pin.json).
    timing_capacity : int
        Ticks whose times are kept (totals cover all).
    segment : callable, optional
        ``segment(pos) -> (rec, pos, tick_budget)`` called before each compiled run (recording on
        the page); ``pos`` is the row the previous run reached, ``tick_budget`` ``None`` for no limit.
    """

    def __init__(self, params, state, device: Device, *, period: float | None = None, n_ticks: int | None = None,
                 rec=None, rec_every: int = 1, built=None, estimator=None, snapshot_hz: float = 30.0,
                 spin_s: float = 3e-4, priority: bool = True, timing_capacity: int = 600_000, fh_log=None,
                 segment=None, warm_tick: bool = True, pin_cpu: bool = False):
        self.P = params
        self.S = state
        self.device = device
        self.period = float(period if period is not None else params.dt)
        if not (self.period > 0 and math.isfinite(self.period)):
            raise ValueError(f"period must be a positive number of seconds, got {period}")
        self.n_ticks = None if n_ticks is None else int(n_ticks)
        self.rec = rec if rec is not None else np.zeros((0, N_REC))
        self.rec_every = int(rec_every)
        self.rec_pos = 0
        self.built = built
        if estimator is None:
            estimator = (_rt.est_params(params.leader.nominal, params.dt, on=device.kind == "leader",
                                        derive_qd=True, write_meas=True), _rt.est_state())
        self.ep, self.es = estimator
        if device.kind == "leader" and not self.ep.on:
            raise ValueError("a leader device needs the force estimate (estimator on)")
        self.fh_log = fh_log if fh_log is not None else np.zeros((0, 3))
        self.snapshot_every = max(1, int(round(1.0 / (snapshot_hz * self.period))))
        self.spin_s = float(spin_s)
        self.warm_tick = bool(warm_tick)
        self.shadow = _rt.make_shadow(state)
        self.warm_ticks = 0
        self.priority = bool(priority)
        self.priority_got = "not raised"
        self.pin_cpu = bool(pin_cpu)
        self.cpu_got = None
        self.times = TickTimes(timing_capacity if self.n_ticks is None else min(timing_capacity, self.n_ticks))
        self.segment = segment
        self.snapshot: Snapshot | None = None
        self.reason: str | None = None
        self.error: BaseException | None = None
        self._stop = threading.Event()
        self._end_segment = False
        self._seg_left = None
        self._paused = threading.Event()
        self._thread: threading.Thread | None = None
        self._slot = next(_SLOTS)
        self._k = 0  # ticks run by this runner
        self._deadline = 0.0
        self._t_wake = 0.0
        self._tau = state.leader.tau
        self._J = state.leader.J
        self.t_start = float("nan")
        self.t_end = float("nan")
        self.last_sample_t = float("nan")

    # ------------------------------------------------------------------ control
    def start(self) -> "RealtimeRunner":
        """Run on a new thread (returns at once)."""
        self._thread = threading.Thread(target=self.run, name="teleadapt-rt", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._paused.clear()

    def join(self, timeout: float | None = None) -> None:
        if self._thread is not None:
            self._thread.join(timeout)

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def pause(self) -> None:
        self._paused.set()

    def resume(self) -> None:
        self._paused.clear()

    @property
    def paused(self) -> bool:
        return self._paused.is_set()

    def end_segment(self) -> None:
        """Return to Python after the next tick (a new record array, see ``segment``)."""
        self._end_segment = True

    @property
    def ticks(self) -> int:
        return self._k

    # ------------------------------------------------------------------ the thread
    def run(self) -> None:
        """Blocking: open the device, tick until done, leave the device at zero force."""
        old_switch = sys.getswitchinterval()
        gc_was = gc.isenabled()
        _rt.DRIVERS[self._slot] = self
        caller = priority_state()
        cpus0 = None
        try:
            if self.priority:
                self.priority_got = raise_priority()
            if self.pin_cpu:
                self.cpu_got, cpus0 = pin_to_one_cpu()
            warm_up(self.P, self.S, self.rec, self.rec_every, self.ep, self.es, self.fh_log, self.shadow)
            self.device.set_period(self.period)
            self.device.open(self.P, self.S, self.built)
            sys.setswitchinterval(1e-4)  # another thread holding the GIL gives it back within 0.1 ms
            gc.disable()
            self._publish()
            self.t_start = time.perf_counter()
            self._deadline = self.t_start + self.period
            while True:
                self._seg_left = None
                if self.segment is not None:
                    self.rec, self.rec_pos, self._seg_left = self.segment(self.rec_pos)
                self._end_segment = False
                self.rec_pos = _rt.rt_run(self.P, self.S, self.rec, self.rec_every, self.rec_pos, self._slot,
                                          self.ep, self.es, self.fh_log, self.shadow)
                if self.reason is not None or self.S.flags[0]:
                    break
            if self.S.flags[0] and self.reason is None:
                self.reason = "diverged"
                self._finish_tick(time.perf_counter())
            if self.segment is not None:
                self.segment(self.rec_pos)  # hand back the rows of the last segment
        except BaseException as e:  # noqa: BLE001 - any failure must leave zero force
            self.error = e
            self.reason = self.reason or f"error: {type(e).__name__}: {e}"
        finally:
            self.t_end = time.perf_counter()
            try:
                self.device.safe_stop()
            finally:
                try:
                    self.device.close()
                except Exception:
                    pass
                sys.setswitchinterval(old_switch)
                if gc_was:
                    gc.enable()
                _rt.DRIVERS.pop(self._slot, None)
                restore_priority(caller)  # the calling thread back to its own priority
                if cpus0 is not None:
                    try:
                        os.sched_setaffinity(0, cpus0)
                    except OSError:
                        pass
                self._publish()

    def _finish_tick(self, now: float) -> None:
        """Bookkeeping and output of the tick that just ran."""
        t = self.times
        i = (self._k - 1) % t.capacity
        w = now - self._t_wake
        t.work[i] = w
        t.work_sum += w
        if self.device.kind == "leader":
            tau = self._tau
            try:
                force = np.linalg.solve(self._J.T, tau)
            except np.linalg.LinAlgError:
                force = np.zeros(3)
            self.device.write(tau, force)
        else:
            self.device.write(self._tau, self.S.v[V.F_h])
        if self._k % self.snapshot_every == 0:
            self._publish()

    def _publish(self) -> None:
        S = self.S
        self.snapshot = Snapshot(tick=int(S.tick[0]), wall=time.perf_counter(), v=S.v.copy(), sc=S.sc.copy(),
                                 ext_xh=S.ext_xh.copy(), failed=bool(S.flags[0]))

    def between(self, rec_pos: int, phase: int = 0) -> int:
        """Called from the compiled loop before every tick: 1 to run it, 0 to return; 2 (phase 0,
        ``warm_tick``) to run the warming tick first and call again with phase 1."""
        if phase == 1:
            return self._wake_and_read()
        now = time.perf_counter()
        if self._k > 0 and self._t_wake > 0:
            self._finish_tick(now)
            self._t_wake = 0.0
        self.rec_pos = rec_pos
        if self._stop.is_set():
            self.reason = self.reason or "stopped"
            return 0
        if self.n_ticks is not None and self._k >= self.n_ticks:
            self.reason = "done"
            return 0
        if self._end_segment:
            return 0
        if self._seg_left is not None:
            if self._seg_left <= 0:
                return 0
            self._seg_left -= 1
        if self._paused.is_set():
            self.device.safe_stop()
            while self._paused.is_set() and not self._stop.is_set():
                time.sleep(0.005)
            self._deadline = time.perf_counter() + self.period
            if self._stop.is_set():
                self.reason = self.reason or "stopped"
                return 0
        rest = self._deadline - time.perf_counter() - self.spin_s
        if rest > 0:
            time.sleep(rest)
        if self.warm_tick and self._deadline - time.perf_counter() > 0.5 * self.spin_s:
            self.warm_ticks += 1
            return 2  # time for the warming tick (not when behind: it would delay the tick)
        return self._wake_and_read()

    def _wake_and_read(self) -> int:
        d = self._deadline
        while time.perf_counter() < d:
            pass
        wake = time.perf_counter()
        late = wake - d
        t = self.times
        t.late[self._k % t.capacity] = late
        t.n += 1
        if late > t.worst_late:
            t.worst_late = late
        if late > self.period:
            t.late_count += 1
            skip = int(late // self.period)
            t.skipped += skip
            d += skip * self.period
        self._deadline = d + self.period
        self._t_wake = wake
        try:
            s = self.device.read()
        except DeviceError as e:
            self._t_wake = 0.0
            t.n -= 1  # the tick did not run
            self.reason = f"device: {e}"
            self.error = e
            self.device.safe_stop()
            return 0
        self.last_sample_t = s.t
        if self.device.kind == "leader":
            self.S.leader.q[:] = s.joints
            if s.velocity is not None:
                self.S.leader.qd[:] = s.velocity
        elif s.position is not None:
            self.S.ext_xh[:] = s.position
        self._k += 1
        return 1

    def summary(self) -> dict:
        out = timing_summary(self.times, self.period)
        out.update({"priority": self.priority_got, "cpu": self.cpu_got, "stop_reason": self.reason, "device": self.device.info(),
                    "spin_s": self.spin_s, "warm_tick": self.warm_tick,
                    "warm_ticks": self.warm_ticks,
                    "wall_s": (self.t_end if math.isfinite(self.t_end) else time.perf_counter()) - self.t_start})
        return out


# ======================================================================================
# headless: teleadapt live SPEC --device scripted --duration S --out DIR
# ======================================================================================


@dataclass
class LiveResult:
    trace: object
    metrics: dict
    timing: dict
    out: Path | None
    paths: list


def write_timing_figure(timing: dict, path: Path):
    """``timing.png``: histograms of the ticks' lateness and work time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.6), constrained_layout=True)
    h = timing.get("histogram")
    if h:
        e = np.asarray(h["late_edges_ms"])
        c = np.asarray(h["counts"])
        a.bar(e[:-2], np.maximum(c[:-1], 0.5), width=np.diff(e[:-1]), align="edge", color="#285ae6")
        a.bar([e[-2]], [max(c[-1], 0.5)], width=(e[1] - e[0]) * 2, align="edge", color="#c81e1e",
              label=f"> {e[-2]:.1f} ms: {c[-1]}")
        a.axvline(1e3 * timing["period_s"], color="k", lw=0.8, ls="--", label="one period")
        a.set_yscale("log")
        a.set_xlabel("start after deadline (ms)")
        a.set_ylabel("ticks")
        a.legend(fontsize=8)
    a.set_title(f"lateness: {timing['late_ticks']} of {timing['ticks']} ticks late "
                f"(worst {timing['worst_late_ms']:.2f} ms)", fontsize=9)
    w = timing.get("work_histogram")
    if w:
        e = np.asarray(w["tick_edges_us"])
        b.bar(e[:-1], np.maximum(np.asarray(w["counts"]), 0.5), width=np.diff(e), align="edge", color="#00968c")
        b.set_yscale("log")
        b.set_xlabel("tick work: device read + tick + output (us)")
        b.axvline(timing["p999_tick_us"], color="k", lw=0.8, ls="--", label="p99.9")
        b.legend(fontsize=8)
        b.set_title(f"mean {timing['mean_tick_us']:.1f} us, p99.9 {timing['p999_tick_us']:.1f} us", fontsize=9)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def run_headless(sc, device="scripted", *, duration: float | None = None, out=None, period: float | None = None,
                 priority: bool = True, device_options: dict | None = None, progress=None,
                 warm_tick: bool = True, pin_cpu: bool = False) -> LiveResult:
    """Run a scenario live without a page; write ``trace.npz``, ``metrics.json``,
    ``timing.json``, ``timing.png`` and ``scenario.toml`` into ``out`` (staged, swapped in whole).

    ``duration`` defaults to the scenario's; ``period`` to its ``dt`` (a period other than
    ``dt`` runs the loop faster or slower than real time); ``warm_tick``, ``pin_cpu``: see
    :class:`RealtimeRunner`.
    """
    from teleadapt import __version__
    from teleadapt.metrics import compute_metrics
    from teleadapt.sim import build, records_to_trace

    if duration is not None and not (duration > 0 and math.isfinite(duration)):
        raise ValueError(f"duration: must be a positive number of seconds, got {duration}")
    dev = open_device(device, **(device_options or {})) if isinstance(device, str) else device
    b = build(sc)
    n_ticks = int(round((duration if duration is not None else sc.duration) / sc.dt))
    every = sc.record_every
    rec = np.full(((n_ticks + every - 1) // every, N_REC), np.nan)
    P = prepare_device_params(b.params, dev)
    ep = _rt.est_params(P.leader.nominal, P.dt, on=dev.kind == "leader", derive_qd=True, write_meas=True)
    runner = RealtimeRunner(P, b.state, dev, period=period, n_ticks=n_ticks, rec=rec, rec_every=every, built=b,
                            estimator=(ep, _rt.est_state()), priority=priority, warm_tick=warm_tick, pin_cpu=pin_cpu)
    runner.run()  # compiles or loads the kernel before its clock starts
    if runner.error is not None and not isinstance(runner.error, DeviceError):
        raise runner.error
    timing = runner.summary()
    meta = {"ticks": int(b.state.tick[0]), "live": True, "device": dev.name, "stopped_nonfinite": bool(b.state.flags[0]),
            "teleadapt": __version__, "dt": sc.dt, "record_every": every, "stop_reason": runner.reason,
            "late_fraction": timing["late_fraction"], "p999_tick_us": timing.get("p999_tick_us")}
    trace = records_to_trace(rec[:runner.rec_pos], scenario=sc.to_dict(), meta=meta)
    metrics = compute_metrics(trace) if len(trace) > 1 else {}
    paths: list = []
    if out is not None:
        out = Path(out)
        paths = _write_outputs(out, sc, trace, metrics, timing)
    return LiveResult(trace=trace, metrics=metrics, timing=timing, out=out, paths=paths)




def _write_outputs(out: Path, sc, trace, metrics, timing) -> list:
    import shutil
    import tempfile

    from teleadapt.reproduce import _chmod_tree, _swap_into_place
    from teleadapt.trace import atomic_write_text, json_dumps

    out.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{out.name}.new-", dir=out.parent))
    try:
        trace.save(staging / "trace.npz")
        atomic_write_text(staging / "metrics.json", json_dumps(metrics))
        atomic_write_text(staging / "timing.json", json_dumps(timing))
        atomic_write_text(staging / "scenario.toml", sc.to_toml())
        write_timing_figure(timing, staging / "timing.png")
        _chmod_tree(staging)
        _swap_into_place(staging, out)
    finally:
        if staging.exists():
            shutil.rmtree(staging, ignore_errors=True)
    return [out / n for n in ("trace.npz", "metrics.json", "timing.json", "timing.png", "scenario.toml")]
