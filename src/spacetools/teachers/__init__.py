"""Teachers and trace collection: the scripted and API universal teachers, IRL-teacher and mock-robot traces,
and the teaching set (TRL / ShareGPT exports with a data card). Names load lazily (no Ray or torch on import).
"""

from __future__ import annotations

from .._lazy import lazy_exports

_EXPORTS = {
    "ScriptedTeacher": "scripted", "parse_question": "scripted", "find_marks": "scripted",
    "APITeacher": "api", "make_api_teacher": "api", "TEACHER_INSTRUCTIONS": "api",
    "collect": "collect", "mix": "collect", "export_teaching_set": "collect", "read_kept": "collect",
    "to_trl": "collect", "to_sharegpt": "collect",
    "make_robot_tasks": "mock_robot", "robot_success": "mock_robot", "MockRobotEngine": "mock_robot",
    "collect_universal": "runs", "collect_irl": "runs", "collect_robot": "runs", "make_teaching_set": "runs",
    "evaluate_teacher": "runs", "build_teacher": "runs",
}
#: Policies other code may load by name (evaluation: ``POLICIES["scripted_teacher"](seed=0)``).
POLICIES = {"scripted_teacher": "spacetools.teachers.scripted:ScriptedTeacher"}

__all__ = sorted(_EXPORTS) + ["POLICIES", "load_policy"]
__getattr__ = lazy_exports(__name__, _EXPORTS)


def load_policy(name: str, **kwargs):
    """A teacher policy by its name (``scripted_teacher``), built with ``kwargs``."""
    import importlib

    if name not in POLICIES:
        raise KeyError(f"unknown teacher policy {name!r}; expected one of {sorted(POLICIES)}")
    module, _, attribute = POLICIES[name].partition(":")
    return getattr(importlib.import_module(module), attribute)(**kwargs)
