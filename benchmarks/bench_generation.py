"""KV cache for batched decoding on CPU: HF's dynamic cache against a static (pre-allocated) one, in one run;
with ``--compare prefix``, a batch's common system prompt prefilled once against every row prefilling it.

An evaluation turn of the tiny policy is a batch of conversations (system prompt with the tool list, an image,
a question) decoded for up to 256 tokens. The dynamic cache concatenates each layer's keys and values at every
step; the static cache writes into a buffer allocated once. This prints the seconds of each on the same batch,
their ratio and whether the greedy tokens are identical.

``--compare prefix`` times :func:`spacetools.policy.generation.generate_tokens` with and without
``share_prefix`` (both on the static cache) on the first ``--batch`` first turns of ``--trajectories`` (a run's
rollouts: its system prompt, questions and images), and checks that the greedy tokens are identical.

Usage: python benchmarks/bench_generation.py [--model results/train/dirl/final] [--batch 32] [--new-tokens 256]
       python benchmarks/bench_generation.py --compare prefix --model results/base_model \
           --trajectories results/teacher_irl/rollouts/trajectories.jsonl --new-tokens 64
"""

from __future__ import annotations

import argparse
import json
import os
import time

os.environ.setdefault("HF_HUB_OFFLINE", "1")


def conversations(count: int, image_size: int, system_words: int) -> list[list[dict]]:
    from PIL import Image

    system = " ".join(["point1.point depth_estimator.estimate_depth code_executor.run"] * (system_words // 3))
    return [[{"role": "system", "content": system},
             {"role": "user", "content": [
                 {"type": "image", "image": Image.new("RGB", (image_size, image_size), (30 * k % 255, 90, 160))},
                 {"type": "text", "text": f"Is the red mug {k} closer to the camera than the blue box?"}]}]
            for k in range(count)]


def first_turns(path: str, count: int) -> list[list[dict]]:
    """The first turn of each of the first ``count`` rollouts in a trajectories file (system prompt, image, question)."""
    from pathlib import Path

    from spacetools.agent.trajectory import read_trajectories

    root = Path(path).parent if Path(path).is_file() else Path(path)
    return [record.to_messages(root)[:2] for record in read_trajectories(path)[:count]]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", help="a saved policy directory (default: a fresh default-size policy)")
    parser.add_argument("--batch", type=int, default=32)
    parser.add_argument("--new-tokens", type=int, default=256)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--system-words", type=int, default=150, help="system prompt length (words)")
    parser.add_argument("--compare", choices=("cache", "prefix"), default="cache")
    parser.add_argument("--repeats", type=int, default=1, help="runs of each variant, alternating; the fastest kept")
    parser.add_argument("--trajectories", help="rollouts whose first turns make the batch (--compare prefix)")
    args = parser.parse_args()

    import torch

    from spacetools.policy import PolicyConfig, build_policy, load_policy
    from spacetools.policy.generation import generate

    torch.set_num_threads(args.threads)
    model, processor = load_policy(args.model) if args.model else build_policy(PolicyConfig())
    if args.compare == "prefix":
        if not args.trajectories:
            parser.error("--compare prefix needs --trajectories (a run's rollouts)")
        batch = first_turns(args.trajectories, args.batch)
        variants = {"every_row": {"share_prefix": False}, "shared_prefix": {"share_prefix": True}}
    else:
        batch = conversations(args.batch, 128, args.system_words)
        # each row prefills its own system prompt here, as when the 2.7x of policy.generation.cache_options was measured
        variants = {"dynamic": {"cache": "dynamic", "share_prefix": False},
                    "static": {"cache": "static", "share_prefix": False}}
    results = {}
    for options in variants.values():
        generate(model, processor, batch[:2], max_new_tokens=4, **options)  # warm-up
    for _ in range(args.repeats):  # the variants take turns, so a busy machine slows both alike; the fastest kept
        for name, options in variants.items():
            started = time.perf_counter()
            # min_new_tokens: every row decodes the full length, as the slowest row of a real batch does
            outputs = generate(model, processor, batch, max_new_tokens=args.new_tokens,
                               min_new_tokens=args.new_tokens, batch_size=args.batch, **options)
            seconds = time.perf_counter() - started
            if name not in results or seconds < results[name]["seconds"]:
                results[name] = {"seconds": round(seconds, 2), "tokens": sum(o.num_tokens for o in outputs),
                                 "token_ids": [o.token_ids for o in outputs]}
    before, after = variants
    identical = results[before].pop("token_ids") == results[after].pop("token_ids")
    ratio = results[before]["seconds"] / results[after]["seconds"]
    print(json.dumps({"compare": args.compare, "batch": len(batch), "new_tokens": args.new_tokens,
                      "threads": args.threads, "model": args.model or "fresh default PolicyConfig", **results,
                      "identical_tokens": identical}, indent=2))
    print(f"{before} {results[before]['seconds']:.1f} s | {after} {results[after]['seconds']:.1f} s | "
          f"{after} is {ratio:.2f}x faster | identical greedy tokens: {identical}")


if __name__ == "__main__":
    main()
