"""Which comparison scratchpad can the base learn? Comparison-heavy pre-training at one CPU budget per scratchpad.

Trains the profile's policy on the base corpus's comparison tasks (with some number and name copying) for
``--budget`` CPU seconds, once per scratchpad (``base_model.compare_scratchpad``), and prints each run's loss and
its free-generation comparison accuracy on held-out pairs (the base stage's probe). Run two scratchpads at once,
one thread each, to use both cores: ``--scratchpads sign`` and ``--scratchpads aligned`` in two shells.

Usage: python benchmarks/bench_base_compare.py [--budget 600] [--scratchpads sign aligned] [--out /tmp/bench_base_compare]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")

#: the screen's mix: the three comparison tasks, and copying so the numbers are read right
COMPARE_WEIGHTS = {"compare": 3, "compare_yes_no": 2, "compare_named": 1, "copy_number": 1, "copy_names": 1}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--profile", default="configs/default.yaml")
    parser.add_argument("--budget", type=float, default=600.0, help="CPU seconds of training per scratchpad")
    parser.add_argument("--scratchpads", nargs="+", default=["sign", "aligned"], choices=["sign", "aligned"])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--probe-items", type=int, default=96, help="held-out comparisons probed per run")
    parser.add_argument("--out", default="/tmp/bench_base_compare")
    args = parser.parse_args()

    from spacetools.config import load_profile
    from spacetools.policy import PolicyConfig
    from spacetools.policy.base_config import BaseModelConfig
    from spacetools.policy.pretrain import pretrain_base_model, profile_prompt_texts

    profile = load_profile(args.profile)
    texts = profile_prompt_texts(profile)
    policy = PolicyConfig.from_dict(profile.policy)
    for name in args.scratchpads:
        base = dataclasses.replace(
            BaseModelConfig.from_dict(profile.base_model), cpu_budget_s=args.budget, num_threads=args.threads,
            curriculum_steps=0, context_rate=0.0, task_weights=COMPARE_WEIGHTS, warmup_steps=30, probe_every=0,
            probe_items=args.probe_items, compare_scratchpad=name)
        out = Path(args.out) / name
        summary = pretrain_base_model(base, out, policy_config=policy, resume=False, progress=False,
                                      tokenizer_texts=texts)
        log = [json.loads(line) for line in (out / "train_log.jsonl").read_text().splitlines()]
        tasks = summary["probe"]["task_accuracy"]
        row = {"scratchpad": name, "steps": summary["steps"], "loss": round(log[-1]["loss"], 3),
               "comparison": round(summary["probe"]["comparison_accuracy"], 3),
               **{task: round(tasks[task], 2) for task in ("compare", "compare_yes_no", "copy_number", "copy_names")}}
        print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
