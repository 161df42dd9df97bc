"""Base-model stage: one thread or two? Wall and CPU seconds per training step, and what the CPU budget costs.

The base-model stage stops at ``base_model.cpu_budget_s`` CPU seconds, so its threads trade wall time against steps:
a second thread finishes the budget sooner but spends some CPU on coordination (fewer steps in the budget). Run it
on a quiet machine (anything beside it changes both numbers).

Measured alone on 2 cores (default profile): 2 threads take 0.56-0.67x the wall time a step of 1 thread and
1.17-1.19x the CPU: the 1800 CPU s budget is ~16-18 min for ~1630 steps against ~32 min for ~1930.

Usage: python benchmarks/bench_base_threads.py [--profile configs/default.yaml] [--threads 1 2] [--steps 6]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

os.environ.setdefault("HF_HUB_OFFLINE", "1")


def measure(model, threads: int, batch_size: int, length: int, steps: int) -> dict:
    """Median wall and CPU seconds of a forward+backward+AdamW step at ``threads`` (after two warm-up steps)."""
    import copy

    import torch

    from spacetools.policy.pretrain import train_step

    torch.set_num_threads(threads)
    model = copy.deepcopy(model).train()
    optimizer = torch.optim.AdamW(model.parameters(), lr=1e-3)
    ids = torch.randint(16, model.config.text_config.vocab_size, (batch_size, length),
                        generator=torch.Generator().manual_seed(0))
    batch = {"input_ids": ids, "attention_mask": torch.ones_like(ids), "labels": ids}
    walls, cpus = [], []
    for step in range(steps + 2):
        wall, cpu = time.perf_counter(), time.process_time()
        train_step(model, optimizer, batch)
        if step >= 2:
            walls.append(time.perf_counter() - wall)
            cpus.append(time.process_time() - cpu)
    return {"threads": threads, "batch": f"{batch_size}x{length}", "wall_s": statistics.median(walls),
            "cpu_s": statistics.median(cpus)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--profile", default="configs/default.yaml")
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--steps", type=int, default=6)
    args = parser.parse_args()

    from spacetools.config import load_profile
    from spacetools.policy import PolicyConfig, build_policy
    from spacetools.policy.base_config import BaseModelConfig

    profile = load_profile(args.profile)
    base = BaseModelConfig.from_dict(profile.base_model)
    model, _ = build_policy(PolicyConfig.from_dict(profile.policy))
    tokens = base.batch_tokens or base.batch_size * 64
    shapes = [(max(1, tokens // 48), 48), (max(1, tokens // 192), 192)]  # short corpus items; tool conversations
    rows = [measure(model, threads, b, n, args.steps) for threads in args.threads for b, n in shapes]
    budget = base.cpu_budget_s or 1800.0
    for row in rows:
        row["steps_in_budget"] = round(budget / row["cpu_s"])
        row["budget_wall_min"] = round(budget / row["cpu_s"] * row["wall_s"] / 60, 1)
        print(json.dumps(row))
    first = args.threads[0]
    for threads in args.threads[1:]:
        for b, n in shapes:
            one = next(r for r in rows if r["threads"] == first and r["batch"] == f"{b}x{n}")
            many = next(r for r in rows if r["threads"] == threads and r["batch"] == f"{b}x{n}")
            print(f"{b}x{n}: {threads} threads against {first}: wall per step x{many['wall_s'] / one['wall_s']:.2f}, "
                  f"CPU per step x{many['cpu_s'] / one['cpu_s']:.2f}; the {budget:.0f} CPU s budget takes "
                  f"{many['budget_wall_min']} min for {many['steps_in_budget']} steps against "
                  f"{one['budget_wall_min']} min for {one['steps_in_budget']}")


if __name__ == "__main__":
    main()
