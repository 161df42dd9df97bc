"""Reward routing per task type, the format term, and the Tool NIRL reward."""

from __future__ import annotations

import pytest

from spacetools.train.rewards import RewardConfig, calls_match, nirl_reward, task_reward

SQUARE = [[0.4, 0.4], [0.6, 0.4], [0.6, 0.6], [0.4, 0.6]]


@pytest.mark.parametrize(("task_type", "text", "truth", "expected"), [
    ("yes_no", "<think>x</think><answer>Yes</answer>", {"answer": "yes"}, 1.0),
    ("yes_no", "<answer>no</answer>", {"answer": "yes"}, 0.0),
    ("multiple_choice", "<answer>(B)</answer>", {"answer": "B", "choices": ["A", "B"]}, 1.0),
    ("point", "<answer>[(0.5, 0.5)]</answer>", {"polygon": SQUARE}, 1.0),
    ("point", "<answer>[(0.9, 0.9)]</answer>", {"polygon": SQUARE}, None),  # outside: NNDC below 1
    ("boxes", "<answer>[0.4, 0.4, 0.6, 0.6]</answer>", {"boxes": [[0.4, 0.4, 0.6, 0.6]]}, 1.0),
    ("yes_no", "Yes", {"answer": "yes"}, 0.0),  # no <answer> block: no reward
])
def test_task_reward_routes_by_type(task_type, text, truth, expected):
    result = task_reward(task_type, text, truth)
    if expected is None:
        assert 0.0 <= result.value < 1.0
    else:
        assert result.value == pytest.approx(expected)


def test_point_metric_and_format_weight_follow_the_profile():
    far = "<think>t</think><answer>[(0.7, 0.5)]</answer>"
    nndc = task_reward("point", far, {"polygon": SQUARE}, RewardConfig(point_metric="nndc", point_clip=False)).value
    binary = task_reward("point", far, {"polygon": SQUARE}, RewardConfig(point_metric="binary")).value
    assert binary == 0.0 and 0.0 < nndc < 1.0
    good = "<think>t</think><answer>yes</answer>"
    weighted = task_reward("yes_no", good, {"answer": "yes"}, RewardConfig(format_weight=0.3))
    assert weighted.value == pytest.approx(1.3) and weighted.accuracy == 1.0 and weighted.format == 1.0
    assert task_reward("yes_no", "<answer>yes</answer>", {"answer": "yes"}, RewardConfig(format_weight=0.3)).value == 1.0


def test_nirl_reward_needs_format_and_the_exact_call():
    reference = [{"name": "point1.detect_one", "arguments": {"image": 0, "obj_name": "red mug"}}]
    call = '<tool_call>{"name": "point1.detect_one", "arguments": {"image": 0, "obj_name": "red mug"}}</tool_call>'
    assert nirl_reward("<think>find</think>" + call, reference).value == 1.0
    assert nirl_reward(call, reference).value == 0.0  # no <think>: wrong format
    assert nirl_reward("<think>find</think>" + call.replace("red mug", "mug"), reference).value == 0.0
    assert nirl_reward("<think>find</think>" + call.replace("point1", "point2"), reference).value == 0.0
    assert nirl_reward("<think>find</think>" + call + call, reference).value == 0.0  # one call too many
    assert nirl_reward("<think>find</think>" + call + "<answer>x</answer>", reference).value == 0.0
    # the answer turn: the task reward
    assert nirl_reward("<answer>yes</answer>", [], "yes_no", {"answer": "yes"}).value == 1.0
    assert nirl_reward("<answer>no</answer>", [], "yes_no", {"answer": "yes"}).value == 0.0


def test_calls_match_ignores_key_order_but_not_values():
    from spacetools.agent.parsing import parse_turn

    calls = parse_turn('<tool_call>{"name": "sam2.segment_from_point", "arguments": {"x": 0.5, "y": 0.25, '
                       '"image": 0}}</tool_call>').calls
    assert calls_match(calls, [{"name": "sam2.segment_from_point", "arguments": {"image": 0, "y": 0.25, "x": 0.5}}])
    assert not calls_match(calls, [{"name": "sam2.segment_from_point", "arguments": {"image": 0, "y": 0.25,
                                                                                       "x": 0.51}}])


def test_tool_error_penalty_takes_the_share_of_failed_calls():
    from spacetools.agent import RolloutTask
    from spacetools.agent.trajectory import ToolCallRecord, Trajectory, Turn
    from spacetools.train.rewards import trajectory_reward

    task = RolloutTask.from_question("Is the mug left of the can?", [], "sys", task_type="yes_no",
                                     ground_truth={"answer": "yes"})
    calls = [ToolCallRecord("point1.detect_one", {}, error=failed) for failed in (True, False, False, False)]
    answer = "<answer>yes</answer>"
    trajectory = Trajectory("t", "q", turns=[Turn(0, "<tool_call>...</tool_call>", calls=calls), Turn(1, answer)],
                            final_text=answer)
    assert trajectory_reward(trajectory, task).value == 1.0  # the paper's reward: no penalty
    penalised = trajectory_reward(trajectory, task, RewardConfig(tool_error_penalty=0.4))
    assert penalised.value == pytest.approx(0.9) and penalised.accuracy == 1.0 and "25%" in penalised.reason
    silent = Trajectory("u", "q", turns=[Turn(0, answer)], final_text=answer)
    assert trajectory_reward(silent, task, RewardConfig(tool_error_penalty=0.4)).value == 1.0


def test_tool_success_bonus_takes_the_share_of_calls_that_ran():
    from spacetools.agent import RolloutTask
    from spacetools.agent.trajectory import ToolCallRecord, Trajectory, Turn
    from spacetools.train.rewards import trajectory_reward

    task = RolloutTask.from_question("Is the mug left of the can?", [], "sys", task_type="yes_no",
                                     ground_truth={"answer": "yes"})
    wrong = "<answer>no</answer>"

    def rollout(*failures):
        calls = [ToolCallRecord("point1.detect_one", {}, error=failed) for failed in failures]
        turns = [Turn(0, "<tool_call>...</tool_call>", calls=calls)] if calls else []
        return Trajectory("t", "q", turns=[*turns, Turn(len(turns), wrong)], final_text=wrong)

    config = RewardConfig(tool_error_penalty=0.5, tool_success_bonus=0.4)
    ran = trajectory_reward(rollout(False, False), task, config)
    assert ran.value == pytest.approx(0.4) and ran.accuracy == 0.0 and "100% of tool calls ran" in ran.reason
    assert trajectory_reward(rollout(True, False, False, False), task, config).value == pytest.approx(-0.125 + 0.3)
    assert trajectory_reward(rollout(True), task, config).value == pytest.approx(-0.5)  # nothing ran: no bonus
    assert trajectory_reward(rollout(), task, config).value == 0.0  # no calls: neither
    assert trajectory_reward(rollout(False), task, RewardConfig()).value == 0.0  # the paper's reward


def test_tool_success_bonus_can_require_an_answer_in_the_tasks_form():
    from spacetools.agent import RolloutTask
    from spacetools.agent.trajectory import ToolCallRecord, Trajectory, Turn
    from spacetools.train.rewards import trajectory_reward

    task = RolloutTask.from_question("Is the mug left of the can?", [], "sys", task_type="yes_no",
                                     ground_truth={"answer": "yes"})

    def rollout(final):
        call = Turn(0, "<tool_call>...</tool_call>", calls=[ToolCallRecord("point1.detect_one", {})])
        return Trajectory("t", "q", turns=[call, Turn(1, final)], final_text=final)

    point, wrong, right = "<answer>(0.41, 0.52)</answer>", "<answer>no</answer>", "<answer>yes</answer>"
    anyway = RewardConfig(tool_success_bonus=0.5)
    needs = RewardConfig(tool_success_bonus=0.5, tool_success_bonus_needs="answer")
    correct = RewardConfig(tool_success_bonus=0.5, tool_success_bonus_needs="correct")
    assert trajectory_reward(rollout(point), task, anyway).value == pytest.approx(0.5)
    assert trajectory_reward(rollout(wrong), task, anyway).value == pytest.approx(0.5)
    result = trajectory_reward(rollout(point), task, needs)
    assert result.value == 0.0 and not result.answered and "ran" not in result.reason
    assert trajectory_reward(rollout(wrong), task, needs).value == pytest.approx(0.5)  # a wrong yes/no is an answer
    assert trajectory_reward(rollout(right), task, needs).value == pytest.approx(1.5)
    # with "correct" only a right answer after a call earns the bonus: a wrong one scores as a direct guess does
    assert [trajectory_reward(rollout(a), task, correct).value for a in (point, wrong)] == [0.0, 0.0]
    assert trajectory_reward(rollout(right), task, correct).value == pytest.approx(1.5)


def test_a_bonus_that_needs_a_correct_answer_scales_with_a_point_answers_accuracy():
    from spacetools.agent import RolloutTask
    from spacetools.agent.trajectory import ToolCallRecord, Trajectory, Turn
    from spacetools.train.rewards import trajectory_reward

    square = [[0.4, 0.4], [0.6, 0.4], [0.6, 0.6], [0.4, 0.6]]
    task = RolloutTask.from_question("Point to the mug.", [], "sys", task_type="point",
                                     ground_truth={"polygon": square, "metric": "nndc"})

    def rollout(final, failed=False):
        call = Turn(0, "<tool_call>...</tool_call>",
                    calls=[ToolCallRecord("point1.detect_one", {}, error=failed)])
        return Trajectory("t", "q", turns=[call, Turn(1, final)], final_text=final)

    correct = RewardConfig(tool_success_bonus=0.5, tool_success_bonus_needs="correct")
    inside, near = rollout("<answer>(0.5, 0.5)</answer>"), rollout("<answer>(0.65, 0.5)</answer>")
    assert trajectory_reward(inside, task, correct).value == pytest.approx(1.5)
    partial = trajectory_reward(near, task, correct)
    assert 0.0 < partial.accuracy < 1.0 and partial.value == pytest.approx(1.5 * partial.accuracy)
    assert trajectory_reward(rollout("<answer>no</answer>"), task, correct).value == 0.0
    assert trajectory_reward(rollout("<answer>(0.5, 0.5)</answer>", failed=True), task, correct).value == 1.0


def test_an_unknown_bonus_condition_fails_naming_the_key():
    import yaml

    from spacetools.config import ConfigError, validate_profile

    with open("configs/default.yaml") as handle:
        mapping = yaml.safe_load(handle)
    mapping["phase1_irl"]["rewards"]["tool_success_bonus_needs"] = "always"
    with pytest.raises(ConfigError, match="tool_success_bonus_needs"):
        validate_profile(mapping)


def test_a_phase_sections_rewards_apply_to_its_stages_only(tmp_path):
    import yaml

    from spacetools.config import ConfigError, load_profile, validate_profile
    from spacetools.train.runner import stage_reward_config
    from spacetools.train.variants import get_variant

    mapping = yaml.safe_load(open("configs/default.yaml"))
    mapping["phase1_irl"]["rewards"] = {"tool_success_bonus": 0.25, "point_metric": "nsdh"}
    profile = validate_profile(mapping)
    phase1 = stage_reward_config(profile, get_variant("teacher_irl").stages[0])
    assert (phase1.tool_success_bonus, phase1.point_metric) == (0.25, "nsdh")
    assert phase1.tool_error_penalty == load_profile("configs/default.yaml").rewards.tool_error_penalty
    stage2 = stage_reward_config(profile, get_variant("dirl").stages[0])
    assert (stage2.tool_success_bonus, stage2.point_metric) == (0.0, "nndc")
    mapping["phase1_irl"]["rewards"] = {"tool_sucess_bonus": 0.25}
    with pytest.raises(ConfigError, match=r"phase1_irl: rewards\.tool_sucess_bonus: unknown key"):
        validate_profile(mapping)
    mapping["phase1_irl"]["rewards"] = {"tool_success_bonus": "half"}
    with pytest.raises(ConfigError, match=r"phase1_irl: rewards\.tool_success_bonus"):
        validate_profile(mapping)
