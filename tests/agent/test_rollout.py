"""The rollout engine on real Toolshed-served tools: concurrency, errors as messages, tool images, limits."""

from __future__ import annotations

import time

from PIL import Image

from spacetools.agent.policies import HFPolicy, ScriptedPolicy, assistant_turns, question_of
from spacetools.agent.prompts import build_system_prompt, format_tool_call
from spacetools.agent.rollout import NO_ACTION_FEEDBACK, RolloutConfig, RolloutEngine, RolloutTask

from .conftest import FAST_LATENCY_S, SLOW_LATENCY_S  # noqa: F401  (conftest constants)


def _call(name, **arguments):
    return format_tool_call(name, arguments)


def _tasks(questions, image, system_prompt="Use tools."):
    return [RolloutTask.from_question(q, [image], system_prompt, id=f"t{i}") for i, q in enumerate(questions)]


def test_slow_tool_delays_only_its_own_conversations(toolshed, scene_image):
    slow = [f"slow {k}" for k in range(4)]
    fast = [f"fast {k}" for k in range(12)]
    scripts = {q: ["<think>point</think>" + _call("slow_pointer.detect_one", image=0, obj_name="red box"),
                   "<think>got it</think><answer>(0.5, 0.5)</answer>"] for q in slow}
    scripts.update({q: ["<think>point</think>" + _call("point1.detect_one", image=0, obj_name="blue box"),
                        "<think>segment</think>" + _call("sam2.segment_from_point", image=0, x=0.4, y=0.5),
                        "<think>done</think><answer>(0.4, 0.5)</answer>"] for q in fast})
    policy = ScriptedPolicy.from_turns(scripts, delay_s=0.01)
    engine = RolloutEngine(policy, toolshed, RolloutConfig(max_turns=4, batch_window_s=0.0))
    started = time.perf_counter()
    trajectories = engine.run(_tasks(slow + fast, scene_image))
    wall = time.perf_counter() - started

    assert [t.stop_reason for t in trajectories] == ["answer"] * 16
    print(f"16 conversations: wall {wall:.2f}s; fast conversations done by {max(t.timing['wall_s'] for t in trajectories[4:]):.2f}s;"
          f" slow ones from {min(t.timing['wall_s'] for t in trajectories[:4]):.2f}s;"
          f" sum of slow calls {sum(t.turns[0].calls[0].latency_s for t in trajectories[:4]):.2f}s;"
          f" generation batches {policy.calls}")
    assert all(not call.error for t in trajectories for turn in t.turns for call in turn.calls)
    slow_walls = [t.timing["wall_s"] for t in trajectories[:4]]
    fast_walls = [t.timing["wall_s"] for t in trajectories[4:]]
    slow_waits = [t.turns[0].calls[0].latency_s for t in trajectories[:4]]
    assert min(slow_waits) >= 0.9 * SLOW_LATENCY_S
    # Every fast conversation finished its two tool turns while the slow calls were still running.
    assert max(fast_walls) < min(slow_walls), (fast_walls, slow_walls)
    # A loop that serialised calls across conversations would need at least the sum of the slow calls.
    assert wall < 0.6 * sum(slow_waits), (wall, slow_waits)
    # Generation is batched: the first call saw all 16 conversations, and later ones grouped the fast ones.
    assert policy.calls[0] == 16 and len(policy.calls) < 16 * 3
    timing = trajectories[0].timing
    assert timing["tool_wait_s"] >= 0.9 * SLOW_LATENCY_S and timing["generation_s"] > 0
    assert toolshed.status()["sessions"]["count"] == 0  # one session per conversation, all released


def test_malformed_unknown_and_bad_calls_become_messages(toolshed, scene_image):
    first = ("<think>try</think>"
             '<tool_call>{"name": "point1.detect_one", "arguments": {"image": 0, "obj_name": "mug"</tool_call>'
             + _call("point7.detect_one", image=0, obj_name="mug")
             + _call("sam2.segment_from_point", image=0, x="left", y=0.5)
             + _call("sam2.segment_from_point", image=0, x=1.7, y=0.5)
             + _call("point1.detect_one", image=0, obj_name="mug"))
    policy = ScriptedPolicy.from_turns({"q": [first, "<think>ok</think><answer>yes</answer>"]})
    config = RolloutConfig(max_turns=3)
    task = RolloutTask.from_question("q", [scene_image], "s", id="bad", task_type="yes_no",
                                     ground_truth={"answer": "yes"})
    (trajectory,) = RolloutEngine(policy, toolshed, config).run([task])

    calls = trajectory.turns[0].calls
    assert [c.error for c in calls] == [True, True, True, True, False]
    assert calls[0].error_kind == "parse_error" and "not valid JSON" in calls[0].output_text
    assert calls[1].error_kind == "unknown_tool" and "unknown tool 'point7.detect_one'" in calls[1].output_text
    assert calls[2].error_kind == "bad_arguments" and "argument 'x' must be number" in calls[2].output_text
    assert calls[3].error_kind in ("tool_exception", "invalid_value") and "[0, 1]" in calls[3].output_text
    assert calls[4].output_text.startswith("Found 1 mug")
    seen = policy.seen[-1]  # the conversation the model continued at turn 1
    tool_texts = [m["content"][0]["text"] for m in seen if m["role"] == "tool"]
    assert len(tool_texts) == 5 and sum(t.startswith("Error:") for t in tool_texts) == 4
    assert trajectory.stop_reason == "answer" and trajectory.reward == 1.0


def test_tool_images_reach_the_next_generation(toolshed, scene_image):
    def respond(conversation):
        turn = assistant_turns(conversation)
        if turn == 0:
            return _call("point1.detect_one", image=0, obj_name="green box")
        if turn == 1:  # segment on the overlay the pointer returned (session image index 1)
            return _call("sam2.segment_from_point", image=1, x=0.5, y=0.5)
        return "<answer>(0.5, 0.5)</answer>"

    policy = ScriptedPolicy(respond)
    (trajectory,) = RolloutEngine(policy, toolshed, RolloutConfig(max_turns=4)).run(
        _tasks(["where?"], scene_image))
    pointer_call = trajectory.turns[0].calls[0]
    assert pointer_call.image_indices == [1] and len(pointer_call.images) == 1
    tool_message = next(m for m in policy.seen[1] if m["role"] == "tool")
    images = [item["image"] for item in tool_message["content"] if item["type"] == "image"]
    assert len(images) == 1 and isinstance(images[0], Image.Image) and images[0].size == scene_image.size
    assert not trajectory.turns[1].calls[0].error, trajectory.turns[1].calls[0].output_text
    # With images off, the text still comes back but no image items are appended.
    policy_off = ScriptedPolicy(respond)
    RolloutEngine(policy_off, toolshed, RolloutConfig(max_turns=4, tool_images=False)).run(
        _tasks(["where?"], scene_image))
    assert all(item["type"] == "text" for m in policy_off.seen[1] if m["role"] == "tool" for item in m["content"])


def test_turn_limit_feedback_and_output_truncation(toolshed, scene_image):
    policy = ScriptedPolicy(lambda conversation: "I am not sure what to do.")
    (idle,) = RolloutEngine(policy, toolshed, RolloutConfig(max_turns=3)).run(_tasks(["q"], scene_image))
    assert idle.stop_reason == "max_turns" and len(idle.turns) == 3
    assert [t.feedback for t in idle.turns[:2]] == [NO_ACTION_FEEDBACK] * 2
    assert policy.seen[1][-1]["content"][0]["text"] == NO_ACTION_FEEDBACK

    looping = ScriptedPolicy(lambda c: _call("echo.echo", text="abc", repeat=400))
    (loop,) = RolloutEngine(looping, toolshed, RolloutConfig(max_turns=2, max_tool_output_chars=100)).run(
        _tasks(["q"], scene_image))
    assert loop.stop_reason == "max_turns" and len(loop.turns) == 2
    first = loop.turns[0].calls[0]
    assert first.truncated and len(first.output_text) < 200 and "1100 more characters" in first.output_text
    assert loop.turns[1].calls[0].error_kind == "turn_limit"  # calls of the last allowed turn are not run


def test_tiny_policy_generates_parses_and_executes(toolshed, scene_image, tiny_policy):
    model, processor = tiny_policy
    forced = _call("point1.detect_one", image=0, obj_name="red box")

    def prefix(conversation):  # a teacher prefix on the first turn only: the model continues after it
        return forced if assistant_turns(conversation) == 0 else None

    policy = HFPolicy(model, processor, prefix=prefix, max_new_tokens=12)
    system = build_system_prompt("tools", toolshed, tool_names=["point1", "sam2"])
    tasks = [RolloutTask.from_question(f"Where is the red box? ({k})", [scene_image], system, id=f"h{k}")
             for k in range(2)]
    config = RolloutConfig(max_turns=3, max_new_tokens=12)
    trajectories = RolloutEngine(policy, toolshed, config, tools=["point1", "sam2"]).run(tasks)
    for trajectory in trajectories:
        first = trajectory.turns[0]
        assert first.text.startswith(forced) and first.num_tokens and first.num_tokens <= 12
        assert first.calls[0].name == "point1.detect_one" and first.calls[0].output_text.startswith("Found 1")
        assert trajectory.stop_reason in ("max_turns", "answer") and len(trajectory.turns) <= 3
    # The second generation encoded the question image and the pointer's overlay.
    assert policy.images_seen[:2] == [1, 1] and policy.images_seen[2:4] == [2, 2]

    free = HFPolicy(model, processor, max_new_tokens=8)  # random init: malformed text, loop ends at T_max
    (trajectory,) = RolloutEngine(free, toolshed, RolloutConfig(max_turns=2, max_new_tokens=8)).run(
        [RolloutTask.from_question("Where?", [scene_image], system, id="free")])
    assert len(trajectory.turns) <= 2 and trajectory.stop_reason in ("max_turns", "answer", "no_action")
    assert all(turn.num_tokens <= 8 for turn in trajectory.turns)


def test_a_prompt_over_the_context_limit_stops_only_its_conversation(toolshed, scene_image, tiny_policy):
    model, processor = tiny_policy
    system = build_system_prompt("tools", toolshed, tool_names=["echo"])
    repeats = {"long": 400, "short": 1}

    def prefix(conversation):  # every turn starts with a forced echo call: a long output for one conversation
        return _call("echo.echo", text="abc", repeat=repeats["long" if "long" in question_of(conversation) else "short"])

    tasks = [RolloutTask.from_question(f"Say it ({name}).", [scene_image], system, id=name) for name in repeats]
    policy = HFPolicy(model, processor, prefix=prefix, max_new_tokens=8)
    first = policy.count_tokens(tasks[0].messages)
    assert policy.max_context_tokens == model.config.text_config.max_position_embeddings - 8  # "auto"
    policy.max_context_tokens = first + 250
    long, short = RolloutEngine(policy, toolshed, RolloutConfig(max_turns=3, max_new_tokens=8),
                                tools=["echo"]).run(tasks)
    assert long.stop_reason == "context_limit" and len(long.turns) == 1 and long.turns[0].calls[0].output_text
    assert long.metadata["context_tokens"] > first + 250
    assert short.stop_reason == "max_turns" and len(short.turns) == 3  # its prompts stayed under the limit


def test_tool_free_loop_and_parallel_calls(toolshed, scene_image):
    policy = ScriptedPolicy(lambda c: "<think>It is left.</think><answer>yes</answer>")
    task = RolloutTask.from_question("Is it left?", [scene_image], build_system_prompt("cot"),
                                     task_type="yes_no", ground_truth={"answer": "no"})
    (trajectory,) = RolloutEngine(policy).run([task])
    assert trajectory.stop_reason == "answer" and trajectory.reward == 0.0 and trajectory.final_answer == "yes"

    def respond(conversation):
        if assistant_turns(conversation) == 0:
            return "".join(_call("slow_pointer.detect_one", image=0, obj_name=f"obj {k}") for k in range(3))
        return "<answer>done</answer>"

    started = time.perf_counter()
    (parallel,) = RolloutEngine(ScriptedPolicy(respond), toolshed, RolloutConfig(parallel_calls=True)).run(
        _tasks([question_of([{"role": "user", "content": "p"}])], scene_image))
    assert len(parallel.turns[0].calls) == 3
    assert time.perf_counter() - started < 2.5 * SLOW_LATENCY_S  # three slow calls at once, not in a row
