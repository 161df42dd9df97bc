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
# Other code builds the teacher by name through the shared policy specs:
# ``spacetools.agent.policy_specs.make_policy("scripted_teacher", seed=0)``.

__all__ = sorted(_EXPORTS)
__getattr__ = lazy_exports(__name__, _EXPORTS)
