"""Shared test helper: count numba heap allocations (the tick must not allocate)."""

import pytest


def allocations(fn):
    """NRT heap allocations made while ``fn()`` runs (numba's memory-system counters)."""
    nrt = pytest.importorskip("numba.core.runtime._nrt_python")
    if not hasattr(nrt, "memsys_enable_stats"):
        pytest.skip("this numba has no NRT allocation counters")
    was_on = nrt.memsys_stats_enabled()
    nrt.memsys_enable_stats()
    try:
        before = nrt.memsys_get_stats_alloc()
        fn()
        return nrt.memsys_get_stats_alloc() - before
    finally:
        if not was_on:
            nrt.memsys_disable_stats()
