"""How fast does the base model learn to copy, per policy init? Copy-only pre-training at one CPU budget each.

Trains the profile's policy on the copy tasks of the base corpus (names, spans, long spans, numbers) for
``--budget`` CPU seconds, once per init, and prints each run's loss and free-generation copy accuracy (the base
stage's probe on held-out items). Measured on 2 cores (one thread each, two runs side by side, 720 CPU s):
plain init copied names 0.00 and numbers 0.05 after ~600 steps, loss 1.74; ``mimetic_attention: 0.7`` copied
names 0.59 and numbers 0.95, loss 1.25.

Usage: python benchmarks/bench_base_init.py [--budget 720] [--inits plain mimetic] [--out /tmp/bench_base_init]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")

#: init name -> PolicyConfig overrides
INITS = {  # each sets both options, so the profile's own init does not leak into "plain"
    "plain": {"mimetic_attention": 0.0, "spaced_word_similarity": 0.0, "previous_token_head": 0.0},
    "mimetic": {"mimetic_attention": 0.7, "spaced_word_similarity": 0.0, "previous_token_head": 0.0},
    "spaced": {"mimetic_attention": 0.0, "spaced_word_similarity": 0.8, "previous_token_head": 0.0},
    "mimetic+spaced": {"mimetic_attention": 0.7, "spaced_word_similarity": 0.8},
    "mimetic+previous": {"mimetic_attention": 0.7, "spaced_word_similarity": 0.0, "previous_token_head": 10.0,
                         "previous_token_heads": 1},
    "mimetic+previous2": {"mimetic_attention": 0.7, "spaced_word_similarity": 0.0, "previous_token_head": 10.0,
                          "previous_token_heads": 2},
}
COPY_WEIGHTS = {"copy_names": 2, "copy_span": 1, "copy_long": 1, "copy_number": 0.5}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--profile", default="configs/default.yaml")
    parser.add_argument("--budget", type=float, default=720.0, help="CPU seconds of training per init")
    parser.add_argument("--inits", nargs="+", default=["plain", "mimetic"], choices=sorted(INITS))
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", default="/tmp/bench_base_init")
    args = parser.parse_args()

    from spacetools.config import load_profile
    from spacetools.policy import PolicyConfig
    from spacetools.policy.base_config import BaseModelConfig
    from spacetools.policy.pretrain import pretrain_base_model, profile_prompt_texts

    profile = load_profile(args.profile)
    base = dataclasses.replace(
        BaseModelConfig.from_dict(profile.base_model), cpu_budget_s=args.budget, num_threads=args.threads,
        curriculum_steps=0, context_rate=0.0, task_weights=COPY_WEIGHTS, warmup_steps=30, probe_every=0,
        probe_items=96)
    texts = profile_prompt_texts(profile)
    rows = []
    for name in args.inits:
        policy = PolicyConfig.from_dict({**profile.policy, **INITS[name]})
        summary = pretrain_base_model(base, Path(args.out) / name, policy_config=policy, resume=False,
                                      progress=False, tokenizer_texts=texts)
        log = [json.loads(line) for line in (Path(args.out) / name / "train_log.jsonl").read_text().splitlines()]
        tasks = summary["probe"]["task_accuracy"]
        rows.append({"init": name, "steps": summary["steps"], "loss": round(log[-1]["loss"], 3),
                     **{task: round(tasks[task], 2) for task in ("copy_names", "copy_number", "copy_span")}})
        print(json.dumps(rows[-1]), flush=True)
    plain = next((r for r in rows if r["init"] == "plain"), None)
    for row in rows:
        if plain and row is not plain:
            print(f"{row['init']} against plain at {args.budget:.0f} CPU s: loss {row['loss']} / {plain['loss']}, "
                  f"names copied {row['copy_names']} / {plain['copy_names']}, "
                  f"numbers {row['copy_number']} / {plain['copy_number']}")


if __name__ == "__main__":
    main()
