"""The episode runner: any policy drives the `robot` tool through the rollout loop; the simulator judges.

Episodes go through :class:`~spacetools.agent.RolloutEngine` unchanged. The environment's part (load the
scene before the model acts; read the physics and free the world after) lives in :class:`EpisodeToolshed`,
a thin proxy of the Toolshed client that hooks session creation and release, so the model's session holds
``$robot_world`` without the model loading anything. The model may call every served tool except the
environment's (``robot.load_scene`` / ``release_world`` / ``inspect_world``). Each judged trajectory is
appended (resumably) to ``<out>/episodes.jsonl`` (images under ``<out>/images/``) with its outcome in ``metadata["robot"]``.
"""

from __future__ import annotations

import asyncio
import copy
import dataclasses
import logging
import math
import time
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from spacetools.robot_study.judge import judge_episode
from spacetools.robot_study.tasks import Episode

__all__ = ["ENVIRONMENT_METHODS", "EpisodeToolshed", "EpisodeWriter", "RunnerConfig", "make_policy", "policy_tools", "run_episodes",
           "study_tool_config"]

logger = logging.getLogger(__name__)

ENVIRONMENT_METHODS = ("robot.load_scene", "robot.release_world", "robot.inspect_world")


@dataclasses.dataclass
class RunnerConfig:
    """Turn limits of an episode and how many run at once."""

    max_turns: int = 12
    max_new_tokens: int = 512
    concurrency: int = 1
    tool_timeout_s: float = 120.0
    prompt_style: str = "compact"


def study_tool_config(base: str | Path | dict = "configs/tools/default.yaml", name: str = "robot-study") -> dict:
    """The profile's tool config plus the simulated `robot` (one actor: worlds live in its memory)."""
    import yaml

    from spacetools.toolshed.config import expand_variables

    if isinstance(base, dict):
        raw = copy.deepcopy(base)
    else:
        raw = yaml.safe_load(expand_variables(Path(base).read_text()))
    raw.setdefault("toolshed", {})["name"] = name
    raw["tools"]["robot"] = {"class": "spacetools.tools.robot:Robot", "init": {"backend": "pybullet", "max_worlds": 8},
                             "num_actors": 1, "resources": {"num_cpus": 0}, "cache": False, "timeout_s": 120}
    return raw


def policy_tools(toolshed: Any) -> list[str]:
    """Every served ``tool.method`` a policy may call (all but the environment's robot methods)."""
    return [spec.name for spec in toolshed.select(None) if spec.name not in ENVIRONMENT_METHODS
            and not spec.name.startswith("mock_robot.")]


def _writer_class():
    from spacetools.agent.trajectory import TrajectoryWriter

    class _EpisodeWriter(TrajectoryWriter):
        FILENAME = "episodes.jsonl"

    return _EpisodeWriter


def EpisodeWriter(out_dir: str | Path):
    """A resumable :class:`~spacetools.agent.TrajectoryWriter` of ``<out_dir>/episodes.jsonl`` (+ ``images/``)."""
    return _writer_class()(out_dir)


class EpisodeToolshed:
    """A Toolshed proxy that sets up each rollout session's robot world and judges it on release.

    ``bind(episodes)`` maps each rollout task's first image (the object the engine passes to
    ``create_session``) to its episode; states read at release land in :attr:`states` by episode id.
    """

    def __init__(self, toolshed: Any):
        self._toolshed = toolshed
        self._by_image: dict[int, Episode] = {}
        self._sessions: dict[str, Episode] = {}
        self.states: dict[str, dict] = {}
        self.setup_errors: dict[str, str] = {}

    def __getattr__(self, name: str) -> Any:
        return getattr(self._toolshed, name)

    def bind(self, pairs: Iterable[tuple[Episode, Any]]) -> None:
        for episode, task in pairs:
            self._by_image[id(task.images[0])] = episode

    async def create_session(self, images: Iterable[Any] | None = None, session_id: str | None = None) -> str:
        images = list(images or [])
        session = await self._toolshed.create_session(images=images, session_id=session_id)
        episode = self._by_image.get(id(images[0])) if images else None
        if episode is None:
            return session
        self._sessions[session] = episode
        loaded = await self._toolshed.call("robot.load_scene", session=session, scene=episode.scene.to_dict())
        if loaded.error:
            self.setup_errors[episode.episode_id] = loaded.text
            logger.warning("episode %s: robot.load_scene failed: %s", episode.episode_id, loaded.text)
        return session

    async def release_session(self, session: str) -> bool:
        episode = self._sessions.pop(session, None)
        if episode is not None and episode.episode_id not in self.setup_errors:
            try:
                state = await self._toolshed.call("robot.inspect_world", session=session)
                if state.error:
                    self.setup_errors[episode.episode_id] = state.text
                else:
                    self.states[episode.episode_id] = await state.get_value_async()
            finally:
                await self._toolshed.call("robot.release_world", session=session)
        return await self._toolshed.release_session(session)


def make_policy(spec: str, toolshed: Any = None, tools: Sequence[str] | None = None) -> Any:
    """A policy from its profile name: ``scripted_teacher`` (here: the robot teacher) or any shared policy spec
    (:mod:`spacetools.agent.policy_specs`: ``checkpoint:<dir>`` / ``hf:<dir>``, ``openai:<model>``,
    ``anthropic:<model>``)."""
    from spacetools.agent.policy_specs import make_policy as make_shared

    return make_shared("scripted_robot_teacher" if spec == "scripted_teacher" else spec, toolshed=toolshed,
                       tools=tools, max_new_tokens=512)


def _system_prompt(toolshed: Any, tools: list[str], style: str) -> str:
    from spacetools.agent.prompts import build_system_prompt

    extra = ("You control a robot arm through the robot tools; its camera image is the user's image. Perceive "
             "with the vision tools, then act with robot.execute_grasp and robot.place_object_at_2d_location / "
             "place_object_at_3d_location. Answer inside <answer></answer> when the task is done.")
    return build_system_prompt("tools", toolshed, tool_names=tools, style=style, extra=extra)


def run_episodes(policy: Any, toolshed: Any, episodes: Sequence[Episode], out_dir: str | Path,
                 config: RunnerConfig | None = None, progress: bool = True) -> list[dict]:
    """Roll out and judge ``episodes`` with ``policy``; returns one result row per episode.

    Trajectories (with the outcome in ``metadata["robot"]``) are appended to ``<out_dir>/episodes.jsonl``; an episode already there is not run again (resume).
    """
    from spacetools.agent.rollout import RolloutConfig, RolloutEngine
    from spacetools.agent.trajectory import read_trajectories

    config = config or RunnerConfig()
    name = getattr(policy, "name", type(policy).__name__)
    writer = EpisodeWriter(out_dir)
    shed = EpisodeToolshed(toolshed)
    tools = policy_tools(toolshed)
    system_prompt = _system_prompt(toolshed, tools, config.prompt_style)
    rollout = RolloutConfig(max_turns=config.max_turns, max_new_tokens=config.max_new_tokens,
                            tool_timeout_s=config.tool_timeout_s, max_calls_per_turn=12, score=False)
    engine = RolloutEngine(policy, shed, rollout, tools=tools)
    rows: list[dict] = []
    done = {t.id: t for t in read_trajectories(writer.path)} if writer.done_ids else {}
    pending = []
    for episode in episodes:
        trajectory_id = f"{name}/{episode.episode_id}"
        if trajectory_id in done:
            rows.append(_row(name, episode, done[trajectory_id].metadata.get("robot", {})))
        else:
            pending.append(episode)
    bar = _progress(len(pending), f"robot study: {name}", progress)
    for start in range(0, len(pending), config.concurrency):
        chunk = pending[start:start + config.concurrency]
        tasks = []
        for episode in chunk:
            task = episode.rollout_task(system_prompt)
            task.id = f"{name}/{episode.episode_id}"
            tasks.append(task)
        shed.bind(zip(chunk, tasks))
        started = time.process_time()
        trajectories = engine.run(tasks)
        cpu = (time.process_time() - started) / max(1, len(chunk))
        for episode, trajectory in zip(chunk, trajectories):
            state = shed.states.pop(episode.episode_id, None)
            if state is None:
                reason = shed.setup_errors.pop(episode.episode_id, "no simulator state")
                outcome = {"picked": False, "placed": False, "points": 0, "max_points": episode.judge["points"],
                           "success": False, "failure": "tool_error", "failure_detail": f"environment: {reason}",
                           "ttfm_s": math.nan}
            else:
                outcome = judge_episode(episode, state, trajectory).to_dict()
                outcome["simulated_s"] = float(state.get("simulated_s", 0.0))
            outcome.update({"task_id": episode.task.task_id, "category": episode.task.category, "seed": episode.seed,
                            "instruction": episode.instruction, "turns": len(trajectory.turns),
                            "tool_calls": trajectory.num_tool_calls, "tool_errors": trajectory.num_tool_errors,
                            "stop_reason": trajectory.stop_reason, "wall_s": trajectory.timing.get("wall_s", math.nan),
                            "runner_cpu_s": cpu})
            trajectory.metadata["robot"] = outcome
            writer.write(trajectory)
            rows.append(_row(name, episode, outcome))
            bar.update(1)
            logger.info("%s %s: %s", name, episode.episode_id,
                        "success" if outcome["success"] else f"{outcome['points']}/{outcome['max_points']} "
                        f"({outcome['failure']}: {outcome['failure_detail'][:100]})")
    bar.close()
    return rows


def _row(policy: str, episode: Episode, outcome: dict) -> dict:
    row = {"policy": policy, "episode_id": episode.episode_id, "task_id": episode.task.task_id,
           "category": episode.task.category, "seed": episode.seed}
    row.update({k: v for k, v in outcome.items() if k not in row})
    return row


class _NoBar:
    def update(self, n: int = 1) -> None:
        pass

    def close(self) -> None:
        pass


def _progress(total: int, description: str, enabled: bool):
    if not enabled or total == 0:
        return _NoBar()
    from tqdm import tqdm

    return tqdm(total=total, desc=description, unit="episode")


def run_async(coroutine):  # pragma: no cover - convenience for notebooks
    return asyncio.run(coroutine)
