"""The teachers' collection runs: serve the tools, build the teacher and its system prompt, collect, mix.

One function per workflow rule (universal, IRL teacher, mock robot, teaching set) plus the scripted teacher's
evaluation as a policy; each serves the profile's tool config in-process and stops it at the end.
"""

from __future__ import annotations

import dataclasses
import logging
import os
from pathlib import Path
from typing import Any

__all__ = ["build_teacher", "collect_irl", "collect_robot", "collect_universal", "evaluate_teacher",
           "make_teaching_set"]

logger = logging.getLogger(__name__)


def _serve(config: Any, tools: list[str] | None = None):
    """The collection job's Toolshed: the workflow's shared one when its host runs, else served here."""
    from spacetools.toolshed import job_toolshed

    os.environ.setdefault("SPACETOOLS_RESULTS", "results")
    return job_toolshed(config, tools=tools)


def build_teacher(profile: Any, toolshed: Any = None, cache_dir: str | None = None):
    """The configured universal teacher: the scripted one, or an API model with the paper's extra instructions."""
    traces = profile.traces
    if traces.universal_teacher == "scripted":
        from spacetools.teachers.scripted import ScriptedTeacher

        return ScriptedTeacher(seed=traces.teacher_seed, slip_rate=traces.slip_rate), False
    from spacetools.teachers.api import make_api_teacher

    return make_api_teacher(traces.universal_teacher, traces.api_model, toolshed,
                            base_url=traces.api_base_url or None, cache_dir=cache_dir), True


def _rollout_config(profile: Any, max_new_tokens: int | None = None):
    from spacetools.agent.rollout import RolloutConfig

    return RolloutConfig(max_turns=profile.traces.max_turns,
                         max_new_tokens=max_new_tokens or profile.traces.max_new_tokens,
                         tool_timeout_s=profile.tools.call_timeout_s)


def collect_universal(profile: Any, records_path: str | Path, out_dir: str | Path, target: int | None = None,
                      tool_config: str | None = None, progress: bool = True) -> dict:
    """Universal-teacher traces on ``records_path`` (kept ones in ``out_dir/trajectories.jsonl``)."""
    from spacetools.agent.prompts import profile_system_prompt
    from spacetools.agent.rollout import RolloutEngine, RolloutTask
    from spacetools.benchmarks import read_records
    from spacetools.teachers.collect import collect, run_fingerprint

    records = read_records(records_path)
    root = str(Path(records_path).parent)
    toolshed = _serve(tool_config or profile.tools.config)
    try:
        teacher, native = build_teacher(profile, toolshed, cache_dir=str(Path(out_dir) / "api_cache"))
        system = profile_system_prompt(profile, toolshed, "stage2_irl")
        config = _rollout_config(profile)
        stats = collect(lambda writer: RolloutEngine(teacher, toolshed, config, writer=writer),
                        lambda chunk: [RolloutTask.from_record(r, system, root=root) for r in chunk],
                        records, out_dir, profile.traces,
                        profile.traces.universal_teacher_samples if target is None else target,
                        teacher="universal", progress=progress,
                        fingerprint=run_fingerprint(teacher=profile.traces.universal_teacher,
                                                    model=profile.traces.api_model, system_prompt=system,
                                                    records_path=str(records_path),
                                                    tools_path=tool_config or profile.tools.config))
    finally:
        toolshed.close()
    return stats


def collect_irl(profile: Any, checkpoint: str | Path, records_path: str | Path, out_dir: str | Path,
                target: int | None = None, tool_config: str | None = None, progress: bool = True) -> dict:
    """Traces of the phase-1 (pointing-only) IRL checkpoint, with phase 1's prompt and tools: greedy, or sampled at
    ``traces.irl_temperature`` (rejection sampling: only the correct attempts are kept)."""
    from spacetools.agent.policies import HFPolicy
    from spacetools.agent.prompts import profile_system_prompt
    from spacetools.agent.rollout import RolloutEngine, RolloutTask
    from spacetools.benchmarks import read_records
    from spacetools.teachers.collect import collect, run_fingerprint

    checkpoint = Path(checkpoint)
    if checkpoint.name == "config.json":
        checkpoint = checkpoint.parent
    phase = profile.phase1_irl
    tools = list(phase.tools) if phase is not None and phase.tools else None
    records = read_records(records_path)
    if phase is not None and phase.qa_types:  # the tasks the IRL teacher was trained on
        records = [record for record in records if record.qa_type in set(phase.qa_types)]
    root = str(Path(records_path).parent)
    max_new = phase.max_response_length if phase is not None else profile.traces.max_new_tokens
    temperature = float(profile.traces.irl_temperature)
    if temperature > 0:  # rejection sampling: sampled attempts, the correct ones kept
        import torch

        torch.manual_seed(profile.traces.teacher_seed)
    policy = HFPolicy.from_pretrained(str(checkpoint), max_new_tokens=max_new, batch_size=profile.traces.workers,
                                      do_sample=temperature > 0, temperature=temperature or 1.0)
    policy.name = "irl_teacher"
    toolshed = _serve(tool_config or profile.tools.config, tools)
    try:
        system = profile_system_prompt(profile, toolshed, "phase1_irl")
        config = _rollout_config(profile, max_new)
        if phase is not None:
            config.max_turns = phase.max_turns
        stats = collect(lambda writer: RolloutEngine(policy, toolshed, config, tools=tools, writer=writer),
                        lambda chunk: [RolloutTask.from_record(r, system, root=root) for r in chunk],
                        records, out_dir,
                        dataclasses.replace(profile.traces, max_attempts_factor=profile.traces.irl_attempts_factor),
                        profile.traces.irl_teacher_samples if target is None else target,
                        teacher="irl_teacher", progress=progress,
                        details={"decoding": f"sampled, T={temperature:g}" if temperature > 0 else "greedy"},
                        # the temperature only when sampling: greedy attempts made before the key existed still resume
                        fingerprint=run_fingerprint(teacher="irl_teacher", system_prompt=system,
                                                    **({"temperature": temperature} if temperature > 0 else {}),
                                                    records_path=str(records_path),
                                                    checkpoint_path=str(checkpoint / "model.safetensors"),
                                                    tools_path=tool_config or profile.tools.config))
    finally:
        toolshed.close()
    return stats


def collect_robot(profile: Any, split_dir: str | Path, out_dir: str | Path, target: int | None = None,
                  tool_config: str | None = None, progress: bool = True) -> dict:
    """Mock-robot pick / pick-and-place traces on the split's scenes."""
    from spacetools.agent.prompts import profile_system_prompt
    from spacetools.teachers.collect import collect, run_fingerprint
    from spacetools.teachers.mock_robot import (
        MockRobotEngine,
        make_robot_tasks,
        make_teacher,
        robot_success,
        robot_tool_config,
        rollout_tasks,
    )

    target = profile.traces.mock_robot_samples if target is None else target
    pool = make_robot_tasks(split_dir, int(target * profile.traces.max_attempts_factor) + 8,
                            seed=profile.traces.teacher_seed)
    by_id = {task["id"]: task for task in pool}

    class _Record:  # what collect() schedules on: id, qa_type, task_type, answer
        def __init__(self, task):
            self.id, self.qa_type, self.task_type, self.answer = task["id"], task["qa_type"], None, ""

    records = [_Record(task) for task in pool]
    toolshed = _serve(robot_tool_config(tool_config or profile.tools.config))
    try:
        teacher = make_teacher(seed=profile.traces.teacher_seed)
        system = profile_system_prompt(profile, toolshed, "stage2_irl")
        config = _rollout_config(profile)
        stats = collect(lambda writer: MockRobotEngine(teacher, toolshed, config, writer=writer),
                        lambda chunk: rollout_tasks([by_id[r.id] for r in chunk], system),
                        records, out_dir, profile.traces, target, success=robot_success, teacher="mock_robot",
                        progress=progress,
                        fingerprint=run_fingerprint(teacher="mock_robot", system_prompt=system,
                                                    split_path=str(Path(split_dir) / "records.parquet"),
                                                    tools_path=tool_config or profile.tools.config))
    finally:
        toolshed.close()
    return stats


def make_teaching_set(profile: Any, traces_dir: str | Path, out_dir: str | Path) -> dict:
    """Mix the three teachers' kept traces and write the teaching set with its data card."""
    import json

    from spacetools.teachers.collect import TEACHERS, export_teaching_set, mix, read_kept

    traces_dir = Path(traces_dir)
    sources, stats = {}, {}
    for teacher in TEACHERS:
        folder = traces_dir / teacher
        sources[teacher] = read_kept(folder) if (folder / "trajectories.jsonl").exists() else []
        if (folder / "collection.json").exists():
            stats[teacher] = json.loads((folder / "collection.json").read_text())
    traces = profile.traces
    chosen, info = mix(sources, traces.mix_ratio, traces.irl_teacher_samples,
                       traces.universal_teacher_samples + traces.mock_robot_samples, seed=traces.teacher_seed)
    if info["note"]:
        logger.warning("teaching set from %s: %s (mix %s)", traces_dir, info["note"], info["ratio_achieved"])
    return export_teaching_set(chosen, out_dir, info, stats, tool_images=traces.tool_images)


def evaluate_teacher(profile: Any, records_path: str | Path, out_dir: str | Path, split: str = "test",
                     max_per_task: int | None = None, tool_config: str | None = None) -> dict:
    """The scripted teacher as a policy through the evaluation (the offline "frontier model + Toolshed" row)."""
    import collections

    from spacetools.agent.prompts import profile_system_prompt
    from spacetools.agent.rollout import RolloutEngine, RolloutTask
    from spacetools.agent.trajectory import TrajectoryWriter
    from spacetools.benchmarks import read_records
    from spacetools.eval.evaluate import score_output, write_evaluation
    from spacetools.teachers.scripted import ScriptedTeacher

    records = read_records(records_path)
    limit = profile.eval.max_samples_per_task if max_per_task is None else max_per_task
    if limit:
        counts: collections.Counter = collections.Counter()
        chosen = []
        for record in records:
            if counts[record.qa_type] < limit:
                counts[record.qa_type] += 1
                chosen.append(record)
        records = chosen
    root = str(Path(records_path).parent)
    toolshed = _serve(tool_config or profile.tools.config)
    try:
        system = profile_system_prompt(profile, toolshed, "stage2_irl")
        from spacetools.agent.rollout import RolloutConfig

        engine = RolloutEngine(ScriptedTeacher(seed=profile.traces.teacher_seed, slip_rate=0.0), toolshed,
                               RolloutConfig(max_turns=profile.eval.max_turns, max_new_tokens=profile.eval.max_new_tokens,
                                             tool_timeout_s=profile.tools.call_timeout_s),
                               writer=TrajectoryWriter(out_dir))
        engine.run([RolloutTask.from_record(r, system, root=root) for r in records])
    finally:
        toolshed.close()
    from spacetools.agent.trajectory import read_trajectories

    by_id = {t.id: t for t in read_trajectories(out_dir)}
    samples = []
    for record in records:
        trajectory = by_id.get(record.id)
        sample = score_output(record, trajectory.final_text or "" if trajectory else "")
        if trajectory is not None:
            sample.update(tool_calls=trajectory.num_tool_calls, tool_errors=trajectory.num_tool_errors,
                          stop_reason=trajectory.stop_reason, turns=len(trajectory.turns))
        samples.append(sample)
    return write_evaluation(samples, out_dir, model="scripted_teacher", split=split, group="teacher",
                            extra={"policy": "scripted_teacher", "mode": "tools", "records": str(records_path)})
