"""The rollout loop's ``on_turn`` hook (the demo streams with it): order, timing, real tool images, safety."""

from __future__ import annotations

from PIL import Image

from spacetools.agent.policies import ScriptedPolicy
from spacetools.agent.prompts import format_tool_call
from spacetools.agent.rollout import RolloutConfig, RolloutEngine, RolloutTask


def _task(question, **fields):
    return RolloutTask.from_question(question, [Image.new("RGB", (64, 48), (90, 120, 160))], "Use tools.", **fields)


def test_on_turn_sees_each_turn_in_order_and_the_scored_end():
    policy = ScriptedPolicy.from_turns({"q": ["I am not sure.", "<think>Looking again.</think>",
                                             "<think>It is.</think><answer>yes</answer>"]})
    seen = []

    def on_turn(trajectory, turn):
        seen.append((turn.index, len(trajectory.turns), turn.feedback is not None, trajectory.stop_reason,
                     trajectory.reward))

    engine = RolloutEngine(policy, None, RolloutConfig(max_turns=4), on_turn=on_turn)
    trajectory = engine.run([_task("q", task_type="yes_no", ground_truth={"answer": "yes"})])[0]
    assert seen == [(0, 1, True, "running", None), (1, 2, True, "running", None), (2, 3, False, "answer", 1.0)]
    assert trajectory.reward == 1.0


def test_a_failing_on_turn_never_ends_the_rollout():
    policy = ScriptedPolicy.from_turns({"q": ["<think>a</think>", "<answer>no</answer>"]})
    calls = []

    def on_turn(trajectory, turn):
        calls.append(turn.index)
        raise ValueError("observer bug")

    trajectory = RolloutEngine(policy, None, on_turn=on_turn).run([_task("q")])[0]
    assert calls == [0, 1] and trajectory.stop_reason == "answer" and trajectory.final_answer == "no"


def test_on_turn_gets_tool_outputs_and_images_before_the_next_generation(demo_toolshed):
    script = ["<think>point</think>" + format_tool_call("point1.detect_one", {"image": 0, "obj_name": "red box"}),
              "<think>segment</think>" + format_tool_call("sam2.segment_from_point", {"image": 0, "x": 0.5, "y": 0.5}),
              "<answer>(0.5, 0.5)</answer>"]
    policy = ScriptedPolicy.from_turns({"q": script})
    seen = []

    def on_turn(trajectory, turn):
        generations_so_far = len(policy.seen)
        seen.append((turn.index, [call.name for call in turn.calls], [len(call.images) for call in turn.calls],
                     generations_so_far))

    RolloutEngine(policy, demo_toolshed.get(), RolloutConfig(max_turns=4), on_turn=on_turn).run([_task("q")])
    assert seen == [(0, ["point1.detect_one"], [1], 1), (1, ["sam2.segment_from_point"], [1], 2), (2, [], [], 3)]
