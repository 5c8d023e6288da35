"""``teleadapt sweep``: many variants of one scenario on Dask, a table of metrics, stability maps.

A sweep spec (TOML, :class:`SweepSpec`) names a base scenario, fixed overrides and the keys to
vary; :func:`plan` samples the variants (grid, random or Latin hypercube, seeded) and validates
every one of them before anything runs. :func:`run_sweep` runs them on a ``dask.distributed``
cluster (a local one of worker processes by default, or an existing one by address) and writes,
while it runs, one row per variant to ``DIR/results.parquet`` and ``DIR/results.csv``
(docs/sweeps.md).

How it runs
-----------
* Variants go to the workers in chunks: one task runs several variants in one worker process,
  which compiled the loop once (or loaded it from numba's cache). A warm-up task per worker
  loads the loop before the clock starts, so compilation is not counted in the throughput.
* Results come back as tasks finish (``as_completed``); each finished chunk is written to
  ``DIR/parts/`` as one parquet file (temporary name, then rename), and ``results.parquet`` /
  ``results.csv`` are rebuilt from the parts the same way. A killed sweep loses only the chunks
  in flight; ``resume`` runs the variants whose index is in no part.
* A worker that dies loses nothing: Dask runs its tasks again elsewhere. A chunk that keeps
  killing workers is split and its variants retried one by one; a variant that still kills its
  worker gets status ``failed``.

>>> from teleadapt.sweep import run_sweep
>>> result = run_sweep("paper-stability", "teleadapt-out/stability")     # doctest: +SKIP
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import os
import tempfile
import time
import tomllib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import typer
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

__all__ = [
    "Vary",
    "SweepSpec",
    "SweepError",
    "Plan",
    "Event",
    "SweepResult",
    "FORMAT",
    "TIMING_COLUMNS",
    "list_specs",
    "load_spec",
    "plan",
    "sample_variants",
    "run_variant",
    "run_sweep",
    "read_results",
    "redraw",
    "register",
]

FORMAT = "teleadapt-sweep/1"
#: columns that measure time: they differ between two runs of the same sweep
TIMING_COLUMNS = ("wall_s", "run_wall_s")
#: the fixed columns of a row, before the metrics of ``metrics.json``
STATUS_COLUMNS = ("status", "health", "diverged_at_s", "message")
STATUSES = ("ok", "unstable", "failed")
HEALTH = ("ok", "degraded", "unstable", "failed")
#: health "degraded" also when the pushed object was in contact this long without a steady force, s
_UNSETTLED_CONTACT_S = 1.0
_REBUILD_EVERY_S = 2.0  # rebuild results.parquet/csv at most this often while running (and at the end)
_TASK_TARGET_TICKS = 20_000  # a task of about 0.25 s of loop time: Dask's ~1 ms per task is then noise


class SweepError(ValueError):
    """A sweep spec or variant that does not validate; the message names the key (and index)."""


# ================================================================================= spec


class _M(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)


class Vary(_M):
    """One varied key: a list of values, or a range (``min``, ``max``, ``log``; ``count`` for a grid)."""

    values: list[Any] | None = Field(None, min_length=1, description="the values to use (any TOML type)")
    min: float | None = Field(None, description="lower end of the range")
    max: float | None = Field(None, description="upper end of the range")
    log: bool = Field(False, description="spaced (grid) or drawn (random, lhs) evenly in log(value)")
    count: int | None = Field(None, ge=1, le=100_000, description="grid points over the range")

    @model_validator(mode="before")
    @classmethod
    def _numbers(cls, data):
        # TOML writes 10 for 10.0: a range's ends are numbers of either kind
        if isinstance(data, dict):
            data = dict(data)
            for k in ("min", "max"):
                if isinstance(data.get(k), int) and not isinstance(data.get(k), bool):
                    data[k] = float(data[k])
        return data

    @model_validator(mode="after")
    def _check(self):
        rng = self.min is not None or self.max is not None
        if self.values is not None and rng:
            raise ValueError("give either values or min and max, not both")
        if self.values is None and not rng:
            raise ValueError("give values = [...] or min and max")
        if rng:
            if self.min is None or self.max is None:
                raise ValueError("a range needs both min and max")
            if not (math.isfinite(self.min) and math.isfinite(self.max)) or self.min > self.max:
                raise ValueError(f"min ({self.min}) must be <= max ({self.max}), both finite")
            if self.log and self.min <= 0:
                raise ValueError(f"log = true needs min > 0, got {self.min}")
        elif self.log or self.count is not None:
            raise ValueError("log and count apply to a range (min, max), not to values")
        return self


class SweepSpec(_M):
    """A sweep: a base scenario, fixed overrides and the varied keys (docs/sweeps.md)."""

    base: str = Field(description="preset name or scenario file (relative to the spec file)")
    name: str = "sweep"
    description: str = ""
    sample: Literal["grid", "random", "lhs"] = "grid"
    n: int | None = Field(None, ge=1, le=10_000_000, description="variants drawn (random, lhs)")
    seed: int = Field(0, ge=0, description="seeds the random and Latin-hypercube draws")
    set: dict[str, Any] = Field({}, description="fixed overrides, dotted keys as in --set")
    vary: dict[str, Vary] = Field(min_length=1, description="one table per varied key")
    grids: list[Annotated[list[str], Field(min_length=1)]] | None = Field(
        None, description="grid only: the union of one product per group of keys (others at the base value); "
                          "default: one product over every varied key")
    keep: Literal["none", "failed", "all"] = Field("none", description="which variants keep their trace")
    metric: str = Field("position_error_max_m", description="the metric of the heat maps")
    chunk: int | None = Field(None, ge=1, le=100_000, description="variants per task (default: automatic)")

    @model_validator(mode="after")
    def _check(self):
        if self.sample == "grid":
            if self.n is not None:
                raise ValueError("n: applies to sample = 'random' or 'lhs'; a grid's size is the product of "
                                 "its counts")
            for k, v in self.vary.items():
                if v.values is None and v.count is None:
                    raise ValueError(f'vary."{k}".count: a grid over a range needs count = N')
        else:
            if self.n is None:
                raise ValueError(f"n: sample = {self.sample!r} needs the number of variants n")
            if self.grids is not None:
                raise ValueError("grids: applies to sample = 'grid' only")
        if self.grids is not None:
            seen = set()
            for g in self.grids:
                for k in g:
                    if k not in self.vary:
                        raise ValueError(f"grids: {k!r} is not a varied key (vary has {', '.join(self.vary)})")
                seen.update(g)
            missing = [k for k in self.vary if k not in seen]
            if missing:
                raise ValueError(f"grids: varied keys in no group: {', '.join(missing)}")
        return self


def _specs_dir():
    return resources.files("teleadapt") / "sweeps"


def list_specs() -> dict[str, str]:
    """Embedded sweep specs: name -> description."""
    out = {}
    for entry in sorted(_specs_dir().iterdir(), key=lambda e: e.name):
        if entry.name.endswith(".toml"):
            out[entry.name[:-5]] = tomllib.loads(entry.read_text()).get("description", "")
    return out


def _loc(loc) -> str:
    return ".".join(f'"{p}"' if isinstance(p, str) and "." in p else str(p) for p in loc)


def load_spec(name_or_path) -> tuple[SweepSpec, Path | None]:
    """An embedded spec by name (``teleadapt sweeps``) or a TOML file; returns it and its folder."""
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists():
        if not p.is_file():
            raise SweepError(f"{p}: no such sweep spec file")
        text, source, folder = p.read_text(), str(p), p.resolve().parent
    else:
        entry = _specs_dir() / f"{name_or_path}.toml"
        if not entry.is_file():
            raise SweepError(f"unknown sweep spec {str(name_or_path)!r}; embedded: {', '.join(list_specs())} "
                             "(or give a .toml file)")
        text, source, folder = entry.read_text(), f"sweep spec {name_or_path}", None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise SweepError(f"{source}: not valid TOML: {e}") from None
    try:
        spec = SweepSpec.model_validate(data)
    except ValidationError as e:
        lines = [f"{source}: invalid sweep spec"]
        for err in e.errors():
            loc = _loc([x for x in err["loc"] if x not in ("function-after[_check(), Vary]",)])
            msg = err["msg"].removeprefix("Value error, ")
            if err["type"] == "extra_forbidden":
                msg = "unknown key; allowed: " + ", ".join(
                    (Vary if len(err["loc"]) > 1 and err["loc"][0] == "vary" else SweepSpec).model_fields)
            got = err.get("input")
            gots = "" if isinstance(got, (dict, list)) or got is None else f", got {got!r}"
            lines.append(f"  {loc + ': ' if loc else ''}{msg}{gots}")
        raise SweepError("\n".join(lines)) from None
    return spec, folder


# ================================================================================= sampling


def _lookup(d, key: str):
    """The value at dotted ``key`` in a nested dict/list; KeyError naming the missing part."""
    cur = d
    for i, part in enumerate(key.split(".")):
        if isinstance(cur, list):
            if not part.isdigit() or int(part) >= len(cur):
                raise KeyError(".".join(key.split(".")[: i + 1]))
            cur = cur[int(part)]
        elif isinstance(cur, dict) and part in cur:
            cur = cur[part]
        else:
            raise KeyError(".".join(key.split(".")[: i + 1]))
    return cur


def _native(v):
    """numpy scalars -> Python numbers, recursively (TOML, JSON and strict pydantic want them)."""
    if isinstance(v, (list, tuple)):
        return [_native(x) for x in v]
    if isinstance(v, dict):
        return {k: _native(x) for k, x in v.items()}
    if isinstance(v, np.bool_):
        return bool(v)
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, np.floating):
        return float(v)
    return v


def _levels(v: Vary, integer: bool) -> list:
    if v.values is not None:
        return list(v.values)
    if v.log:
        xs = np.geomspace(v.min, v.max, v.count)
    else:
        xs = np.linspace(v.min, v.max, v.count)
    if v.count == 1:
        xs = np.array([v.min])
    return [int(round(x)) for x in xs] if integer else [float(x) for x in xs]


def _from_unit(v: Vary, u: np.ndarray, integer: bool) -> list:
    """Map draws ``u`` in [0, 1) onto a key's values (index into ``values``, or the range)."""
    if v.values is not None:
        idx = np.minimum((u * len(v.values)).astype(int), len(v.values) - 1)
        return [v.values[i] for i in idx]
    if v.log:
        xs = np.exp(np.log(v.min) + u * (np.log(v.max) - np.log(v.min)))
    else:
        xs = v.min + u * (v.max - v.min)
    xs = np.clip(xs, v.min, v.max)
    return [int(round(x)) for x in xs] if integer else [float(x) for x in xs]


def sample_variants(spec: SweepSpec, base: dict | None = None) -> list[dict]:
    """The variants of ``spec``: one ``{key: value}`` per variant, in index order.

    ``base`` (the base scenario as a dict) gives the value of keys a grid group does not vary,
    and tells integer keys (their ranges are rounded). Random and Latin-hypercube draws come from
    ``numpy.random.default_rng(spec.seed)``, key by key in the spec's order: the same spec gives
    the same variants.
    """
    keys = list(spec.vary)
    integer = {}
    for k in keys:
        cur = _lookup(base, k) if base is not None else None
        integer[k] = isinstance(cur, int) and not isinstance(cur, bool)
    if spec.sample == "grid":
        groups = spec.grids or [keys]
        out = []
        for g in groups:
            axes = [_levels(spec.vary[k], integer[k]) for k in g]
            fixed = {k: _lookup(base, k) for k in keys if k not in g} if base is not None else {}
            for combo in itertools.product(*axes):
                row = dict(fixed)
                row.update(zip(g, combo))
                out.append({k: row[k] for k in keys if k in row})
        return [_native(v) for v in out]
    rng = np.random.default_rng(spec.seed)
    n = spec.n
    cols = {}
    for k in keys:
        if spec.sample == "random":
            u = rng.random(n)
        else:  # Latin hypercube: one draw in each of n equal strata, strata shuffled per key
            u = (rng.permutation(n) + rng.random(n)) / n
        cols[k] = _from_unit(spec.vary[k], u, integer[k])
    return [_native({k: cols[k][i] for k in keys}) for i in range(n)]


# ================================================================================= plan


@dataclass
class Plan:
    """A resolved sweep: every variant sampled and validated, nothing run yet."""

    spec: SweepSpec
    source: str
    base: Any  #: the base scenario with ``set`` applied (teleadapt.scenario.Scenario)
    keys: list[str]
    variants: list[dict]
    scenarios: list  #: one validated Scenario per variant
    group: list[int] | None = None  #: the grid group of each variant (when the spec has ``grids``)

    @property
    def digest(self) -> str:
        """Identifies the sweep: the spec, the base scenario and every variant."""
        payload = {"spec": self.spec.model_dump(mode="json", exclude={"description", "chunk"}),
                   "base": self.base.to_dict(), "variants": self.variants}
        return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()

    def __len__(self) -> int:
        return len(self.variants)


def _short(v) -> str:
    s = json.dumps(v) if not isinstance(v, str) else v
    return s if len(s) <= 60 else s[:57] + "..."


def _group_of(spec: SweepSpec) -> list[int] | None:
    if spec.sample != "grid" or not spec.grids:
        return None
    out = []
    for gi, g in enumerate(spec.grids):
        size = 1
        for k in g:
            v = spec.vary[k]
            size *= len(v.values) if v.values is not None else v.count
        out += [gi] * size
    return out


def plan(spec: SweepSpec | str | Path, *, folder: Path | None = None, max_errors: int = 10) -> Plan:
    """Resolve ``spec`` (a :class:`SweepSpec`, an embedded name or a file) into validated variants.

    Raises :class:`SweepError` naming the key (and the variant's index) of the first problems.
    """
    from teleadapt.scenario import ScenarioError, load_scenario

    if not isinstance(spec, SweepSpec):
        source = str(spec)
        spec, folder = load_spec(spec)
    else:
        source = spec.name
    base_ref = spec.base
    if folder is not None and not Path(base_ref).is_absolute() and (folder / base_ref).is_file():
        base_ref = str(folder / base_ref)
    try:
        base = load_scenario(base_ref)
    except ScenarioError as e:
        raise SweepError(f"{source}: base: {e}") from None
    if spec.set:
        try:
            base = base.override(spec.set)
        except ScenarioError as e:
            raise SweepError(f"{source}: set: {e}".replace("override: ", "")) from None
    base = base.model_copy(update={"extends": None})
    bd = base.to_dict()
    for k in spec.vary:
        try:
            _lookup(bd, k)
        except KeyError as e:
            raise SweepError(f'{source}: vary."{k}": no scenario key {e.args[0]!r} (docs/scenario.md lists '
                             "the keys; list elements are counted from 0, e.g. objects.0.stiffness)") from None
    if spec.metric not in _metric_names():
        raise SweepError(f"{source}: metric: {spec.metric!r} is not a metric of metrics.json; allowed: "
                         f"{', '.join(_metric_names())}")
    variants = sample_variants(spec, bd)
    scenarios, errors = [], []
    for i, v in enumerate(variants):
        try:
            scenarios.append(base.override(v))
        except ScenarioError as e:
            msg = str(e).replace("override: invalid scenario\n", "").strip()
            culprits = [k for k in v if k in msg] or [k for k in v if k.split(".")[-1] in msg] or list(v)
            vals = ", ".join(f"{k} = {_short(v[k])}" for k in culprits)
            errors.append(f"variant {i} ({vals}): {msg}")
            if len(errors) >= max_errors:
                break
    if errors:
        more = " (showing the first {})".format(max_errors) if len(errors) >= max_errors else ""
        raise SweepError(f"{source}: {len(errors)} variant(s) do not validate{more}; nothing was run\n  "
                         + "\n  ".join(errors))
    return Plan(spec, source, base, list(spec.vary), variants, scenarios, _group_of(spec))


def _metric_names() -> list[str]:
    return ["position_error_free_rms_m", "position_error_free_max_m", "position_error_max_m",
            "leader_follower_shift_contact_m", "leader_follower_shift_free_m", "contact_time_s", "K_true", "B_true",
            "xe_true", "force_error_steady_rel", "force_error_steady_abs_N", "K_hat_contact", "B_hat_contact",
            "xe_hat_contact", "stiffness_converge_s", "damping_converge_s", "handed_K_max_rel_error",
            "penetration_max_m", "finite", "ticks", "wall_s",
            # health (issue 12)
            "healthy", "peak_force_N", "sustained_force_max_N", "operator_push_peak_N", "admittance_time_s",
            "false_contact_s", "false_contact_max_s", "unhandled_contact_s", "unhandled_contact_max_s",
            "impact_overshoot_max_s", "contacts_n", "contacts_admittance_all", *_channel_metric_names()]


def _channel_metric_names() -> list[str]:
    from teleadapt.metrics import CHANNEL_KEYS

    return list(CHANNEL_KEYS)


# ================================================================================= one variant (worker side)

_WARM: dict = {}


def warm_up(sc=None) -> dict:
    """Compile the loop or load it from numba's cache in this process (once); returns what it took."""
    if _WARM:
        return dict(_WARM, again=True)
    from teleadapt._threads import single_thread_blas
    from teleadapt.loop import advance
    from teleadapt.scenario import load_scenario
    from teleadapt.sim import build, run_built

    single_thread_blas()  # before any linear algebra in this worker (teleadapt._threads)
    t0 = time.perf_counter()
    b = build(sc if sc is not None else load_scenario("paper-ideal-object1"))
    b.n_ticks = 1
    run_built(b)
    stats = getattr(advance, "stats", None)
    how = "loaded from numba's cache" if stats is not None and sum(stats.cache_hits.values()) > 0 else "compiled"
    _WARM.update(pid=os.getpid(), seconds=time.perf_counter() - t0, how=how)
    return dict(_WARM, again=False)


def _health(row: dict) -> str:
    from teleadapt.report import CONTACT_ERROR_MAX_M, FORCE_REL_MAX

    if row["status"] != "ok":
        return row["status"]
    e, f = row.get("position_error_max_m", math.nan), row.get("force_error_steady_rel", math.nan)
    c = row.get("contact_time_s", math.nan)
    bad = ((math.isfinite(e) and e > CONTACT_ERROR_MAX_M) or (math.isfinite(f) and f > FORCE_REL_MAX)
           or (math.isfinite(c) and c >= _UNSETTLED_CONTACT_S and not math.isfinite(f))
           or row.get("healthy") is False)  # metrics.json's health checks (issue 12)
    return "degraded" if bad else "ok"


def _diverged_at(trace) -> float:
    """Time of the first recorded sample with a non-finite robot state (the end when it stopped there)."""
    bad = np.zeros(len(trace), bool)
    for k in ("q_l", "qd_l", "q_f", "qd_f"):
        x = trace[k]
        bad |= ~np.all(np.isfinite(x.reshape(len(trace), -1)), axis=1)
    if bad.any():
        return float(trace.t[int(np.argmax(bad))])
    return float(trace.meta.get("ticks", len(trace)) * trace.meta.get("dt", 0.0))


def run_variant(index: int, values: dict, sc, keep: str = "none") -> tuple[dict, bytes | None]:
    """Run one variant: its row (index, values, status, every metric, wall time) and its trace if kept."""
    from teleadapt.metrics import compute_metrics
    from teleadapt.sim import build, run_built

    t0 = time.perf_counter()
    row: dict = {"index": int(index), **values, "status": "ok", "health": "ok", "diverged_at_s": math.nan,
                 "message": ""}
    trace = None
    try:
        trace = run_built(build(sc))
        metrics = compute_metrics(trace)
        unstable = bool(trace.meta.get("stopped_nonfinite")) or not metrics["finite"]
        row.update(metrics)
        if unstable:
            row["status"] = "unstable"
            row["diverged_at_s"] = _diverged_at(trace)
            row["message"] = f"non-finite state at t = {row['diverged_at_s']:.4g} s"
    except Exception as e:  # noqa: BLE001 - a variant's failure is a row, not the sweep's end
        if trace is not None and trace.meta.get("stopped_nonfinite"):
            row["status"] = "unstable"
            row["diverged_at_s"] = _diverged_at(trace)
            row["message"] = f"non-finite state at t = {row['diverged_at_s']:.4g} s; metrics: {type(e).__name__}: {e}"
        else:
            row["status"] = "failed"
            row["message"] = f"{type(e).__name__}: {e}"
    row["health"] = _health(row)
    row["run_wall_s"] = time.perf_counter() - t0
    blob = None
    if trace is not None and (keep == "all" or (keep == "failed" and row["status"] != "ok")):
        fd, tmp = tempfile.mkstemp(suffix=".npz")
        os.close(fd)
        try:
            trace.save(tmp)
            blob = Path(tmp).read_bytes()
        finally:
            os.unlink(tmp)
    return row, blob


def run_chunk(items: Sequence[tuple[int, dict, Any]], keep: str = "none") -> list[tuple[dict, bytes | None]]:
    """A Dask task: several variants in this worker process, which loads the loop once."""
    if not _WARM:
        warm_up(items[0][2] if items else None)
    return [run_variant(i, v, sc, keep) for i, v, sc in items]


# ================================================================================= tables


def _json_cell(v):
    return v if isinstance(v, (bool, int, float, str)) or v is None else json.dumps(v)


def _arrow_table(rows: Sequence[dict]):
    import pyarrow as pa

    cols: dict[str, list] = {}
    for r in rows:
        for k in r:
            cols.setdefault(k, [])
    for r in rows:
        for k in cols:
            cols[k].append(_json_cell(r.get(k)))
    arrays = {}
    for k, xs in cols.items():
        kinds = {type(x) for x in xs if x is not None}
        if kinds <= {bool} and kinds:
            arrays[k] = pa.array(xs, pa.bool_())
        elif kinds <= {int} and kinds:
            arrays[k] = pa.array(xs, pa.int64())
        elif kinds <= {int, float} and kinds:
            arrays[k] = pa.array([None if x is None else float(x) for x in xs], pa.float64())
        elif not kinds:
            arrays[k] = pa.array(xs, pa.null())
        else:
            arrays[k] = pa.array([None if x is None else str(x) for x in xs], pa.string())
    return pa.table(arrays)


def _write_parquet(table, path: Path) -> Path:
    import pyarrow.parquet as pq

    from teleadapt.trace import atomic_open

    with atomic_open(path) as (f, p):
        pq.write_table(table, f)
    return p


def _order(names: Sequence[str], keys: Sequence[str]) -> list[str]:
    head = ["index", *[k for k in ("grid",) if k in names], *keys, *STATUS_COLUMNS]
    tail = ["run_wall_s"]
    return [c for c in head if c in names] + [c for c in names if c not in head and c not in tail] + \
        [c for c in tail if c in names]


def _parts(out: Path) -> list[Path]:
    d = out / "parts"
    return sorted(d.glob("part-*.parquet")) if d.is_dir() else []


def _read_parts(out: Path):
    import pyarrow as pa
    import pyarrow.parquet as pq

    tables = [pq.read_table(p) for p in _parts(out)]
    if not tables:
        return None
    t = pa.concat_tables(tables, promote_options="permissive")
    return t.sort_by("index")


def _csv_text(table) -> str:
    import csv
    import io

    from teleadapt.report import _csv_value

    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(table.column_names)
    cols = [table.column(c).to_pylist() for c in table.column_names]
    for row in zip(*cols):
        w.writerow(["" if v is None else _csv_value(v) for v in row])
    return buf.getvalue()


def _rebuild(out: Path, keys: Sequence[str], tables=None):
    """results.parquet and results.csv from the parts (each written atomically); returns the table.

    ``tables``: the parts already in memory (the running sweep keeps them), instead of reading them.
    """
    import pyarrow as pa

    from teleadapt.trace import atomic_write_text

    if tables is None:
        t = _read_parts(out)
    else:
        t = pa.concat_tables(tables, promote_options="permissive").sort_by("index") if tables else None
    if t is None:
        return None
    t = t.select(_order(t.column_names, keys))
    _write_parquet(t, out / "results.parquet")
    atomic_write_text(out / "results.csv", _csv_text(t))
    return t


def read_results(out) -> list[dict]:
    """The rows of ``DIR/results.parquet`` as dicts (NaN for missing numbers), sorted by index."""
    import pyarrow.parquet as pq

    t = pq.read_table(Path(out) / "results.parquet")
    rows = t.to_pylist()
    floats = [f.name for f in t.schema if str(f.type) in ("double", "null")]
    for r in rows:
        for k in floats:
            if r[k] is None:
                r[k] = math.nan
    return rows


# ================================================================================= the engine


@dataclass
class Event:
    """Progress of a sweep, for a display: ``kind`` is ``start``, ``warm``, ``chunk`` or ``end``."""

    kind: str
    done: int = 0
    total: int = 0
    failed: int = 0
    unstable: int = 0
    variant_ticks_per_s: float = math.nan
    rows: list = field(default_factory=list)
    message: str = ""
    client: Any = None


@dataclass
class SweepResult:
    out: Path
    summary: dict
    files: list[Path]

    @property
    def counts(self) -> dict:
        return self.summary["counts"]


def _read_json(p: Path) -> dict | None:
    try:
        return json.loads(p.read_text())
    except (OSError, ValueError):
        return None


def _check_out(out: Path, p: Plan, resume: bool, force: bool) -> dict | None:
    """The earlier sweep.json when resuming; refuses a folder that is not ours or another sweep's."""
    prev = _read_json(out / "sweep.json")
    if resume:
        if prev is None or prev.get("format") != FORMAT:
            raise SweepError(f"--resume: {out} holds no sweep (no {out / 'sweep.json'})")
        if prev.get("digest") != p.digest:
            raise SweepError(f"--resume: {out} holds a different sweep ({prev.get('spec', {}).get('name')!r}, "
                             "other spec, base scenario or variants); give the same spec, or another --out")
        return prev
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        if force and out.is_dir() and (prev is None or prev.get("format") == FORMAT):
            return None
        what = "an earlier sweep" if prev is not None else "not a sweep's output"
        raise SweepError(f"{out} exists and is {what}; pass --resume to continue it, --force to start over, "
                         "or choose another --out")
    return None


def _clear(out: Path) -> None:
    import shutil

    for name in ("parts", "traces", "figures"):
        shutil.rmtree(out / name, ignore_errors=True)
    for name in ("results.parquet", "results.csv", "sweep.json", "report.html", "spec.toml"):
        try:
            (out / name).unlink()
        except FileNotFoundError:
            pass


def _chunks(todo: Sequence[int], p: Plan, workers: int) -> list[list[int]]:
    if not todo:
        return []
    if p.spec.chunk:
        size = p.spec.chunk
    else:
        ticks = max(1, int(round(p.base.duration / p.base.dt)))
        by_time = max(1, _TASK_TARGET_TICKS // ticks)
        by_count = max(1, math.ceil(len(todo) / (4 * max(1, workers))))  # at least ~4 tasks per worker
        size = min(by_time, by_count)
    return [list(todo[i:i + size]) for i in range(0, len(todo), size)]


def _spec_toml(spec: SweepSpec) -> str:
    from teleadapt.scenario import _to_toml

    d = spec.model_dump(mode="json", exclude_none=True)
    vary = d.pop("vary")
    st = d.pop("set")
    text = _to_toml(d)
    if st:
        text += "\n[set]\n" + "\n".join(f'"{k}" = {_toml_value(v)}' for k, v in st.items()) + "\n"
    for k, v in vary.items():
        v = {a: b for a, b in v.items() if not (a == "log" and b is False)}
        text += f'\n[vary."{k}"]\n' + "\n".join(f"{a} = {_toml_value(b)}" for a, b in v.items()) + "\n"
    return text


def _toml_value(v) -> str:
    from teleadapt.scenario import _toml_value as tv

    return tv(v)


def _versions() -> list[tuple[str, str]]:
    from importlib import metadata

    from teleadapt.reproduce import _versions as base

    rows = base()
    for name in ("dask", "distributed", "pyarrow"):
        try:
            rows.insert(-1, (name, metadata.version(name)))
        except metadata.PackageNotFoundError:
            pass
    return rows


def _summary(p: Plan, out: Path, table, session: dict | None, prev: dict | None, state: str) -> dict:
    rows = table.select(["status", "health", "ticks"] if table is not None and "ticks" in table.column_names
                        else ["status", "health"]).to_pylist() if table is not None else []
    counts = {s: sum(r["status"] == s for r in rows) for s in STATUSES}
    counts.update({f"health_{h}": sum(r["health"] == h for r in rows) for h in HEALTH})
    counts.update(done=len(rows), total=len(p))
    sessions = list((prev or {}).get("sessions", []))
    if session is not None:
        sessions.append(session)
    last = sessions[-1] if sessions else {}
    return {
        "format": FORMAT,
        "state": state,
        "digest": p.digest,
        "source": p.source,
        "spec": p.spec.model_dump(mode="json"),
        "keys": p.keys,
        "base_scenario": p.base.to_dict(),
        "variants": len(p),
        "counts": counts,
        "variant_ticks_per_s": last.get("variant_ticks_per_s"),
        "throughput": last,
        "sessions": sessions,
        "versions": dict(_versions()),
    }


def _connect(workers: int | None, scheduler: str | None):
    """A Dask client: an existing cluster (``scheduler`` address) or a local cluster of processes."""
    import logging

    from distributed import Client, LocalCluster

    if scheduler:
        try:
            return Client(scheduler, timeout="20s"), None
        except (OSError, TimeoutError) as e:
            raise SweepError(f"--scheduler {scheduler}: cannot connect ({e})") from None
    n = workers or os.cpu_count() or 1
    # loopback only; the scheduler's small HTTP server (and the dashboard, where bokeh is installed) on a free port
    cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                           dashboard_address="127.0.0.1:0", silence_logs=logging.ERROR)
    return Client(cluster), cluster


def run_sweep(spec, out, *, workers: int | None = None, scheduler: str | None = None, resume: bool = False,
              force: bool = False, client=None, on_event: Callable[[Event], None] | None = None,
              figures: bool = True, command: str = "") -> SweepResult:
    """Run a sweep into ``out`` (docs/sweeps.md); returns its summary (``sweep.json``).

    Parameters
    ----------
    spec : SweepSpec, Plan, str or Path
        An embedded spec's name, a TOML file, a spec or an already resolved :class:`Plan`.
    out : folder for results.parquet, results.csv, sweep.json, figures/, report.html, traces/.
    workers : local worker processes (default: one per CPU); ignored with ``scheduler`` or ``client``.
    scheduler : address of an existing Dask scheduler (``tcp://HOST:PORT``).
    resume : continue the sweep already in ``out`` (same spec): run only variants not in its table.
    force : start over in an ``out`` that holds an earlier sweep.
    client : a ``distributed.Client`` to use (left open).
    on_event : called with an :class:`Event` at the start, after the warm-up, after each chunk, at the end.
    """
    p = spec if isinstance(spec, Plan) else plan(spec)
    out = Path(out)
    prev = _check_out(out, p, resume, force)
    if force and not resume:
        _clear(out)
    out.mkdir(parents=True, exist_ok=True)
    from teleadapt.trace import atomic_write_text, json_dumps

    emit = on_event or (lambda e: None)
    table = _read_parts(out)
    done = set(table.column("index").to_pylist()) if table is not None else set()
    todo = [i for i in range(len(p)) if i not in done]
    atomic_write_text(out / "spec.toml", _spec_toml(p.spec))
    atomic_write_text(out / "sweep.json", json_dumps(_summary(p, out, table, None, prev, "running")))
    counts = {"failed": 0, "unstable": 0}
    if table is not None:
        st = table.column("status").to_pylist()
        counts = {"failed": st.count("failed"), "unstable": st.count("unstable")}
    emit(Event("start", len(done), len(p), counts["failed"], counts["unstable"]))
    session = None
    if todo:
        session = _execute(p, out, todo, done, counts, workers, scheduler, client, emit)
    table = _rebuild(out, p.keys)
    state = "complete" if table is not None and table.num_rows == len(p) else "incomplete"
    summary = _summary(p, out, table, session, prev, state)
    files = [atomic_write_text(out / "sweep.json", json_dumps(summary)), out / "results.parquet",
             out / "results.csv"]
    if figures and table is not None:
        files += draw(out, command=command)
    emit(Event("end", summary["counts"]["done"], len(p), summary["counts"]["failed"], summary["counts"]["unstable"],
               summary.get("variant_ticks_per_s") or math.nan))
    return SweepResult(out, summary, files)


def _execute(p: Plan, out: Path, todo, done, counts, workers, scheduler, client, emit) -> dict:
    import pyarrow as pa
    from distributed import as_completed

    own = client is None
    cluster = None
    t_connect = time.perf_counter()
    if own:
        client, cluster = _connect(workers, scheduler)
    try:
        if own and scheduler is None:
            client.wait_for_workers(workers or os.cpu_count() or 1, timeout=120)
        addrs = list(client.scheduler_info()["workers"])
        if not addrs:
            client.wait_for_workers(1, timeout=60)
            addrs = list(client.scheduler_info()["workers"])
        connect_s = time.perf_counter() - t_connect
        # warm-up: the first worker compiles (or loads the cache), then the others load what it wrote
        t_warm = time.perf_counter()
        sc0 = p.scenarios[todo[0]]
        first = client.submit(warm_up, sc0, workers=[addrs[0]], allow_other_workers=False, pure=False).result()
        rest = [client.submit(warm_up, sc0, workers=[a], allow_other_workers=False, pure=False) for a in addrs[1:]]
        warm = [first] + client.gather(rest)
        warm_s = time.perf_counter() - t_warm
        emit(Event("warm", len(done), len(p), counts["failed"], counts["unstable"],
                   message=f"{len(addrs)} workers ready; loop {warm[0]['how']} in {warm[0]['seconds']:.1f} s",
                   client=client))
        chunks = _chunks(todo, p, len(addrs))
        tag = p.digest[:10]
        keep = p.spec.keep

        def submit(idx: list[int]):
            items = [(i, p.variants[i] if p.group is None else {"grid": p.group[i], **p.variants[i]},
                      p.scenarios[i]) for i in idx]
            return client.submit(run_chunk, items, keep, key=f"teleadapt-sweep-{tag}-{idx[0]}-{len(idx)}-"
                                 f"{time.monotonic_ns()}", pure=False)

        t0 = time.perf_counter()
        futures = {submit(c): c for c in chunks}
        ac = as_completed(list(futures), with_results=False)
        n_done, ticks, loop_s, last_rebuild, rebuild_s = len(done), 0, 0.0, time.perf_counter(), 0.0
        tables = [t for t in [_read_parts(out)] if t is not None]
        for fut in ac:
            idx = futures.pop(fut)
            try:
                results = fut.result()
            except Exception as e:  # noqa: BLE001 - the task's workers died (KilledWorker) or it was lost
                if len(idx) > 1:  # isolate the variant that kills its worker
                    for i in idx:
                        nf = submit([i])
                        futures[nf] = [i]
                        ac.add(nf)
                    continue
                results = [({"index": idx[0], **p.variants[idx[0]], "status": "failed", "health": "failed",
                             "diverged_at_s": math.nan, "message": f"worker lost: {type(e).__name__}: {e}"},
                            None)]
                if p.group is not None:
                    results[0][0]["grid"] = p.group[idx[0]]
            rows = [r for r, _ in results]
            for r, blob in results:
                if blob is not None:
                    from teleadapt.trace import atomic_write_bytes

                    atomic_write_bytes(out / "traces" / f"variant-{r['index']:07d}.npz", blob)
            part = _arrow_table(rows)
            _write_parquet(part, out / "parts" / f"part-{min(idx):07d}-{max(idx):07d}.parquet")
            tables.append(part)
            n_done += len(rows)
            ticks += sum(int(r.get("ticks", 0) or 0) for r in rows)
            loop_s += sum(float(r.get("wall_s", 0.0) or 0.0) for r in rows)
            for r in rows:
                if r["status"] in counts:
                    counts[r["status"]] += 1
            now = time.perf_counter()
            # the table is rebuilt from memory, at most every 2 s and never more than 5 % of the time
            if now - last_rebuild >= max(_REBUILD_EVERY_S, 20 * rebuild_s):
                tables = [pa.concat_tables(tables, promote_options="permissive")]
                _rebuild(out, p.keys, tables)
                rebuild_s = time.perf_counter() - now
                last_rebuild = time.perf_counter()
            elapsed = now - t0
            emit(Event("chunk", n_done, len(p), counts["failed"], counts["unstable"],
                       ticks / elapsed if elapsed > 0 else math.nan, rows, client=client))
        wall = time.perf_counter() - t0
        n_workers = len(addrs)
        vtps = ticks / wall if wall > 0 else math.nan
        loop_tps = ticks / loop_s if loop_s > 0 else math.nan
        return {
            "started": time.strftime("%Y-%m-%d %H:%M:%S %z", time.localtime(time.time() - wall)),
            "variants_run": n_done - len(done),
            "workers": n_workers,
            "scheduler": scheduler or ("given client" if not own else "local cluster"),
            "chunks": len(chunks),
            "ticks": ticks,
            "wall_s": wall,
            "variant_ticks_per_s": vtps,
            "loop_ticks_per_s_per_worker": loop_tps,
            "efficiency": vtps / (n_workers * loop_tps) if loop_tps and math.isfinite(loop_tps) else math.nan,
            "connect_s": connect_s,
            "warm_up_s": warm_s,
            "warm_up": warm,
        }
    finally:
        if own:
            client.close()
            if cluster is not None:
                cluster.close()


# ================================================================================= figures and report


def draw(out, *, command: str = "") -> list[Path]:
    """Figures (PNG, SVG) and report.html of the sweep in ``out``, from its table."""
    from teleadapt.plots_sweep import sweep_figures
    from teleadapt.trace import atomic_write_text

    out = Path(out)
    meta = _read_json(out / "sweep.json")
    if meta is None or meta.get("format") != FORMAT:
        raise SweepError(f"{out}: no sweep here (no sweep.json)")
    if not (out / "results.parquet").is_file():
        if _parts(out):
            _rebuild(out, meta["keys"])
        else:
            raise SweepError(f"{out}: no results yet (no results.parquet)")
    rows = read_results(out)
    figs = sweep_figures(rows, meta, out / "figures")
    html = _page(out, rows, meta, figs, command)
    return [p for _, _, paths in figs for p in paths] + [atomic_write_text(out / "report.html", html)]


def redraw(out, *, command: str = "") -> list[Path]:
    """Redraw figures and report.html from ``DIR/results.parquet`` (``teleadapt sweep --redraw DIR``)."""
    return draw(out, command=command)


def _page(out: Path, rows: list[dict], meta: dict, figs, command: str) -> str:
    from teleadapt.report import _CSS, _e, _g, _img, _table_html

    spec = meta["spec"]
    c = meta["counts"]
    thr = meta.get("throughput") or {}
    keys = meta["keys"]
    parts = [f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>sweep {_e(spec['name'])}</title>"
             f"<meta name='viewport' content='width=device-width, initial-scale=1'><style>{_CSS}</style></head><body>"]
    parts.append(f"<h1>teleadapt sweep: {_e(spec['name'])}</h1>")
    if spec.get("description"):
        parts.append(f"<p>{_e(spec['description'])}</p>")
    parts.append("<nav><a href='#figures'>figures</a><a href='#problems'>unstable and failed</a>"
                 "<a href='#spec'>spec</a><a href='#software'>software</a></nav>")
    summary = [
        ("command", command or "teleadapt sweep"),
        ("written", time.strftime("%Y-%m-%d %H:%M:%S %z")),
        ("base scenario", spec["base"]),
        ("sample", f"{spec['sample']}" + (f", n = {spec['n']}, seed {spec['seed']}" if spec.get("n") else "")),
        ("varied", ", ".join(keys)),
        ("variants", f"{c['done']} of {c['total']} done ({meta['state']})"),
        ("status", f"{c['ok']} ok, {c['unstable']} unstable, {c['failed']} failed"),
        ("health", ", ".join(f"{c.get('health_' + h, 0)} {h}" for h in HEALTH)
         + " (degraded: ok but tracking error above 10 mm, steady force error above 5 %, or 1 s of contact "
           "without a steady force)"),
    ]
    if thr:
        summary.append(("throughput", f"{_g(thr.get('variant_ticks_per_s') or math.nan)} variant-ticks/s on "
                                      f"{thr.get('workers')} workers ({thr.get('scheduler')}), "
                                      f"{_g(thr.get('wall_s') or math.nan, 's')} for {thr.get('variants_run')} "
                                      "variants (last session)"))
    parts.append(_table_html(None, summary, num_from=99))
    parts.append("<h2 id='figures'>Figures</h2>")
    for caption, png, paths in figs:
        name = paths[0].relative_to(out).with_suffix("") if paths else ""
        parts.append(f"<figure>{_img(png, caption)}<figcaption>{_e(caption)} <span class='muted'>"
                     f"({_e(name)}.png / .svg)</span></figcaption></figure>")
    bad = [r for r in rows if r["status"] != "ok"]
    parts.append(f"<h2 id='problems'>Unstable and failed variants ({len(bad)})</h2>")
    if bad:
        head = ["index", *keys, "status", "diverged at [s]", "message"]
        body = [[str(r["index"]), *[_cell(r.get(k)) for k in keys], r["status"],
                 _g(r.get("diverged_at_s", math.nan)), r.get("message") or ""] for r in bad[:200]]
        parts.append(_table_html(head, body, num_from=1))
        if len(bad) > 200:
            parts.append(f"<p class='muted'>First 200 of {len(bad)}; results.csv has them all.</p>")
    parts.append("<h2 id='spec'>Spec</h2><p>The resolved spec (<code>spec.toml</code>; rerun with "
                 "<code>teleadapt sweep DIR/spec.toml --out NEW</code> where its base is reachable):</p>")
    spec_text = (out / "spec.toml").read_text() if (out / "spec.toml").is_file() else json.dumps(spec, indent=2)
    parts.append(f"<pre>{_e(spec_text)}</pre>")
    parts.append("<h2 id='software'>Software</h2>")
    parts.append(_table_html(["software", "version"], list(meta.get("versions", {}).items()), num_from=99))
    parts.append("</body></html>")
    return "\n".join(parts)


def _cell(v) -> str:
    from teleadapt.report import _g

    if isinstance(v, float):
        return _g(v)
    return str(v)


# ================================================================================= CLI


class _Display:
    """A rich progress bar: variants done, failed, unstable, ETA, variant-ticks/s."""

    def __init__(self, console, title: str):
        self.console = console
        self.title = title
        self.progress = None
        self.task = None

    def __call__(self, e: Event) -> None:
        from rich.progress import (BarColumn, MofNCompleteColumn, Progress, SpinnerColumn, TextColumn,
                                   TimeElapsedColumn, TimeRemainingColumn)

        if e.kind == "start":
            self.progress = Progress(SpinnerColumn(), TextColumn("[bold]{task.description}"), BarColumn(),
                                     MofNCompleteColumn(), TextColumn("[red]{task.fields[failed]} failed"),
                                     TextColumn("[yellow]{task.fields[unstable]} unstable"),
                                     TextColumn("{task.fields[rate]}"), TimeElapsedColumn(), TextColumn("ETA"),
                                     TimeRemainingColumn(), console=self.console, transient=False)
            self.progress.start()
            self.task = self.progress.add_task(f"{self.title}: starting workers", total=e.total, completed=e.done,
                                               failed=e.failed, unstable=e.unstable, rate="")
            self.base_done = e.done
        elif self.progress is None:
            return
        elif e.kind == "warm":
            self.progress.reset(self.task, total=e.total, completed=e.done)
            self.progress.update(self.task, description=self.title)
            self.progress.console.print(e.message, markup=False, highlight=False)
        elif e.kind in ("chunk", "end"):
            rate = (f"{e.variant_ticks_per_s:,.0f} variant-ticks/s" if math.isfinite(e.variant_ticks_per_s) else "")
            self.progress.update(self.task, completed=e.done, failed=e.failed, unstable=e.unstable, rate=rate)
            if e.kind == "end":
                self.close()

    def close(self) -> None:
        if self.progress is not None:
            self.progress.stop()
            self.progress = None


def register(app, console) -> None:
    """Add ``teleadapt sweep`` and ``teleadapt sweeps`` to the CLI (called by :mod:`teleadapt.cli`)."""

    @app.command(name="sweep", help=(
        "Run many variants of a scenario on Dask (a local cluster, or --scheduler ADDRESS): one row of metrics "
        "per variant in DIR/results.parquet and results.csv, sweep.json, heat maps, the stability map and "
        "report.html (docs/sweeps.md).\n\nSPEC: an embedded spec (teleadapt sweeps) or a TOML file. Exit status "
        "0 when every variant ran (whatever its status), 1 when some did not, 2 on a bad spec or variant "
        "(nothing runs) or an --out that holds something else."))
    def sweep_cmd(
        spec: Annotated[str | None, typer.Argument(help="Embedded spec name or sweep TOML file.")] = None,
        out: Annotated[Path | None, typer.Option("--out", "-o", file_okay=False,
                                                 help="Output folder (default teleadapt-out/sweep-NAME).")] = None,
        workers: Annotated[int | None, typer.Option("--workers", "-w", min=1,
                                                    help="Local worker processes (default: one per CPU).")] = None,
        scheduler: Annotated[str | None, typer.Option("--scheduler", help="Address of an existing Dask "
                                                      "scheduler, tcp://HOST:PORT.")] = None,
        resume: Annotated[bool, typer.Option("--resume", help="Continue the sweep in --out: run only the "
                                                              "variants not in its table.")] = False,
        force: Annotated[bool, typer.Option("--force", help="Start over in an --out that holds an earlier "
                                                            "sweep.")] = False,
        redraw_dir: Annotated[Path | None, typer.Option("--redraw", file_okay=False,
                                                        help="Run nothing: redraw the figures and report of the "
                                                             "sweep in this folder.")] = None,
        quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar, no summary.")] = False,
        sets: Annotated[list[str] | None, typer.Option("--set", help="Add KEY=VALUE to the spec's [set] (dotted "
                                                       "keys, TOML values), e.g. --set channel.passivity=tdpa.")] = None,
    ) -> None:
        """Run a sweep (the command's help is above)."""
        if redraw_dir is not None:
            try:
                paths = redraw(redraw_dir, command=f"teleadapt sweep --redraw {redraw_dir}")
            except SweepError as e:
                typer.echo(f"error: {e}", err=True)
                raise typer.Exit(2) from None
            if not quiet:
                console.print(f"redrew {len(paths)} files in {redraw_dir}; open {Path(redraw_dir) / 'report.html'}",
                              markup=False, highlight=False)
            return
        if spec is None:
            typer.echo("error: give a SPEC (teleadapt sweeps lists the embedded ones) or --redraw DIR", err=True)
            raise typer.Exit(2)
        from teleadapt.scenario import ScenarioError

        try:
            if sets:
                from teleadapt.cli import _parse_sets

                s, folder = load_spec(spec)
                s = s.model_copy(update={"set": {**s.set, **_parse_sets(sets)}})
                p = plan(s, folder=folder)
            else:
                p = plan(spec)
        except (SweepError, ScenarioError) as e:
            typer.echo(f"error: {e}", err=True)
            raise typer.Exit(2) from None
        out = out or Path("teleadapt-out") / f"sweep-{p.spec.name}"
        cmd = " ".join(["teleadapt sweep", spec, f"--out {out}"] + ([f"--workers {workers}"] if workers else [])
                       + ([f"--scheduler {scheduler}"] if scheduler else []) + (["--resume"] if resume else [])
                       + [f"--set '{x}'" for x in sets or []])
        display = None if quiet else _Display(console, p.spec.name)
        try:
            result = run_sweep(p, out, workers=workers, scheduler=scheduler, resume=resume, force=force,
                               on_event=display, command=cmd)
        except SweepError as e:
            if display:
                display.close()
            typer.echo(f"error: {e}", err=True)
            raise typer.Exit(2) from None
        finally:
            if display:
                display.close()
        c = result.counts
        if not quiet:
            thr = result.summary.get("throughput") or {}
            vt = thr.get("variant_ticks_per_s")
            console.print(f"{c['done']} of {c['total']} variants: {c['ok']} ok, {c['unstable']} unstable, "
                          f"{c['failed']} failed" + (f"; {vt:,.0f} variant-ticks/s on {thr.get('workers')} workers"
                                                     if vt else "")
                          + f". Wrote {out}; open {out / 'report.html'}", markup=False, highlight=False)
        if c["done"] < c["total"]:
            raise typer.Exit(1)

    @app.command(name="sweeps")
    def sweeps_cmd() -> None:
        """List the embedded sweep specs (teleadapt sweep NAME)."""
        from rich.table import Table

        t = Table(title="Embedded sweep specs (teleadapt sweep NAME --out DIR)")
        t.add_column("name", style="bold")
        t.add_column("variants", justify="right")
        t.add_column("description")
        for name, desc in list_specs().items():
            spec, _ = load_spec(name)
            n = spec.n if spec.sample != "grid" else len(sample_variants(spec, None)) if not spec.grids else sum(
                _group_sizes(spec))
            t.add_row(name, str(n), desc)
        console.print(t)


def _group_sizes(spec: SweepSpec) -> list[int]:
    g = _group_of(spec) or []
    return [g.count(i) for i in range(len(spec.grids or []))]
