"""The rollout engine: the paper's Algorithm 1 for many conversations at once, on one asyncio event loop.

Conversations waiting for the model are generated together (one batched call to a local policy, running in a
worker thread so tools keep going meanwhile; per-conversation calls for ``concurrent`` API policies). Each
conversation's tool calls go to Toolshed as soon as its turn is parsed, so a slow call delays only its own
conversation. Calls within one turn run in order by default (a later call may use a ``$variable`` an earlier
one stored), as in Algorithm 1; ``parallel_calls=True`` runs them together. One Toolshed session per
conversation, released at the end; every rollout returns a :class:`~spacetools.agent.trajectory.Trajectory`.
"""

from __future__ import annotations

import asyncio
import collections
import dataclasses
import inspect
import logging
import threading
import time
import uuid
from collections.abc import Callable, Iterable, Sequence
from typing import Any

from spacetools.agent.parsing import ParsedTurn, ToolCall, parse_turn
from spacetools.agent.policies import CONTEXT_LIMIT, PolicyOutput, as_output
from spacetools.agent.trajectory import ToolCallRecord, Trajectory, TrajectoryWriter, Turn

__all__ = ["NO_ACTION_FEEDBACK", "RolloutConfig", "RolloutEngine", "RolloutTask", "run_rollouts"]

logger = logging.getLogger(__name__)

NO_ACTION_FEEDBACK = ("Your last response had neither a <tool_call> nor an <answer>. Call a tool, or give the "
                      "final answer inside <answer> ... </answer>.")


@dataclasses.dataclass
class RolloutConfig:
    """Limits and switches of the loop (the profile's ``max_turns`` / ``max_response_length`` map here)."""

    #: T_max: the most model responses per conversation.
    max_turns: int = 6
    #: Token limit of one response (passed to the policy).
    max_new_tokens: int = 256
    #: Character limit of one response for policies that do not count tokens (None: no limit).
    max_response_chars: int | None = None
    #: Tool output text beyond this many characters is cut (with a note saying so).
    max_tool_output_chars: int = 2000
    #: Append the images tools return (overlays, crops) to the conversation for the next generation.
    tool_images: bool = True
    max_tool_images_per_call: int = 2
    max_calls_per_turn: int = 8
    #: Run a turn's calls concurrently instead of in order.
    parallel_calls: bool = False
    tool_timeout_s: float | None = 60.0
    #: Check tool names and arguments against the schemas before sending (errors come back the same way).
    validate_calls: bool = True
    #: After a response without call or answer, tell the model so (True) or stop the rollout (False).
    feedback_without_action: bool = True
    #: Before a batched generation, wait up to this long (counted from the longest-waiting conversation) for
    #: more conversations to come back from their tools, unless all are ready; never longer than
    #: ``batch_window_fraction`` of the run's longest generation call, so a fast policy (a scripted teacher)
    #: waits ~0.
    batch_window_s: float = 1.0
    #: A fragment generated alone pays a whole decoding loop's per-step overhead (on 2 cores, 256 steps: 3 rows
    #: 5.7 s, 34 rows 25.8 s), so a tenth of a call spent gathering pays for itself when it merges two calls.
    batch_window_fraction: float = 0.1
    #: The most conversations per generation call (None: all that are waiting).
    max_batch_size: int | None = None
    #: Score the final answer with ``spacetools.rewards.score`` when the task has a type and ground truth.
    score: bool = True
    #: Images of the question go into the Toolshed session (index 0..n-1) so tools can reference them.
    session_images: bool = True

    @classmethod
    def from_profile(cls, section: dict, **overrides: Any) -> RolloutConfig:
        """From a profile stage section (``max_turns``, ``max_response_length`` / ``max_new_tokens``)."""
        values: dict[str, Any] = {}
        if "max_turns" in section:
            values["max_turns"] = int(section["max_turns"])
        for key in ("max_response_length", "max_new_tokens"):
            if key in section:
                values["max_new_tokens"] = int(section[key])
        values.update(overrides)
        return cls(**values)


@dataclasses.dataclass
class RolloutTask:
    """One conversation to roll out: its opening messages and what scores it."""

    messages: list[dict]
    id: str = ""
    task_type: str | None = None
    #: Ground truth as ``rewards.score`` takes it (masks decoded).
    ground_truth: Any = None
    #: Ground truth as stored in the trajectory (JSON; e.g. the record's RLE form). Defaults to ``ground_truth``.
    stored_ground_truth: Any = None
    #: Images for the Toolshed session; default: the image items of the first user turn.
    images: list | None = None
    image_paths: list[str] = dataclasses.field(default_factory=list)
    metadata: dict = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        if not self.id:
            self.id = uuid.uuid4().hex[:12]

    @property
    def question(self) -> str:
        from spacetools.agent.policies import question_of

        return question_of(self.messages)

    @property
    def system_prompt(self) -> str | None:
        if self.messages and self.messages[0].get("role") == "system":
            content = self.messages[0]["content"]
            return content if isinstance(content, str) else " ".join(i.get("text", "") for i in content)
        return None

    def session_images(self) -> list:
        if self.images is not None:
            return list(self.images)
        for message in self.messages:
            if message.get("role") == "user" and isinstance(message.get("content"), list):
                return [item["image"] for item in message["content"] if item.get("type") == "image"]
        return []

    @classmethod
    def from_question(cls, question: str, images: Sequence[Any] = (), system_prompt: str | None = None,
                      **fields: Any) -> RolloutTask:
        from spacetools.agent.prompts import build_messages

        loaded = [_load_image(image) for image in images]
        paths = [str(image) for image in images if isinstance(image, str)]
        return cls(messages=build_messages(question, loaded, system_prompt), image_paths=paths, **fields)

    @classmethod
    def from_record(cls, record: Any, system_prompt: str | None = None, root: str | None = None,
                    suffix: str = "") -> RolloutTask:
        """From a :class:`spacetools.benchmarks.Record` (images opened relative to ``root``)."""
        from spacetools.agent.prompts import build_messages
        from spacetools.benchmarks import open_image

        images = [open_image(reference, root).convert("RGB") for reference in record.images]
        question = record.question + (("\n" + suffix) if suffix else "")
        import os

        paths = [str(p) if os.path.isabs(str(p)) or root is None else os.path.abspath(os.path.join(root, str(p)))
                 for p in record.images if not str(p).startswith("data:")]
        return cls(messages=build_messages(question, images, system_prompt), id=record.id,
                   task_type=record.task_type, ground_truth=record.scoring_ground_truth(),
                   stored_ground_truth=record.ground_truth, images=images,
                   image_paths=paths if len(paths) == len(images) else [],
                   metadata={"qa_type": record.qa_type, "data_source": record.data_source, "answer": record.answer,
                             "split": record.split, "scene_id": record.scene_id})


def _load_image(image: Any) -> Any:
    if isinstance(image, str):
        from PIL import Image

        return Image.open(image).convert("RGB")
    return image


def _to_pil(image: Any) -> Any:
    from PIL import Image

    if isinstance(image, Image.Image):
        return image.convert("RGB") if image.mode not in ("RGB", "L") else image
    import numpy as np

    array = np.asarray(image)
    if array.dtype != np.uint8:
        array = np.clip(array, 0, 255).astype(np.uint8)
    return Image.fromarray(array).convert("RGB")


@dataclasses.dataclass
class _Episode:
    task: RolloutTask
    trajectory: Trajectory
    messages: list[dict]
    session: str | None = None
    started: float = 0.0
    ready_since: float = 0.0
    done: bool = False


class RolloutEngine:
    """Runs rollouts of ``policy`` with tools served by ``toolshed`` (None: a tool-free loop).

    ``tools`` restricts the callable tools (names or ``tool.method``); calls to others become errors.
    ``writer`` (a :class:`TrajectoryWriter`) receives each trajectory as soon as it ends.
    ``on_turn(trajectory, turn)`` is called after each turn (its tool calls done; on the last turn, after
    scoring) on the loop's thread, e.g. to stream a rollout; an exception it raises is logged, never fatal.
    """

    def __init__(self, policy: Any, toolshed: Any = None, config: RolloutConfig | None = None,
                 tools: Iterable[str] | None = None, writer: TrajectoryWriter | None = None,
                 on_turn: Callable[[Trajectory, Turn], Any] | None = None):
        self.policy = policy
        self.toolshed = toolshed
        self.config = config or RolloutConfig()
        self.tools = list(tools) if tools is not None else None
        self.writer = writer
        self.on_turn = on_turn
        self._specs: dict | None = None
        #: Loop-level figures of the last run: wall, generation busy time, model idle while all wait on tools.
        self.stats: dict = {}
        self._longest_generation_s = 0.0

    # -------------------------------------------------------------- public
    def specs(self) -> dict:
        """The method specs the policy may call (``{"tool.method": MethodSpec}``)."""
        if self._specs is None:
            if self.toolshed is None:
                self._specs = {}
            else:
                self._specs = {spec.name: spec for spec in self.toolshed.select(self.tools)}
        return self._specs

    def run(self, tasks: Sequence[RolloutTask]) -> list[Trajectory]:
        """Synchronous :meth:`arun` (works inside a running event loop too, from a helper thread)."""
        self.specs()
        try:
            asyncio.get_running_loop()
        except RuntimeError:
            return asyncio.run(self.arun(tasks))
        result: list = []
        error: list = []

        def target() -> None:
            try:
                result.append(asyncio.run(self.arun(tasks)))
            except BaseException as exc:  # noqa: BLE001 (re-raised in the caller's thread)
                error.append(exc)

        thread = threading.Thread(target=target, name="rollout")
        thread.start()
        thread.join()
        if error:
            raise error[0]
        return result[0]

    async def arun(self, tasks: Sequence[RolloutTask]) -> list[Trajectory]:
        """Roll out every task; trajectories come back in task order. Tasks already in the writer are skipped."""
        if self.writer is not None:
            tasks = [task for task in tasks if task.id not in self.writer.done_ids]
        if self._specs is None:
            await asyncio.to_thread(self.specs)
        episodes = [self._episode(task) for task in tasks]
        self.stats = {"conversations": len(episodes), "generation_calls": 0, "generated_conversations": 0,
                      "generation_s": 0.0, "idle_waiting_on_tools_s": 0.0, "wall_s": 0.0}
        if not episodes:
            return []
        started = time.perf_counter()
        try:
            await self._open_sessions(episodes)
            await self._schedule(episodes)
        finally:
            await self._release_sessions(episodes)
            self.stats["wall_s"] = time.perf_counter() - started
        return [episode.trajectory for episode in episodes]

    # -------------------------------------------------------------- set-up
    def _episode(self, task: RolloutTask) -> _Episode:
        trajectory = Trajectory(
            id=task.id, question=task.question, system_prompt=task.system_prompt, image_paths=list(task.image_paths),
            task_id=task.id, task_type=task.task_type,
            ground_truth=task.stored_ground_truth if task.stored_ground_truth is not None else task.ground_truth,
            policy=getattr(self.policy, "name", type(self.policy).__name__), metadata=dict(task.metadata),
            images=[] if task.image_paths else [_to_pil(_load_image(i)) for i in task.session_images()])
        return _Episode(task, trajectory, [dict(m) for m in task.messages])

    async def _open_sessions(self, episodes: list[_Episode]) -> None:
        if self.toolshed is None:
            return
        started = time.perf_counter()
        sessions = await asyncio.gather(*[
            self.toolshed.create_session(images=[_load_image(i) for i in e.task.session_images()]
                                         if self.config.session_images else None)
            for e in episodes])
        for episode, session in zip(episodes, sessions):
            episode.session = session
            episode.trajectory.timing["session_open_s"] = time.perf_counter() - started

    async def _release_sessions(self, episodes: list[_Episode]) -> None:
        if self.toolshed is None:
            return
        open_sessions = [e.session for e in episodes if e.session is not None]
        results = await asyncio.gather(*[self.toolshed.release_session(s) for s in open_sessions],
                                       return_exceptions=True)
        for session, result in zip(open_sessions, results):
            if isinstance(result, BaseException):
                logger.warning("could not release Toolshed session %s: %s", session, result)

    # -------------------------------------------------------------- scheduling
    async def _schedule(self, episodes: list[_Episode]) -> None:
        ready: collections.deque[_Episode] = collections.deque()
        wake = asyncio.Event()
        active = len(episodes)
        background: set[asyncio.Task] = set()
        now = time.perf_counter()
        for episode in episodes:
            episode.started = episode.ready_since = now
            ready.append(episode)

        def requeue(episode: _Episode) -> None:
            nonlocal active
            if episode.done:
                active -= 1
            else:
                episode.ready_since = time.perf_counter()
                ready.append(episode)
            wake.set()

        def spawn(coroutine) -> None:
            task = asyncio.create_task(coroutine)
            background.add(task)
            task.add_done_callback(background.discard)

        concurrent = bool(getattr(self.policy, "concurrent", False))
        try:
            while active > 0:
                if not ready:
                    idle_since = time.perf_counter()
                    wake.clear()
                    await wake.wait()
                    if not concurrent:  # a batched model sits idle: every live conversation waits on a tool
                        self.stats["idle_waiting_on_tools_s"] += time.perf_counter() - idle_since
                    continue
                if concurrent:
                    while ready:
                        episode = ready.popleft()
                        spawn(self._step([episode], requeue))
                    continue
                window = min(self.config.batch_window_s, self.config.batch_window_fraction * self._longest_generation_s)
                deadline = min(episode.ready_since for episode in ready) + window
                while len(ready) < active and (remaining := deadline - time.perf_counter()) > 0:
                    wake.clear()
                    try:
                        await asyncio.wait_for(wake.wait(), remaining)
                    except asyncio.TimeoutError:
                        break
                limit = self.config.max_batch_size or len(ready)
                batch = [ready.popleft() for _ in range(min(limit, len(ready)))]
                await self._step(batch, requeue, spawn)
        finally:
            for task in list(background):
                task.cancel()

    async def _generate(self, conversations: list[list[dict]]) -> list[PolicyOutput]:
        generate = self.policy.generate
        if inspect.iscoroutinefunction(generate):
            outputs = await generate(conversations, max_new_tokens=self.config.max_new_tokens)
        else:
            outputs = await asyncio.to_thread(generate, conversations, max_new_tokens=self.config.max_new_tokens)
        if len(outputs) != len(conversations):
            raise RuntimeError(f"the policy returned {len(outputs)} responses for {len(conversations)} conversations")
        return [as_output(output) for output in outputs]

    async def _step(self, batch: list[_Episode], requeue, spawn=None) -> None:
        """Generate one response for each conversation of ``batch``, then hand each to its tool calls."""
        started = time.perf_counter()
        for episode in batch:
            episode.trajectory.timing["queue_s"] = episode.trajectory.timing.get("queue_s", 0.0) + \
                (started - episode.ready_since)
        try:
            outputs = await self._generate([episode.messages for episode in batch])
        except Exception as error:
            logger.exception("policy %s failed on a batch of %d", getattr(self.policy, "name", "?"), len(batch))
            for episode in batch:
                episode.trajectory.metadata["error"] = f"{type(error).__name__}: {error}"
                self._finish(episode, "error")
                requeue(episode)
            return
        elapsed = time.perf_counter() - started
        self.stats["generation_calls"] += 1
        self._longest_generation_s = max(self._longest_generation_s, elapsed)
        self.stats["generated_conversations"] += len(batch)
        self.stats["generation_s"] += elapsed
        for episode, output in zip(batch, outputs):
            coroutine = self._advance(episode, output, elapsed, requeue)
            if spawn is None:
                await coroutine
            else:
                spawn(coroutine)

    # -------------------------------------------------------------- one turn
    async def _advance(self, episode: _Episode, output: PolicyOutput, generation_s: float, requeue) -> None:
        try:
            await self._turn(episode, output, generation_s)
        except Exception as error:  # a bug in the loop must not hang the other conversations
            logger.exception("rollout %s failed", episode.task.id)
            episode.trajectory.metadata["error"] = f"{type(error).__name__}: {error}"
            self._finish(episode, "error")
        if self.on_turn is not None and episode.trajectory.turns:
            try:
                self.on_turn(episode.trajectory, episode.trajectory.turns[-1])
            except Exception:  # an observer must not end the rollout
                logger.exception("on_turn callback failed for rollout %s", episode.task.id)
        requeue(episode)

    async def _turn(self, episode: _Episode, output: PolicyOutput, generation_s: float) -> None:
        config = self.config
        if output.metadata.get(CONTEXT_LIMIT):  # the policy would not generate: the prompt exceeds its limit
            episode.trajectory.metadata["context_tokens"] = int(output.metadata[CONTEXT_LIMIT])
            self._finish(episode, "context_limit")
            return
        text = output.text
        if config.max_response_chars is not None and len(text) > config.max_response_chars:
            text = text[: config.max_response_chars]
        parsed = parse_turn(text, self.specs() if (config.validate_calls and self.toolshed is not None) else None)
        trajectory = episode.trajectory
        turn = Turn(index=len(trajectory.turns), text=text, think=parsed.think, answer=parsed.answer,
                    num_tokens=output.num_tokens, finished=output.finished, generation_s=generation_s)
        trajectory.turns.append(turn)
        trajectory.timing["generation_s"] = trajectory.timing.get("generation_s", 0.0) + generation_s
        calls = self._assign_ids(parsed, output, turn.index)
        assistant = {"role": "assistant", "content": text}
        if calls:
            assistant["calls"] = [{"id": c.id, "name": c.name, "arguments": c.arguments} for c in calls]
        episode.messages.append(assistant)

        if parsed.has_answer:
            self._finish(episode, "answer")
            return
        last_turn = len(trajectory.turns) >= config.max_turns
        if not calls:
            if last_turn or not config.feedback_without_action:
                self._finish(episode, "max_turns" if last_turn else "no_action")
                return
            turn.feedback = NO_ACTION_FEEDBACK
            episode.messages.append({"role": "user", "content": [{"type": "text", "text": NO_ACTION_FEEDBACK}]})
            return
        if last_turn:
            turn.calls = [ToolCallRecord(name=c.name, arguments=c.arguments, id=c.id, error=True,
                                         error_kind="turn_limit",
                                         output_text="Not executed: the turn limit was reached.") for c in calls]
            self._finish(episode, "max_turns")
            return
        started = time.perf_counter()
        turn.calls = await self._execute(episode, calls)
        turn.tool_wait_s = time.perf_counter() - started
        trajectory.timing["tool_wait_s"] = trajectory.timing.get("tool_wait_s", 0.0) + turn.tool_wait_s
        for record in turn.calls:
            content: list[dict] = [{"type": "text", "text": record.output_text}]
            content += [{"type": "image", "image": image} for image in record.images]
            episode.messages.append({"role": "tool", "name": record.name, "tool_call_id": record.id,
                                     "content": content})

    @staticmethod
    def _assign_ids(parsed: ParsedTurn, output: PolicyOutput, turn_index: int) -> list[ToolCall]:
        native = output.tool_calls or []
        for position, call in enumerate(parsed.calls):
            given = native[position].get("id") if position < len(native) else None
            call.id = given or f"call_{turn_index}_{position}"
        return parsed.calls

    async def _execute(self, episode: _Episode, calls: list[ToolCall]) -> list[ToolCallRecord]:
        limit = self.config.max_calls_per_turn

        async def run(position: int, call: ToolCall) -> ToolCallRecord:
            if position >= limit:
                return ToolCallRecord(call.name, call.arguments, call.id, error=True, error_kind="too_many_calls",
                                      output_text=f"Error: not executed: at most {limit} tool calls per turn.")
            if not call.ok:
                return ToolCallRecord(call.name, call.arguments, call.id, error=True, error_kind=call.error_kind,
                                      output_text=f"Error: {call.error}", metadata={"raw": call.raw})
            if self.toolshed is None:
                return ToolCallRecord(call.name, call.arguments, call.id, error=True, error_kind="no_tools",
                                      output_text="Error: no tools are available; answer directly.")
            return await self._call_tool(episode, call)

        if self.config.parallel_calls:
            return list(await asyncio.gather(*[run(i, c) for i, c in enumerate(calls)]))
        return [await run(i, c) for i, c in enumerate(calls)]

    async def _call_tool(self, episode: _Episode, call: ToolCall) -> ToolCallRecord:
        started = time.perf_counter()
        try:
            output = await self.toolshed.call_with(call.name, call.arguments, session=episode.session,
                                                   timeout_s=self.config.tool_timeout_s)
        except Exception as error:  # noqa: BLE001 (transport failures; Toolshed never raises for tool errors)
            latency = time.perf_counter() - started
            return ToolCallRecord(call.name, call.arguments, call.id, error=True, error_kind="transport",
                                  output_text=f"Error: the tool service failed: {type(error).__name__}: {error}",
                                  latency_s=latency)
        latency = time.perf_counter() - started
        text = output.render_text()
        limit = self.config.max_tool_output_chars
        truncated = len(text) > limit
        if truncated:
            text = text[:limit] + f"\n... [output truncated: {len(text) - limit} more characters]"
        images = []
        if self.config.tool_images and not output.error:
            images = [_to_pil(image) for image in output.images[: self.config.max_tool_images_per_call]]
        metadata = {k: v for k, v in output.metadata.items() if isinstance(v, (int, float, str, bool))}
        return ToolCallRecord(call.name, call.arguments, call.id, output_text=text, error=output.error,
                              error_kind=output.error_kind, image_indices=list(output.image_indices or []),
                              variables=dict(output.variables or {}), latency_s=latency, truncated=truncated,
                              metadata=metadata, images=images)

    # -------------------------------------------------------------- the end
    def _finish(self, episode: _Episode, reason: str) -> None:
        if episode.done:
            return
        episode.done = True
        trajectory = episode.trajectory
        trajectory.stop_reason = reason
        trajectory.timing["wall_s"] = time.perf_counter() - episode.started
        if trajectory.turns:
            answer_turn = next((t for t in reversed(trajectory.turns) if t.answer is not None), trajectory.turns[-1])
            trajectory.final_text = answer_turn.text
            trajectory.final_answer = answer_turn.answer
        task = episode.task
        if self.config.score and task.task_type and task.ground_truth is not None:
            from spacetools.rewards import score

            result = score(task.task_type, trajectory.final_text or "", task.ground_truth)
            trajectory.reward, trajectory.reward_reason = float(result.value), result.reason
        if self.writer is not None:
            try:
                self.writer.write(trajectory)
            except Exception:
                logger.exception("could not write trajectory %s", trajectory.id)


def run_rollouts(policy: Any, tasks: Sequence[RolloutTask], toolshed: Any = None,
                 config: RolloutConfig | None = None, **kwargs: Any) -> list[Trajectory]:
    """One call: build a :class:`RolloutEngine` and run ``tasks`` to the end."""
    return RolloutEngine(policy, toolshed, config, **kwargs).run(tasks)
