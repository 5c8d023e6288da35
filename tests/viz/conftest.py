"""Fixtures of the 3-D scene and live-session tests: a short run, a fake clock, a free port."""

from __future__ import annotations

import socket

import pytest

from teleadapt.scenario import load_scenario


class FakeClock:
    """A clock the test moves by hand (seconds)."""

    def __init__(self, t: float = 1000.0):
        self.t = float(t)

    def __call__(self) -> float:
        return self.t

    def advance(self, dt: float) -> float:
        self.t += dt
        return self.t


@pytest.fixture(scope="session")
def clock_factory():
    """The :class:`FakeClock` class (session scope: usable inside hypothesis tests)."""
    return FakeClock


@pytest.fixture
def clock():
    return FakeClock()


@pytest.fixture(scope="session")
def scenario():
    return load_scenario("paper-ideal-object1")


@pytest.fixture(scope="session")
def short_trace(scenario):
    """0.6 s of the paper's object-1 case, every tick recorded (compiles the loop once)."""
    from teleadapt.sim import simulate

    return simulate(scenario.override({"duration": 0.6, "record_every": 1}))


@pytest.fixture
def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
