"""The demo's HTTP API on real components (served tools, a saved checkpoint, generated splits), without a browser.

Every failure path is driven for real: a checkpoint that does not exist, a policy that raises mid-rollout, a
Toolshed whose config is missing, bad uploads and requests. Each must come back as a message (an HTTP error
body or an ``error`` event) while the server keeps answering.
"""

from __future__ import annotations

import io
import json
import time

import numpy as np
import pytest
from fastapi.testclient import TestClient
from PIL import Image

from spacetools.demo.runs import ToolshedHandle
from spacetools.demo.server import DemoConfig, create_app


def _config(tiny_results, tmp_path, **overrides) -> DemoConfig:
    values = {"results_dirs": [str(tiny_results)], "runs_dir": str(tmp_path / "runs"), "tool_config": None,
              "max_new_tokens": 16, **overrides}
    return DemoConfig(**values)


@pytest.fixture
def offline_client(tiny_results, tmp_path, monkeypatch):
    """An app without tools (tool-free modes only), with no API keys in the environment."""
    for name in ("OPENAI_API_KEY", "OPENAI_BASE_URL", "ANTHROPIC_API_KEY"):
        monkeypatch.delenv(name, raising=False)
    app = create_app(_config(tiny_results, tmp_path, tools=False, max_upload_mb=1.0),
                     ToolshedHandle(enabled=False))
    with TestClient(app) as client:
        yield client


@pytest.fixture
def tool_client(tiny_results, tmp_path, demo_toolshed):
    app = create_app(_config(tiny_results, tmp_path), demo_toolshed)
    with TestClient(app) as client:
        yield client


def _wait(client, run_id, timeout_s=120.0) -> list[dict]:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        body = client.get(f"/api/runs/{run_id}").json()
        if body["done"]:
            return body["events"]
        time.sleep(0.05)
    raise AssertionError(f"run {run_id} did not finish in {timeout_s} s")


def _scene(client, split="data/test") -> dict:
    return client.get("/api/scenes", params={"split": split}).json()["items"][0]


def _jpeg(width, height) -> bytes:
    rng = np.random.default_rng(0)
    buffer = io.BytesIO()
    Image.fromarray(rng.integers(0, 255, (height, width, 3), dtype=np.uint8)).save(buffer, "JPEG", quality=70)
    return buffer.getvalue()


def test_config_scenes_and_image_files(offline_client):
    config = offline_client.get("/api/config").json()
    specs = {p["spec"]: p for p in config["policies"]}
    assert specs["scripted_tools"]["available"]
    assert not specs["openai:gpt-4o"]["available"] and "OPENAI_API_KEY" in specs["openai:gpt-4o"]["reason"]
    assert config["splits"] == ["data/test", "data/train"] and config["tools"] is False

    page = offline_client.get("/api/scenes", params={"split": "data/test"}).json()
    assert page["total"] == 3 and page["tasks"] == ["yes_no"]
    url = page["items"][0]["image_urls"][0]
    image = offline_client.get(url)
    assert image.status_code == 200 and Image.open(io.BytesIO(image.content)).size == (64, 64)
    assert offline_client.get("/api/scenes", params={"split": "data/test", "text": "no such words"}).json()["total"] == 0

    missing = offline_client.get("/api/scenes", params={"split": "nope"})
    assert missing.status_code == 404 and "known: ['data/test', 'data/train']" in missing.json()["error"]
    for bad in ("/files/0/../../../etc/passwd", "/files/0/data/test/records.parquet", "/files/9/x.png"):
        assert offline_client.get(bad).status_code == 404, bad


def test_uploads_are_normalised_and_bad_ones_rejected(offline_client):
    stored = offline_client.post("/api/upload", content=_jpeg(1600, 900)).json()
    assert (stored["width"], stored["height"]) == (768, 432)
    assert stored["source"] == {"format": "JPEG", "mode": "RGB", "size": [1600, 900]}
    served = Image.open(io.BytesIO(offline_client.get(stored["url"]).content))
    assert served.format == "PNG" and served.size == (768, 432)

    garbage = offline_client.post("/api/upload", content=b"%PDF-1.4 not an image")
    assert garbage.status_code == 400 and "not an image" in garbage.json()["error"]
    too_big = offline_client.post("/api/upload", content=b"\xff" * (1024 * 1024 + 10))
    assert too_big.status_code == 413 and "at most 1 MiB" in too_big.json()["error"]


def test_run_requests_are_checked(offline_client):
    scene = _scene(offline_client)
    post = lambda body: offline_client.post("/api/runs", json=body)
    assert "JSON" in offline_client.post("/api/runs", content=b"{not json").json()["error"]
    assert "did you mean 'question'" in post({"questoin": "q"}).json()["error"]
    assert "pick a scene" in post({"question": "Is it red?"}).json()["error"]
    assert "max_turns" in post({"split": "data/test", "record_id": scene["id"], "max_turns": 99}).json()["error"]
    assert "mode" in post({"split": "data/test", "record_id": scene["id"], "mode": "magic"}).json()["error"]


def test_failures_reach_the_page_and_the_server_stays_up(offline_client, tmp_path):
    scene = _scene(offline_client)
    body = {"split": "data/test", "record_id": scene["id"], "mode": "direct"}

    run = offline_client.post("/api/runs", json={**body, "policy": f"checkpoint:{tmp_path}/missing"}).json()
    events = _wait(offline_client, run["run_id"])
    assert [e["type"] for e in events][-2:] == ["error", "done"]
    assert "is not a directory" in events[-2]["message"]

    corrupt = tmp_path / "corrupt"
    corrupt.mkdir()
    for name in ("config.json", "tokenizer_config.json", "model.safetensors"):
        (corrupt / name).write_text("{}" if name.endswith(".json") else "not weights")
    run = offline_client.post("/api/runs", json={**body, "policy": f"checkpoint:{corrupt}"}).json()
    errors = [e for e in _wait(offline_client, run["run_id"]) if e["type"] == "error"]
    assert errors and "could not load checkpoint" in errors[0]["message"]

    class Exploding:
        name, concurrent = "exploding", False

        def generate(self, conversations, max_new_tokens=None):
            raise RuntimeError("the policy blew up")

    import threading

    registry = offline_client.app.state.runs.registry
    original = registry.make
    registry.make = lambda spec, toolshed=None: (Exploding(), threading.Lock(), False)
    try:
        run = offline_client.post("/api/runs", json={**body, "policy": "exploding"}).json()
        events = _wait(offline_client, run["run_id"])
    finally:
        registry.make = original
    kinds = [e["type"] for e in events]
    assert kinds[-3:] == ["error", "final", "done"] and "the policy blew up" in events[-3]["message"]
    assert events[-2]["stop_reason"] == "error"

    tools_run = offline_client.post("/api/runs", json={**body, "mode": "tools"}).json()
    assert "without tools" in next(e for e in _wait(offline_client, tools_run["run_id"]) if e["type"] == "error")["message"]
    assert offline_client.get("/healthz").json() == {"ok": True, "toolshed": "disabled"}
    assert offline_client.get("/api/runs/nope").status_code == 404


def test_toolshed_that_fails_to_start_is_reported(tiny_results, tmp_path, ray_cluster):
    handle = ToolshedHandle(str(tmp_path / "missing_tools.yaml"), name="demo-broken")
    app = create_app(_config(tiny_results, tmp_path), handle)
    with TestClient(app) as client:
        handle.start()
        with pytest.raises(RuntimeError, match="failed to start"):
            handle.get(timeout_s=60)
        status = client.get("/api/status").json()
        assert status["state"] == "failed" and "missing_tools.yaml" in status["error"]
        scene = _scene(client)
        run = client.post("/api/runs", json={"split": "data/test", "record_id": scene["id"]}).json()
        errors = [e for e in _wait(client, run["run_id"]) if e["type"] == "error"]
        assert "Toolshed failed to start" in errors[0]["message"]


def test_checkpoint_policy_runs_and_is_scored(offline_client, tmp_path):
    from spacetools.policy import save_policy
    from spacetools.policy.testing import tiny_policy

    checkpoint = save_policy(*tiny_policy(max_length=1024), tmp_path / "tiny_policy")
    scene = _scene(offline_client)
    run = offline_client.post("/api/runs", json={"split": "data/test", "record_id": scene["id"], "mode": "direct",
                                                  "policy": f"checkpoint:{checkpoint}", "max_turns": 2}).json()
    events = _wait(offline_client, run["run_id"], timeout_s=180)
    kinds = [e["type"] for e in events]
    assert "error" not in kinds, events
    start = next(e for e in events if e["type"] == "start")
    assert start["scored"] and start["expected"] == scene["answer"] and start["policy"] == str(checkpoint)
    turns = [e["turn"] for e in events if e["type"] == "turn"]
    assert 1 <= len(turns) <= 2 and all(t["num_tokens"] <= 16 for t in turns)
    final = next(e for e in events if e["type"] == "final")
    assert isinstance(final["reward"], float) and final["num_turns"] == len(turns)


def test_scripted_tools_run_streams_real_tool_output(tool_client, tmp_path):
    scene = _scene(tool_client)
    run = tool_client.post("/api/runs", json={"split": "data/test", "record_id": scene["id"],
                                              "policy": "scripted_tools"}).json()
    with tool_client.stream("GET", f"/api/runs/{run['run_id']}/events") as response:
        assert response.headers["content-type"].startswith("text/event-stream")
        events = [json.loads(line[len("data: "):]) for line in response.iter_lines() if line.startswith("data: ")]
    assert [e["type"] for e in events][-1] == "done" and [e["seq"] for e in events] == list(range(len(events)))
    turns = [e["turn"] for e in events if e["type"] == "turn"]
    first_call = turns[0]["calls"][0]
    assert first_call["name"] == "point1.detect_one" and not first_call["error"]
    assert first_call["arguments"]["obj_name"] in scene["question"]
    overlay = tool_client.get(first_call["image_urls"][0])
    assert overlay.status_code == 200 and Image.open(io.BytesIO(overlay.content)).size == (64, 64)
    assert any(call["name"] == "sam2.segment_from_point" for turn in turns for call in turn["calls"])
    final = next(e for e in events if e["type"] == "final")
    assert final["answer"] in ("yes", "no") or final["answer"].startswith("[(")
    assert final["reward"] in (0.0, 1.0) and final["num_tool_errors"] == 0

    with tool_client.stream("GET", f"/api/runs/{run['run_id']}/events", headers={"Last-Event-ID": "2"}) as response:
        resumed = [json.loads(line[6:]) for line in response.iter_lines() if line.startswith("data: ")]
    assert resumed[0]["seq"] == 3 and resumed[-1]["type"] == "done"

    listed = tool_client.get("/api/traces", params={"source": "runs/trajectories.jsonl"}).json()
    assert listed["total"] == 1 and listed["items"][0]["tools"] == ["point1", "sam2"]
    stored = tool_client.get("/api/traces/item", params={"key": listed["items"][0]["key"]}).json()
    assert stored["final_answer"] == final["answer"]
    assert tool_client.get(stored["turns"][0]["calls"][0]["image_urls"][0]).status_code == 200
    assert tool_client.get("/api/traces/item", params={"key": "runs/trajectories.jsonl#999999"}).status_code == 404

    status = tool_client.get("/api/status").json()
    assert status["state"] == "ready" and status["name"] == "demo-tests"
    assert status["tools"]["point1"]["calls"] >= 1 and status["tools"]["point1"]["p50_ms"] > 0
    assert status["tools"]["sam2"]["actors"] == 1 and status["tools"]["sam2"]["errors"] == 0
