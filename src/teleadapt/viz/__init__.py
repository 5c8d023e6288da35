"""The 3-D scene of a run and the live, human-in-the-loop session (paper fig. 7, sec. 5).

The geometry and the session logic are plain numpy and the compiled loop; only
:class:`ViewerApp` and :class:`LiveApp` need ``viser`` (``pip install viser (a teleadapt dependency)``),
and they import it when constructed.

>>> from teleadapt.viz import Replay, LiveSession
"""

import importlib

_WHERE = {
    **{n: "teleadapt.viz.live" for n in ("LiveApp", "LiveSession", "LiveSnapshot", "PacerStats", "RealtimePacer",
                                         "records_to_trace")},
}

__all__ = [
    "FORCE_SCALE",
    "OMNI_OFFSET",
    "ObjectBox",
    "Replay",
    "SceneFrame",
    "Segments",
    "ViewerApp",
    "arm_origins",
    "arm_segments",
    "force_arrow",
    "object_boxes",
    "polyline_segments",
    "segment_poses",
    "serve_trace",
    "tool_position",
    "LiveApp",
    "LiveSession",
    "LiveSnapshot",
    "PacerStats",
    "RealtimePacer",
    "records_to_trace",
]


def __getattr__(name):
    """Import the submodules on first use: ``teleadapt`` commands start without them."""
    mod = _WHERE.get(name, "teleadapt.viz.scene" if name in __all__ else None)
    if mod is None:
        raise AttributeError(f"module 'teleadapt.viz' has no attribute {name!r}")
    return getattr(importlib.import_module(mod), name)

