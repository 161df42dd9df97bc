"""Collection on real served tools: resume after a kill, replay and re-score of kept traces, mixing, exports."""

from __future__ import annotations

import collections
import json
from pathlib import Path

import pytest

from spacetools.agent.trajectory import Trajectory, Turn
from spacetools.teachers.collect import collect

from .conftest import _tasks_for


def test_resume_after_a_kill_loses_nothing_and_repeats_nothing(collected):
    out, stats, records, before, _ = collected
    ids = [json.loads(line)["id"] for line in (out / "attempts" / "trajectories.jsonl").read_text().splitlines()]
    assert len(ids) == len(set(ids)) and "torn" not in ids
    assert set(before) <= set(ids) and len(ids) > len(before)
    assert stats["attempts"] == len(ids) and set(ids) <= {r.id for r in records}
    assert stats["kept"] > 0 and (out / "collection.json").exists()


def test_kept_traces_replay_through_the_parser_and_rescore_as_correct(collected, toolshed):
    from spacetools.agent.parsing import parse_turn
    from spacetools.rewards import score
    from spacetools.teachers.collect import read_kept, threshold_for
    from spacetools.teachers.scripted import ScriptedTeacher

    out, _, records, _, system = collected
    by_id = {r.id: r for r in records}
    kept = read_kept(out)
    assert kept and len({t.metadata["qa_type"] for t in kept}) >= 5
    specs = toolshed.specs()
    teacher = ScriptedTeacher(seed=0)
    for trajectory in kept:
        assert trajectory.system_prompt == system
        for turn in trajectory.turns[:-1]:
            parsed = parse_turn(turn.text, specs)
            assert parsed.calls and all(c.ok for c in parsed.calls) and parsed.answer is None
            assert [c.name for c in parsed.calls] == [c.name for c in turn.calls]
        last = parse_turn(trajectory.turns[-1].text, specs)
        assert last.answer is not None and not last.calls
        record = by_id[trajectory.id]
        value = score(record.task_type, trajectory.turns[-1].text, record.scoring_ground_truth()).value
        assert value >= threshold_for(record.task_type, type("C", (), {"reward_thresholds": {"boxes": 0.5, "pose": 0.5,
                                                                       "grasp": 0.4}, "reward_threshold": 1.0})) - 1e-9
        # stateless replay: every prefix of the stored conversation gives back the stored next turn
        messages = trajectory.to_messages()
        for position, message in enumerate(messages):
            if message["role"] == "assistant":
                assert teacher.generate([messages[:position]])[0] == message["content"]
    assert 2 <= sum(len(t.turns) for t in kept) / len(kept) <= 4


def test_exports_load_in_trl_and_match_sharegpt(collected, tmp_path):
    import datasets
    from trl.data_utils import is_conversational

    from spacetools.teachers.collect import export_teaching_set, mix, read_kept

    out, stats, *_ = collected
    kept = read_kept(out)
    chosen, info = mix({"universal": kept}, [1, 3], 10, 100)
    card = export_teaching_set(chosen, tmp_path, info, {"universal": stats})
    rows = datasets.load_dataset("json", data_files=str(tmp_path / "trl.jsonl"), split="train")
    assert len(rows) == len(kept) == card["conversations"]
    for row in rows:
        assert is_conversational(row)
        images = sum(p["type"] == "image" for m in row["messages"] for p in m["content"])
        assert images == len(row["images"]) and all(Path(p).exists() for p in row["images"])
        roles = [m["role"] for m in row["messages"]]
        assert roles[:2] == ["system", "user"] and roles[-1] == "assistant"
    sharegpt = json.loads((tmp_path / "sharegpt.json").read_text())
    info_file = json.loads((tmp_path / "dataset_info.json").read_text())
    tags = info_file["spacetools_teaching"]["tags"]
    for entry in sharegpt:
        turns = entry["conversations"]
        for k, turn in enumerate(turns):  # LLaMA-Factory: user/observation at even slots, assistant at odd ones
            allowed = (tags["user_tag"], tags["observation_tag"]) if k % 2 == 0 else (tags["assistant_tag"],)
            assert turn["from"] in allowed
        assert turns[-1]["from"] == "gpt"
        assert sum(t["value"].count("<image>") for t in turns) == len(entry["images"])
    assert card["tool_usage"] and sum(card["turns_per_trace"].values()) == len(kept)
    assert "| task |" in (tmp_path / "data_card.md").read_text()


def _trace(task, qa_type, answer, identifier):
    trajectory = Trajectory(id=identifier, question=f"q {identifier}", task_type=task, stop_reason="answer",
                            reward=1.0, final_answer=answer, metadata={"qa_type": qa_type})
    trajectory.turns = [Turn(index=0, text=f"<answer>{answer}</answer> {identifier}")]
    return trajectory


def test_the_mix_ratio_and_answer_balance_hold():
    from spacetools.teachers.collect import answer_class, balance, mix

    yes_no = [_trace("yes_no", "robospatial_configuration", "yes" if k % 4 else "no", f"c{k}") for k in range(40)]
    balanced = balance(yes_no, per_task=None)
    counts = {label: sum(answer_class(t) == label for t in balanced) for label in ("yes", "no")}
    assert counts == {"yes": 10, "no": 10}
    assert balance([t for t in yes_no if answer_class(t) == "yes"]) == []  # one class only: nothing to teach
    # a choice answered by its text ("left") is that choice's class, as the reward reads it, not a class "L" of its own
    choice = [_trace("multiple_choice", "cvbench_2d_relation", answer, f"m{k}")
              for k, answer in enumerate(["left"] * 6 + ["(B)"] * 2 + ["right"] * 2)]
    for trajectory in choice:
        trajectory.ground_truth = {"answer": "A", "choices": ["left", "right"]}
    assert [answer_class(t) for t in choice] == ["A"] * 6 + ["B"] * 4
    balanced = balance(choice, per_task=None)
    assert sorted(answer_class(t) for t in balanced) == ["A"] * 4 + ["B"] * 4
    universal = [_trace("point", f"task{k % 3}", "[(0.5, 0.5)]", f"u{k}") for k in range(90)]
    irl = [_trace("point", "task0", "[(0.5, 0.5)]", f"i{k}") for k in range(50)]
    robot = [_trace(None, "robot_pick", "done", f"r{k}") for k in range(6)]
    chosen, info = mix({"irl_teacher": irl, "universal": universal, "mock_robot": robot}, [1, 3], 40, 300)
    teachers = [t for t, _ in chosen]
    assert teachers.count("irl_teacher") * 3 == teachers.count("universal") + teachers.count("mock_robot")
    assert teachers.count("irl_teacher") == 32 and teachers.count("mock_robot") == 6  # (90 + 6) / 3 IRL traces
    spatial = [t.metadata["qa_type"] for name, t in chosen if name == "universal"]
    assert max(spatial.count(f"task{k}") for k in range(3)) - min(spatial.count(f"task{k}") for k in range(3)) <= 1
    chosen, info = mix({"universal": universal}, [1, 3], 40, 50)
    assert len(chosen) == 50 and info["irl_teacher"] == 0 and info["note"]


def test_mock_robot_tasks_use_the_robot_study_wording(split):
    import json

    from spacetools.robot_study.scripted import parse_instruction
    from spacetools.teachers.mock_robot import make_robot_tasks

    pool = make_robot_tasks(Path(split).parent, 12, seed=0)
    assert {t["qa_type"] for t in pool} == {"robot_pick", "robot_pick_and_place"}
    for task in pool:  # the study's parser reads every instruction back into its target, relation and anchor
        objects = {o["index"]: o["referring_expression"] for o in json.loads(Path(task["scene"]).read_text())["objects"]}
        parsed = parse_instruction(task["question"])
        assert parsed.target.phrase == objects[task["target"]], task["question"]
        assert parsed.relation == task["relation"]
        assert (parsed.reference.phrase if parsed.reference else None) == objects.get(task["anchor"])


def test_mock_robot_traces(split, toolshed, profile, tmp_path):
    import dataclasses

    from spacetools.agent.prompts import profile_system_prompt
    from spacetools.agent.rollout import RolloutConfig
    from spacetools.agent.trajectory import read_trajectories
    from spacetools.teachers.collect import collect, read_kept
    from spacetools.teachers.mock_robot import (
        MockRobotEngine,
        make_robot_tasks,
        make_teacher,
        robot_success,
        rollout_tasks,
    )

    pool = make_robot_tasks(Path(split).parent, 10, seed=0)
    by_id = {t["id"]: t for t in pool}
    records = [type("R", (), {"id": t["id"], "qa_type": t["qa_type"], "task_type": None, "answer": ""})()
               for t in pool]
    system = profile_system_prompt(profile, toolshed, "stage2_irl")
    assert "robot.execute_grasp" in system
    stats = collect(lambda writer: MockRobotEngine(make_teacher(), toolshed, RolloutConfig(max_turns=6), writer=writer),
                    lambda chunk: rollout_tasks([by_id[r.id] for r in chunk], system), records, tmp_path,
                    dataclasses.replace(profile.traces, max_attempts_factor=5.0), target=4, success=robot_success,
                    teacher="mock_robot", progress=False)
    attempts = read_trajectories(tmp_path / "attempts")
    assert stats["attempts"] == len(attempts) > 0
    for trajectory in attempts:  # the study's perceive-then-act pattern on the mock robot; only pointers may miss
        calls = [c for t in trajectory.turns for c in t.calls]
        assert [c.name for c in calls[:2]] == ["robot.capture_image", "robot.get_depth_with_pointcloud"]
        assert all(c.name.startswith(("point1.", "point2.")) for c in calls if c.error), \
            [(c.name, c.output_text[:80]) for c in calls if c.error]
        assert trajectory.stop_reason == "answer"
    for trajectory in read_kept(tmp_path):
        names = [c.name for t in trajectory.turns for c in t.calls]
        assert "robot.execute_grasp" in names and robot_success(trajectory)


TRAINED = Path("results/tools/models/point1/model.safetensors")
DEFAULT_TRAIN = Path("results/data_default/train/scenes")


@pytest.mark.slow
@pytest.mark.skipif(not (TRAINED.exists() and DEFAULT_TRAIN.exists()),
                    reason="needs the default profile's trained tool models and train split (results/)")
def test_a_known_easy_pick_is_kept_with_the_trained_tools(ray_cluster, profile, monkeypatch):
    """The easiest picks of the default train split succeed: a coloured, hand-sized target (mug, duck, lego)
    that the pointer names without a spatial qualifier, the most visible ones first."""
    import json

    from spacetools.agent.prompts import profile_system_prompt
    from spacetools.agent.rollout import RolloutConfig
    from spacetools.teachers.mock_robot import (
        MockRobotEngine,
        make_robot_tasks,
        make_teacher,
        robot_success,
        robot_tool_config,
        rollout_tasks,
    )
    from spacetools.toolshed import serve

    monkeypatch.setenv("SPACETOOLS_RESULTS", "results")
    pool = make_robot_tasks(DEFAULT_TRAIN.parent, 40, seed=0, place_fraction=0.0)

    def size(task):
        objects = {o["index"]: o for o in json.loads(Path(task["scene"]).read_text())["objects"]}
        target = objects[task["target"]]
        words = target["referring_expression"].split()
        plain = len(words) == 3 and words[-1] in ("mug", "duck", "lego")  # "the red mug": no size / side words
        return (plain, target["visible_pixels"])

    easy = sorted(pool, key=size, reverse=True)[:3]
    config = robot_tool_config("configs/tools/default.yaml")
    config["toolshed"]["name"] = "test-teachers-trained"
    shed = serve(config, detached=False, replace=True)
    try:
        system = profile_system_prompt(profile, shed, "stage2_irl")
        trajectories = MockRobotEngine(make_teacher(), shed, RolloutConfig(max_turns=6)).run(rollout_tasks(easy, system))
    finally:
        shed.stop()
    kept = [robot_success(t) for t in trajectories]
    assert sum(kept) >= 2, [(t.question, t.final_answer) for t in trajectories]


def test_a_correct_trace_whose_every_call_failed_is_not_kept():
    from spacetools.agent.trajectory import ToolCallRecord
    from spacetools.config import TracesConfig
    from spacetools.teachers.collect import keep

    def trace(*failures):
        trajectory = _trace("yes_no", "robospatial_configuration", "yes", "t")
        calls = [ToolCallRecord("point1.detect_one", {"image": 0, "item": "mug"}, error=failed,
                                error_kind="bad_arguments" if failed else None) for failed in failures]
        trajectory.turns = [Turn(index=0, text="<tool_call>...</tool_call>", calls=calls), *trajectory.turns]
        return trajectory

    config = TracesConfig()
    assert not keep(trace(True, True), config)  # a guess after errors: no tool use to teach
    assert keep(trace(True, False), config) and keep(trace(False), config)  # a retry that ran; a call that ran
    assert keep(_trace("yes_no", "robospatial_configuration", "yes", "d"), config)  # a direct answer
    assert keep(trace(True, True), TracesConfig(keep_failed_tool_use=True))
    wrong = trace(False)
    wrong.reward = 0.0
    assert not keep(wrong, config)


def test_a_task_the_teacher_never_solves_gives_its_share_to_the_others(split, profile, tmp_path):
    """Vacant never comes out right: after ``give_up_after_attempts`` tries it is given up, and RefSpatial location,
    which does, is collected up to the whole target (an equal share would have stopped it at half)."""
    import dataclasses

    from spacetools.agent.policies import ScriptedPolicy
    from spacetools.agent.rollout import RolloutConfig, RolloutEngine
    from spacetools.agent.trajectory import read_trajectories
    from spacetools.benchmarks import read_records

    records = [r for r in read_records(split) if r.qa_type in ("refspatial_location", "robospatial_vacant")]
    policy = ScriptedPolicy(lambda conversation: "<think>here</think><answer>[(0.5, 0.5)]</answer>")
    solved = lambda trajectory: trajectory.metadata["qa_type"] == "refspatial_location"  # noqa: E731

    def run(out, give_up):
        config = dataclasses.replace(profile.traces, workers=4, max_attempts_factor=3.0,
                                     give_up_after_attempts=give_up, reassign_unfilled_shares=False)
        stats = collect(lambda writer: RolloutEngine(policy, None, RolloutConfig(max_turns=1), writer=writer),
                        _tasks_for(split, "Answer."), records, out, config, target=10, success=solved,
                        progress=False)
        return stats, collections.Counter(t.metadata["qa_type"] for t in read_trajectories(out / "attempts"))

    even, even_tried = run(tmp_path / "even", 0)
    assert even["per_task"]["refspatial_location"]["kept"] == 5 and even["given_up"] == []
    moved, moved_tried = run(tmp_path / "moved", 3)
    assert moved["given_up"] == ["robospatial_vacant"] and moved["share"] == {"refspatial_location": 10,
                                                                              "robospatial_vacant": 0}
    assert moved["per_task"]["refspatial_location"]["kept"] == 10 and moved["kept"] == 10
    assert moved_tried["robospatial_vacant"] < even_tried["robospatial_vacant"]  # no attempts after giving up


def test_a_task_that_spends_its_attempts_short_of_its_share_leaves_the_rest_to_the_others(split, profile, tmp_path):
    """Vacant comes out right for about one record in five: it spends its attempts (twice its share of 4) with
    fewer than 4 kept. Reassigned, its unfilled share goes to RefSpatial location, which the teacher always
    solves; as fixed caps, location stops at its own 4. Each task's attempts stay within the factor times its
    share."""
    import dataclasses
    import zlib

    from spacetools.agent.policies import ScriptedPolicy
    from spacetools.agent.rollout import RolloutConfig, RolloutEngine
    from spacetools.agent.trajectory import read_trajectories
    from spacetools.benchmarks import read_records

    records = [r for r in read_records(split) if r.qa_type in ("refspatial_location", "robospatial_vacant")]
    policy = ScriptedPolicy(lambda conversation: "<think>here</think><answer>[(0.5, 0.5)]</answer>")

    def solved(trajectory):
        return (trajectory.metadata["qa_type"] == "refspatial_location"
                or zlib.crc32(str(trajectory.task_id).encode()) % 5 == 0)

    def run(out, reassign):
        config = dataclasses.replace(profile.traces, workers=4, max_attempts_factor=2.0, give_up_after_attempts=0,
                                     reassign_unfilled_shares=reassign)
        stats = collect(lambda writer: RolloutEngine(policy, None, RolloutConfig(max_turns=1), writer=writer),
                        _tasks_for(split, "Answer."), records, out, config, target=8, success=solved,
                        progress=False)
        return stats, collections.Counter(t.metadata["qa_type"] for t in read_trajectories(out / "attempts"))

    capped, _ = run(tmp_path / "capped", False)
    vacant = capped["per_task"]["robospatial_vacant"]
    assert vacant["attempts"] == 8 and vacant["kept"] < 4  # its budget spent short of its share
    assert capped["per_task"]["refspatial_location"]["kept"] == 4
    moved, tried = run(tmp_path / "moved", True)
    assert moved["per_task"]["robospatial_vacant"]["kept"] == vacant["kept"]
    assert moved["share"] == {"refspatial_location": 8 - vacant["kept"], "robospatial_vacant": vacant["kept"]}
    assert moved["per_task"]["refspatial_location"]["kept"] == 8 - vacant["kept"] and moved["kept"] == 8
    # each task within its own budget: twice its share (vacant's first, location's grown one)
    assert tried["robospatial_vacant"] == 8 and tried["refspatial_location"] <= 2 * (8 - vacant["kept"])
