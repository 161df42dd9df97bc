"""The trace browser's index over real trajectory files: filters, paging, loading, refresh, bad lines."""

from __future__ import annotations

import json

from PIL import Image

from spacetools.agent.trajectory import ToolCallRecord, Trajectory, TrajectoryWriter, Turn
from spacetools.demo.traces import TraceIndex


def _trajectory(identifier, task, policy, reward, tools=(), error=False):
    calls = [ToolCallRecord(name=f"{tool}.run", arguments={"image": 0}, output_text="ok", error=error,
                            images=[Image.new("RGB", (8, 8), (200, 0, 0))]) for tool in tools]
    turns = [Turn(index=0, text="<think>t</think>", think=["t"], calls=calls),
             Turn(index=1, text="<answer>yes</answer>", answer="yes")]
    return Trajectory(id=identifier, question=f"question {identifier}", task_type=task, policy=policy,
                      reward=reward, turns=turns, final_answer="yes", stop_reason="answer",
                      images=[Image.new("RGB", (8, 8))])


def _write(directory, trajectories):
    writer = TrajectoryWriter(directory)
    for trajectory in trajectories:
        writer.write(trajectory)
    return writer.path


def test_filters_paging_and_facets(tmp_path):
    root = tmp_path / "results"
    _write(root / "eval" / "sft" / "test", [
        _trajectory("a", "yes_no", "results/train/sft/final", 1.0, ["point1", "sam2"]),
        _trajectory("b", "yes_no", "results/train/sft/final", 0.0, ["point1"], error=True),
        _trajectory("c", "point", "results/train/sft/final", 0.3, []),
    ])
    _write(root / "traces" / "universal", [_trajectory("d", "pose", "scripted_teacher", None, ["bbox3d"])])
    index = TraceIndex([root])

    everything = index.query()
    assert everything["total"] == 4
    assert everything["facets"]["task"] == ["point", "pose", "yes_no"]
    assert everything["facets"]["model"] == ["scripted_teacher", "sft/final"]
    assert everything["facets"]["tool"] == ["bbox3d", "point1", "sam2", "none"]
    assert abs(everything["mean_reward"] - (1.0 + 0.0 + 0.3) / 3) < 1e-9

    ids = lambda **filters: [item["id"] for item in index.query(**filters)["items"]]
    assert ids(task="yes_no") == ["a", "b"]
    assert ids(correct="yes") == ["a"]
    assert ids(correct="no") == ["b", "c"]
    assert ids(correct="unscored") == ["d"]
    assert ids(tool="point1") == ["a", "b"]
    assert ids(tool="none") == ["c"]
    assert ids(model="scripted_teacher") == ["d"]
    assert ids(text="QUESTION c") == ["c"]
    assert ids(task="yes_no", tool="sam2", correct="yes") == ["a"]
    assert ids(offset=1, limit=2) == ["b", "c"]
    item = index.query(task="yes_no", correct="no")["items"][0]
    assert item["num_errors"] == 1 and item["num_calls"] == 1 and item["num_turns"] == 2
    assert item["source"] == "results/eval/sft/test/trajectories.jsonl"


def test_load_returns_the_line_and_its_image_folder(tmp_path):
    path = _write(tmp_path / "run", [_trajectory(k, "yes_no", "p", 1.0, ["point1"]) for k in "xyz"])
    index = TraceIndex([tmp_path])
    key = next(item["key"] for item in index.query()["items"] if item["id"] == "y")
    data, base = index.load(key)
    assert data["id"] == "y" and base == path.parent
    image = data["turns"][0]["calls"][0]["image_paths"][0]
    assert (base / image).is_file()  # relative to the JSONL's folder, as the writer stored it


def test_refresh_follows_appends_and_skips_torn_or_foreign_lines(tmp_path):
    path = _write(tmp_path / "live", [_trajectory("first", "yes_no", "p", 1.0)])
    index = TraceIndex([tmp_path])
    assert index.query()["total"] == 1
    with open(path, "a", encoding="utf-8") as handle:
        handle.write(json.dumps({"not": "a trajectory"}) + "\n")
        handle.write("{broken json\n")
        handle.write(json.dumps(_trajectory("second", "point", "p", 0.0).to_dict()) + "\n")
        handle.write('{"id": "torn", "turns": [')  # a line still being written
    assert [item["id"] for item in index.query()["items"]] == ["first", "second"]
    path.unlink()
    assert index.query()["total"] == 0


def test_image_folders_are_not_searched_and_shared_roots_count_once(tmp_path):
    _write(tmp_path / "results" / "demo" / "runs", [_trajectory("run", "yes_no", "p", 1.0)])
    _write(tmp_path / "results" / "images", [_trajectory("hidden", "yes_no", "p", 1.0)])
    (tmp_path / "results" / "eval").mkdir()
    (tmp_path / "results" / "eval" / "trajectories_other.jsonl").write_text(
        json.dumps(_trajectory("other", "yes_no", "p", 1.0).to_dict()) + "\n")
    index = TraceIndex([tmp_path / "results", tmp_path / "results" / "demo" / "runs"])
    assert sorted(item["id"] for item in index.query()["items"]) == ["other", "run"]
