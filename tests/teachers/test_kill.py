"""A real kill: ``spacetools traces collect`` in a subprocess, SIGKILLed once attempts are on disk, then rerun.

The subprocess attaches to the tests' Ray cluster (``RAY_ADDRESS``), so the kill takes its driver and, with it,
its Toolshed actors; the rerun must continue from ``attempts/`` without losing or repeating an attempt.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from .conftest import write_tool_config

BIN = Path(sys.executable).parent


def _lines(path: Path) -> list[str]:
    return path.read_text().splitlines() if path.exists() else []


def _complete_ids(path: Path) -> list[str]:
    ids = []
    for line in _lines(path):
        try:
            ids.append(json.loads(line)["id"])
        except (json.JSONDecodeError, KeyError):
            pass  # a line the kill tore
    return ids


@pytest.mark.slow
def test_sigkill_mid_collection_then_rerun_loses_and_repeats_nothing(split, tool_models, ray_cluster, tmp_path):
    tools = write_tool_config(tool_models, tmp_path / "tools.yaml", "test-teachers-kill")
    out = tmp_path / "universal"
    command = [str(BIN / "spacetools"), "traces", "collect", "--profile", "configs/smoke.yaml", "--teacher",
               "universal", "--records", str(split), "--out", str(out), "--target", "22", "--tool-config", tools]
    env = {**os.environ, "RAY_ADDRESS": ray_cluster.get_runtime_context().gcs_address, "HF_HUB_OFFLINE": "1",
           "RAY_AUTH_MODE": "disabled"}
    attempts = out / "attempts" / "trajectories.jsonl"
    log = open(tmp_path / "first.log", "w")
    process = subprocess.Popen(command, env=env, stdout=log, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 480  # the driver starts Ray, Toolshed and its tools: minutes on a loaded host
        while len(_lines(attempts)) < 6 and process.poll() is None and time.monotonic() < deadline:
            time.sleep(0.2)
        assert process.poll() is None, f"the collection ended before the kill: {(tmp_path / 'first.log').read_text()[-2000:]}"
        assert len(_lines(attempts)) >= 6, "no attempts reached the disk in time"
        process.send_signal(signal.SIGKILL)
        process.wait(timeout=30)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
        log.close()
    assert process.returncode == -signal.SIGKILL
    before = _complete_ids(attempts)
    assert before and not (out / "trajectories.jsonl").exists()  # killed before the kept set was written

    second = subprocess.run(command, check=False, env=env, capture_output=True, text=True, timeout=420)
    assert second.returncode == 0, second.stdout[-2000:] + second.stderr[-3000:]
    after = _complete_ids(attempts)
    stats = json.loads((out / "collection.json").read_text())
    assert len(after) == len(set(after)), "an attempt was repeated"
    assert set(before) <= set(after), "an attempt from before the kill was lost"
    assert stats["attempts"] == len(after) and stats["new_attempts"] == len(after) - len(before)
    assert stats["new_attempts"] > 0 and stats["kept"] > 0
    assert json.loads(second.stdout.strip().splitlines()[-1])["attempts"] == len(after)
