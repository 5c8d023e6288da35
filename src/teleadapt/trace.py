"""The result of a run: every signal of the diagram by name, with its unit.

A :class:`Trace` holds one float64 array per signal (``(T,)`` scalars or ``(T, 3)``
vectors), the time axis, the scenario it came from and run metadata. It is saved as one
NPZ file (numpy arrays plus a JSON header), written atomically, and converts to a flat
pandas DataFrame (``X_f_x``, ``X_f_y``, ...) for analysis.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["Trace", "load_trace", "atomic_open", "atomic_write_bytes", "atomic_write_text", "json_dumps"]

_FORMAT = "teleadapt-trace/1"


@contextlib.contextmanager
def atomic_open(path):
    """Open a temporary file beside ``path`` for binary writing; on success rename it onto
    ``path`` (readable like a normal new file), on any error remove it. Yields ``(f, path)``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            yield f, path
        mask = os.umask(0)
        os.umask(mask)
        os.chmod(tmp, 0o666 & ~mask)  # mkstemp makes 0600 files
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_bytes(path, data: bytes) -> Path:
    """Write ``data`` to ``path`` via a temporary file in the same folder and a rename."""
    with atomic_open(path) as (f, p):
        f.write(data)
    return p


def atomic_write_text(path, text: str) -> Path:
    return atomic_write_bytes(path, text.encode("utf-8"))


def _json_safe(x):
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_safe(v) for v in x]
    if isinstance(x, np.generic):
        return _json_safe(x.item())
    return x


def json_dumps(data, indent: int = 2) -> str:
    """Strict JSON (NaN and infinities written as ``null``), for files other tools read."""
    return json.dumps(_json_safe(data), indent=indent, allow_nan=False)


@dataclass
class Trace:
    """Named signals of one run.

    Attributes
    ----------
    signals : dict[str, ndarray]
        ``name -> (T,)`` or ``(T, 3)`` float64 arrays; ``t`` is the time axis, s.
    units : dict[str, str]
        Unit of every signal.
    descriptions : dict[str, str]
        One line per signal.
    scenario : dict
        The validated scenario (``Scenario.to_dict()``) the run came from.
    meta : dict
        Run metadata: ticks, wall time, versions, flags.
    """

    signals: dict[str, np.ndarray]
    units: dict[str, str] = field(default_factory=dict)
    descriptions: dict[str, str] = field(default_factory=dict)
    scenario: dict = field(default_factory=dict)
    meta: dict = field(default_factory=dict)

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self.signals[name]
        except KeyError:
            raise KeyError(f"no signal {name!r}; available: {', '.join(self.signals)}") from None

    def __contains__(self, name: str) -> bool:
        return name in self.signals

    @property
    def t(self) -> np.ndarray:
        return self.signals["t"]

    def __len__(self) -> int:
        return int(self.t.shape[0])

    def names(self) -> list[str]:
        return list(self.signals)

    def window(self, t0: float | None = None, t1: float | None = None) -> "Trace":
        """The part of the trace with ``t0 <= t <= t1``."""
        t = self.t
        sel = np.ones(t.shape, bool)
        if t0 is not None:
            sel &= t >= t0
        if t1 is not None:
            sel &= t <= t1
        return Trace({k: v[sel] for k, v in self.signals.items()}, dict(self.units), dict(self.descriptions),
                     self.scenario, dict(self.meta))

    # ------------------------------------------------------------------ io
    def save(self, path) -> Path:
        """Write one ``.npz`` file atomically; returns its path."""
        path = Path(path)
        if path.suffix != ".npz":
            path = path.with_suffix(".npz")
        header = {
            "format": _FORMAT,
            "units": self.units,
            "descriptions": self.descriptions,
            "scenario": self.scenario,
            "meta": self.meta,
            "order": list(self.signals),
        }
        with atomic_open(path) as (f, path):
            np.savez_compressed(f, __header__=np.frombuffer(json.dumps(header).encode(), dtype=np.uint8),
                                **self.signals)
        return path

    def to_dataframe(self):
        """A flat pandas DataFrame indexed by time (vector signals split into ``_x, _y, _z``)."""
        import pandas as pd

        cols = {}
        for k, v in self.signals.items():
            if k == "t":
                continue
            if v.ndim == 1:
                cols[k] = v
            else:
                for i, s in enumerate("xyz"[: v.shape[1]]):
                    cols[f"{k}_{s}"] = v[:, i]
        return pd.DataFrame(cols, index=pd.Index(self.t, name="t"))


def load_trace(path) -> Trace:
    """Read a trace written by :meth:`Trace.save`."""
    path = Path(path)
    with np.load(path, allow_pickle=False) as z:
        if "__header__" not in z:
            raise ValueError(f"{path}: not a teleadapt trace (no header)")
        header = json.loads(bytes(z["__header__"]).decode())
        if header.get("format") != _FORMAT:
            raise ValueError(f"{path}: unsupported trace format {header.get('format')!r}")
        signals = {k: np.array(z[k]) for k in header["order"]}
    return Trace(signals, header["units"], header["descriptions"], header["scenario"], header["meta"])
