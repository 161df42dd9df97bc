"""The scripted teacher reads every task off its wording, finds BLINK marks, and plans from tool outputs alone."""

from __future__ import annotations

import math

from spacetools.benchmarks import open_image, read_records
from spacetools.teachers.scripted import Observation, ScriptedTeacher, find_marks, parse_question


def test_every_task_template_is_recognised(split):
    records = read_records(split)
    assert len({r.qa_type for r in records}) >= 9
    for record in records:
        question = parse_question(record.question)
        assert question is not None and question.task == record.qa_type, record.question
        assert question.objects or record.qa_type == "blink_depth"
        assert all(not name.startswith("the ") for name in question.objects)


def test_blink_marks_are_found_with_their_letters(split):
    from pathlib import Path

    records = [r for r in read_records(split) if r.qa_type == "blink_depth"]
    assert records
    for record in records:
        marks = find_marks(open_image(record.images[0], Path(split).parent))
        for letter in "AB":
            assert math.dist(marks[letter], record.metadata["points"][letter]) < 0.03


def test_the_teacher_is_stateless_and_never_sees_ground_truth():
    question = "Is the mug to the left of the red box in the image? Answer yes or no."
    conversation = [{"role": "system", "content": "s"}, {"role": "user", "content": [{"type": "text", "text": question}]}]
    teacher = ScriptedTeacher(seed=3, slip_rate=0.0)
    first = teacher.generate([conversation])[0]
    assert first == teacher.generate([list(conversation)])[0]  # same conversation, same turn
    assert '"obj_name": "mug"' in first and '"obj_name": "red box"' in first
    # Feed tool responses: the teacher's next turn follows what the tools said, not any answer key.
    replies = ["Detected 'mug' at (0.210, 0.500) (confidence 0.80).\nStored variables: $mug_detection ((0.21, 0.5)).",
               "Detected 'red box' at (0.700, 0.480) (confidence 0.70).\nStored variables: $red_box_detection ((0.7, 0.48))."]
    history = list(conversation) + [{"role": "assistant", "content": first}]
    history += [{"role": "tool", "name": "x", "content": [{"type": "text", "text": r}]} for r in replies]
    if "code_executor" in first:
        history.append({"role": "tool", "content": [{"type": "text", "text": "Result: True\nstdout: (empty)"}]})
    second = teacher.generate([history])[0]
    if "<answer>" not in second:  # the comparison came as its own turn
        history += [{"role": "assistant", "content": second},
                    {"role": "tool", "content": [{"type": "text", "text": "Result: True"}]}]
        second = teacher.generate([history])[0]
    assert "<answer>yes</answer>" in second
    flipped = [h if h.get("role") != "tool" or "Result" not in str(h) else
               {"role": "tool", "content": [{"type": "text", "text": "Result: False"}]} for h in history]
    assert "<answer>no</answer>" in teacher.generate([flipped])[0]


def test_a_failed_detection_is_retried_with_the_other_pointer():
    question = "Please point to the blue can. Your answer should be formatted as a list of tuples."
    conversation = [{"role": "user", "content": [{"type": "text", "text": question}]}]
    teacher = ScriptedTeacher(seed=0, slip_rate=0.0)
    for seed in range(40):  # find a seed whose strategy points first
        teacher.seed = seed
        first = teacher.generate([conversation])[0]
        if first.count("<tool_call>") == 1:
            break
    pointer = "point1" if "point1.detect_one" in first else "point2"
    other = "point2" if pointer == "point1" else "point1"
    history = conversation + [{"role": "assistant", "content": first},
                              {"role": "tool", "content": [{"type": "text", "text": "Could not find 'blue can' in the image."}]}]
    retry = teacher.generate([history])[0]
    assert f"{other}.detect_one" in retry and "did not find" in retry


def test_observation_parsing():
    grasp = Observation("Best collision-free grasp: confidence 0.5.\nGripper points (normalised): centre (0.5, 0.4); "
                        "left finger base (0.45, 0.35); right finger base (0.55, 0.35); left finger tip (0.45, 0.4); "
                        "right finger tip (0.55, 0.4).")
    from spacetools.teachers.scripted import _grasp_points

    assert _grasp_points(grasp)[0] == (0.5, 0.4)
    assert Observation("Result: [0.1, 0.2]").result() == [0.1, 0.2]
    assert Observation("Result: (0.1, 0.2)").result() == [0.1, 0.2]
    assert Observation("Error: boom", error=True).result() is None
    assert Observation("Value at (0.5, 0.5) (pixel column 1, row 1 of 2x2): 0.8609").number_after("):") == 0.8609


def test_some_vacant_space_traces_ask_a_pointer_for_the_space_in_the_questions_words():
    question = ("In the image, there is the red box. Pinpoint a point within the vacant space situated to the left of "
                "the red box. Your answer should be formatted as a list of tuples, i.e. [(x1, y1)].")
    conversation = [{"role": "user", "content": [{"type": "text", "text": question}]}]
    teacher = ScriptedTeacher(seed=0, slip_rate=0.0)
    firsts = []
    for seed in range(40):
        teacher.seed = seed
        firsts.append(teacher.generate([conversation])[0])
    asked = [t for t in firsts if '"obj_name": "vacant space situated to the left of the red box"' in t]
    segmented = [t for t in firsts if "sam2.segment_from_points" in t]
    assert asked and segmented and len(asked) + len(segmented) == len(firsts)  # both strategies, nothing else
    assert all(t.count("<tool_call>") == 1 for t in asked)
    teacher.seed = firsts.index(asked[0])
    reply = "Detected 'vacant space situated to the left of the red box' at (0.210, 0.640) (confidence 0.40)."
    history = conversation + [{"role": "assistant", "content": asked[0]},
                              {"role": "tool", "content": [{"type": "text", "text": reply}]}]
    assert "<answer>[(0.21, 0.64)]</answer>" in teacher.generate([history])[0]  # the pointer's point is the answer
