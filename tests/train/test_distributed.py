"""The distributed path: SFT and one GRPO step as 2 CPU processes (torchrun, gloo)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest


@pytest.mark.slow
def test_sft_and_a_grpo_step_on_two_processes(tiny_policy_dir, scene_image, tmp_path):
    image = tmp_path / "scene.png"
    scene_image.save(image)
    worker = Path(__file__).with_name("distributed_worker.py")
    env = dict(os.environ, OMP_NUM_THREADS="1", HF_HUB_OFFLINE="1", PYTHONPATH=str(Path.cwd() / "src"))
    command = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_port", "29533",
               str(worker), tiny_policy_dir, str(image), str(tmp_path / "run")]
    result = subprocess.run(command, env=env, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-3000:]
    reports = [json.loads((tmp_path / "run" / f"rank{r}.json").read_text()) for r in (0, 1)]
    assert {r["world"] for r in reports} == {2} and reports[0]["backend"] == "gloo"
    assert [r["local_prompts"] for r in reports] == [2, 2]  # each rank rolled out half of the 4 prompts
    assert reports[0]["rollouts_logged"] == 8  # the log sums both ranks' rollouts (4 prompts x 2)
    assert reports[0]["weights"] == reports[1]["weights"]  # gradients were averaged: ranks stay identical
    assert (tmp_path / "run" / "sft" / "final" / "config.json").exists()
    assert (tmp_path / "run" / "grpo" / "final" / "config.json").exists()
