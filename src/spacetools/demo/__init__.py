"""The interactive web demo: watch a policy reason with Toolshed turn by turn, and browse recorded trajectories.

``spacetools demo`` serves a small FastAPI app and one static page (no front-end build, no CDN): runs stream as
server-sent events from the rollout loop's ``on_turn`` hook, recorded ``trajectories*.jsonl`` files are indexed
for the trace browser, and a side panel polls Toolshed's status. Names load lazily.
"""

from __future__ import annotations

from .._lazy import lazy_exports

_EXPORTS = {
    "DemoConfig": "server", "DemoServer": "server", "create_app": "server",
    "normalize_image": "images", "UploadError": "images",
    "PolicyRegistry": "policies", "PolicyUnavailable": "policies", "PointAndSegmentPolicy": "policies",
    "TraceIndex": "traces", "RunManager": "runs", "ToolshedHandle": "runs",
}

__all__ = ["DemoConfig", "DemoServer", "PointAndSegmentPolicy", "PolicyRegistry", "PolicyUnavailable",
           "RunManager", "ToolshedHandle", "TraceIndex", "UploadError", "create_app", "normalize_image"]

__getattr__ = lazy_exports(__name__, _EXPORTS)
