"""Shared helpers for the benchmark scripts: timing and atomic result files."""

from __future__ import annotations

import json
import os
import platform
import tempfile
import time
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"


def best_of(fn, repeat: int = 5, clock=None) -> float:
    """Best time of ``fn()`` over ``repeat`` runs, seconds.

    The clock is this thread's CPU time (``time.thread_time``) by default, so that other
    processes on a busy 2-core machine do not inflate the number; on an idle machine it
    equals the wall time of this single-threaded code. Pass ``time.perf_counter`` for wall.
    """
    clock = clock or time.thread_time
    best = float("inf")
    for _ in range(repeat):
        t = clock()
        fn()
        best = min(best, clock() - t)
    return best


def machine() -> dict:
    return {
        "python": platform.python_version(),
        "machine": platform.machine(),
        "processor": platform.processor() or platform.machine(),
        "cpus": os.cpu_count(),
    }


def write_results(name: str, data: dict) -> Path:
    """Write ``results/<name>.json`` atomically (temporary file, then rename)."""
    RESULTS.mkdir(parents=True, exist_ok=True)
    path = RESULTS / f"{name}.json"
    payload = {"benchmark": name, "date": time.strftime("%Y-%m-%d %H:%M:%S"), "machine": machine(), **data}
    fd, tmp = tempfile.mkstemp(dir=RESULTS, prefix=f".{name}.", suffix=".json")
    with os.fdopen(fd, "w") as f:
        json.dump(payload, f, indent=2)
    os.replace(tmp, path)
    return path
