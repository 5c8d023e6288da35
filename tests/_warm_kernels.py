"""Compile (or load) the loop's kernels once, for the whole test session.

Started in the background by ``tests/conftest.py`` at the start of a session, holding the
lock whose file descriptor it inherits until it exits; tests that need the compiled loop
wait for it (a shared lock on the same file), tests that do not run beside it. Without it,
each pytest-xdist worker and each child process that starts before the cache is written
compiles the same 3-5 minute kernels again.
"""

import sys

from teleadapt.devices.runner import run_headless
from teleadapt.scenario import load_scenario
from teleadapt.sim import simulate

sc = load_scenario("paper-ideal-object1").override({"duration": 0.02})
simulate(sc)  # the batch loop (loop.advance)
run_headless(sc, "scripted", duration=0.005, period=1e-4, priority=False)  # the real-time loop (_rt.rt_run)
print("kernels ready", file=sys.stderr)
