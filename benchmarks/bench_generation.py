"""KV cache for batched decoding on CPU: HF's dynamic cache against a static (pre-allocated) one, in one run.

An evaluation turn of the tiny policy is a batch of conversations (system prompt with the tool list, an image,
a question) decoded for up to 256 tokens. The dynamic cache concatenates each layer's keys and values at every
step; the static cache writes into a buffer allocated once. This prints the seconds of each on the same batch,
their ratio and whether the greedy tokens are identical.

Usage: python benchmarks/bench_generation.py [--model results/train/dirl/final] [--batch 32] [--new-tokens 256]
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", help="a saved policy directory (default: a fresh default-size policy)")
    parser.add_argument("--batch", type=int, default=32)
    parser.add_argument("--new-tokens", type=int, default=256)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--system-words", type=int, default=150, help="system prompt length (words)")
    args = parser.parse_args()

    import torch

    from spacetools.policy import PolicyConfig, build_policy, load_policy
    from spacetools.policy.generation import generate

    torch.set_num_threads(args.threads)
    model, processor = load_policy(args.model) if args.model else build_policy(PolicyConfig())
    batch = conversations(args.batch, 128, args.system_words)
    results = {}
    for cache in ("dynamic", "static"):
        generate(model, processor, batch[:2], max_new_tokens=4, cache=cache)  # warm-up
        started = time.perf_counter()
        # min_new_tokens: every row decodes the full length, as the slowest row of a real batch does
        outputs = generate(model, processor, batch, max_new_tokens=args.new_tokens,
                           min_new_tokens=args.new_tokens, batch_size=args.batch, cache=cache)
        seconds = time.perf_counter() - started
        results[cache] = {"seconds": round(seconds, 2), "tokens": sum(o.num_tokens for o in outputs),
                          "token_ids": [o.token_ids for o in outputs]}
    identical = results["dynamic"].pop("token_ids") == results["static"].pop("token_ids")
    ratio = results["dynamic"]["seconds"] / results["static"]["seconds"]
    print(json.dumps({"batch": args.batch, "new_tokens": args.new_tokens, "threads": args.threads,
                      "model": args.model or "fresh default PolicyConfig", **results,
                      "identical_tokens": identical}, indent=2))
    print(f"dynamic {results['dynamic']['seconds']:.1f} s | static {results['static']['seconds']:.1f} s | "
          f"static is {ratio:.2f}x faster | identical greedy tokens: {identical}")


if __name__ == "__main__":
    main()
