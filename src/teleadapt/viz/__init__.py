"""The 3-D scene of a run and the live, human-in-the-loop session (paper fig. 7, sec. 5).

The geometry and the session logic are plain numpy and the compiled loop; only
:class:`ViewerApp` and :class:`LiveApp` need ``viser`` (``pip install viser (a teleadapt dependency)``),
and they import it when constructed.

>>> from teleadapt.viz import Replay, LiveSession
"""

from teleadapt.viz.live import LiveApp, LiveSession, LiveSnapshot, PacerStats, RealtimePacer, records_to_trace
from teleadapt.viz.scene import (
    FORCE_SCALE,
    OMNI_OFFSET,
    ObjectBox,
    Replay,
    SceneFrame,
    Segments,
    ViewerApp,
    arm_origins,
    arm_segments,
    force_arrow,
    object_boxes,
    polyline_segments,
    segment_poses,
    serve_trace,
    tool_position,
)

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
