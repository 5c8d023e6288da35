"""Traces (issue 4): save/load round trip, atomic writes, ``window()``, ``to_dataframe()``."""

import json
import os

import numpy as np
import pytest

import teleadapt.trace as trace_mod
from teleadapt.loop import CHANNELS
from teleadapt.scenario import load_scenario
from teleadapt.sim import simulate
from teleadapt.trace import Trace, atomic_write_bytes, atomic_write_text, load_trace


@pytest.fixture(scope="module")
def run() -> Trace:
    """A short real run (2 s of object 1's preset): every channel, NaN-holding ones included."""
    return simulate(load_scenario("paper-ideal-object1").override({"duration": 2.0}))


def _synthetic(n: int = 50) -> Trace:
    t = np.arange(n) * 0.01
    sig = {"t": t, "a": np.sin(t), "v": np.column_stack([t, -t, np.full(n, np.nan)])}
    return Trace(sig, {"t": "s", "a": "m", "v": "N"}, {"t": "time", "a": "x", "v": "y"},
                 {"name": "synthetic", "nested": {"k": [1, 2]}}, {"ticks": n, "flag": False})


def _same_trace(a: Trace, b: Trace) -> None:
    assert list(a.signals) == list(b.signals)
    for k in a.signals:
        assert a[k].dtype == b[k].dtype and a[k].shape == b[k].shape, k
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)  # NaN == NaN here
    assert a.units == b.units
    assert a.descriptions == b.descriptions
    assert a.scenario == b.scenario
    assert a.meta == b.meta


def _listing(folder) -> list[str]:
    return sorted(os.listdir(folder))


# ------------------------------------------------------------------------------ contents


def test_a_run_records_every_channel_with_its_unit(run):
    names = [c[0] for c in CHANNELS]
    assert run.names()[0] == "t"
    assert set(run.names()) == set(names)
    n = len(run)
    assert n == 2000 == run.meta["ticks"]
    for name, width, unit, desc in CHANNELS:
        assert run.units[name] == unit and run.descriptions[name] == desc
        assert run[name].dtype == np.float64
        assert run[name].shape == ((n,) if width == 1 else (n, width)), name
    np.testing.assert_allclose(np.diff(run.t), 1e-3, rtol=0, atol=1e-12)
    assert run.scenario == load_scenario("paper-ideal-object1").override({"duration": 2.0}).to_dict()


def test_getitem_and_contains():
    tr = _synthetic()
    assert "a" in tr and "b" not in tr
    with pytest.raises(KeyError, match="available: t, a, v"):
        tr["b"]


# ------------------------------------------------------------------------------ save / load


def test_save_load_round_trip_of_a_run(run, tmp_path):
    p = run.save(tmp_path / "trace.npz")
    assert p == tmp_path / "trace.npz"
    _same_trace(run, load_trace(p))


def test_save_load_round_trip_synthetic(tmp_path):
    tr = _synthetic()
    _same_trace(tr, load_trace(tr.save(tmp_path / "x.npz")))


def test_save_appends_the_suffix(tmp_path):
    p = _synthetic().save(tmp_path / "noext")
    assert p.name == "noext.npz" and p.is_file()


def test_save_creates_the_folder(tmp_path):
    p = _synthetic().save(tmp_path / "a" / "b" / "t.npz")
    assert p.is_file()


def test_save_overwrites_atomically(tmp_path):
    p = tmp_path / "t.npz"
    _synthetic(10).save(p)
    _synthetic(20).save(p)
    assert len(load_trace(p)) == 20
    assert _listing(tmp_path) == ["t.npz"]


def test_failed_save_leaves_the_old_file_and_no_temporary(tmp_path, monkeypatch):
    p = tmp_path / "t.npz"
    _synthetic(10).save(p)
    before = p.read_bytes()

    def broken(f, **arrays):
        f.write(b"PK\x03\x04 partial")  # something reached the temporary file
        raise OSError("disk full")

    monkeypatch.setattr(trace_mod.np, "savez_compressed", broken)
    with pytest.raises(OSError, match="disk full"):
        _synthetic(20).save(p)
    assert p.read_bytes() == before
    assert _listing(tmp_path) == ["t.npz"]
    monkeypatch.undo()
    assert len(load_trace(p)) == 10


def test_failed_first_save_leaves_nothing(tmp_path, monkeypatch):
    def broken(f, **arrays):
        raise KeyboardInterrupt  # BaseException: cleaned up too

    monkeypatch.setattr(trace_mod.np, "savez_compressed", broken)
    with pytest.raises(KeyboardInterrupt):
        _synthetic().save(tmp_path / "t.npz")
    assert _listing(tmp_path) == []


def test_atomic_write_text_and_bytes(tmp_path):
    p = atomic_write_text(tmp_path / "m.json", json.dumps({"a": 1}))
    assert json.loads(p.read_text()) == {"a": 1}
    atomic_write_bytes(p, b"xyz")
    assert p.read_bytes() == b"xyz"
    assert _listing(tmp_path) == ["m.json"]


def test_failed_atomic_write_leaves_the_old_file(tmp_path):
    p = atomic_write_text(tmp_path / "m.json", "old")
    with pytest.raises(TypeError):
        atomic_write_bytes(p, "not bytes")  # the write itself fails
    assert p.read_text() == "old"
    assert _listing(tmp_path) == ["m.json"]


def test_load_rejects_foreign_files(tmp_path):
    np.savez(tmp_path / "plain.npz", a=np.zeros(3))
    with pytest.raises(ValueError, match="not a teleadapt trace"):
        load_trace(tmp_path / "plain.npz")
    hdr = np.frombuffer(json.dumps({"format": "other/9", "order": []}).encode(), dtype=np.uint8)
    np.savez(tmp_path / "other.npz", __header__=hdr)
    with pytest.raises(ValueError, match="unsupported trace format"):
        load_trace(tmp_path / "other.npz")


def test_saved_file_holds_no_pickles(run, tmp_path):
    p = run.save(tmp_path / "t.npz")
    with np.load(p, allow_pickle=False) as z:
        assert set(z.files) == set(run.names()) | {"__header__"}


# ------------------------------------------------------------------------------ window


def test_window(run):
    w = run.window(0.5, 1.2)
    assert w.t[0] == pytest.approx(0.5) and w.t[-1] == pytest.approx(1.2)
    assert np.all((w.t >= 0.5) & (w.t <= 1.2))
    assert len(w) == 701
    k0 = int(np.searchsorted(run.t, w.t[0]))
    for name in run.names():
        np.testing.assert_array_equal(w[name], run[name][k0:k0 + len(w)], err_msg=name)
    assert w.units == run.units and w.descriptions == run.descriptions
    assert w.scenario == run.scenario and w.meta == run.meta


def test_window_open_ends_and_empty(run):
    assert len(run.window()) == len(run)
    assert run.window(1.5).t[0] == pytest.approx(1.5) and run.window(1.5).t[-1] == run.t[-1]
    assert run.window(None, 0.1).t[-1] == pytest.approx(0.1) and run.window(None, 0.1).t[0] == 0.0
    empty = run.window(5.0, 6.0)
    assert len(empty) == 0 and empty["X_f"].shape == (0, 3)


def test_window_is_a_copy(run):
    w = run.window(0.0, 0.1)
    w["X_f"][:] = 99.0
    w.meta["extra"] = 1
    assert not np.any(run["X_f"] == 99.0)
    assert "extra" not in run.meta


# ------------------------------------------------------------------------------ DataFrame


def test_to_dataframe(run):
    pd = pytest.importorskip("pandas", reason="pandas is not installed in this environment "
                             "(it is optional: Trace.to_dataframe imports it lazily)")
    df = run.to_dataframe()
    assert isinstance(df, pd.DataFrame)
    assert df.index.name == "t" and len(df) == len(run)
    np.testing.assert_array_equal(df.index.to_numpy(), run.t)
    expected = []
    for name, width, _, _ in CHANNELS:
        if name == "t":
            continue
        expected += [name] if width == 1 else [f"{name}_{s}" for s in "xyz"]
    assert list(df.columns) == expected
    np.testing.assert_array_equal(df["X_f_y"].to_numpy(), run["X_f"][:, 1])
    np.testing.assert_array_equal(df["F_star"].to_numpy(), run["F_star"])
