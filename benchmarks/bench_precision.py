"""Training forward+backward in float32 against bfloat16 autocast (float32 weights), in one run; and generation.

    python benchmarks/bench_precision.py --model results/base_model \
        --teaching-set results/traces/teaching_set/trl.jsonl \
        --trajectories results/teacher_irl/rollouts/trajectories.jsonl [--threads 2]

Three training shapes, each forward+backward in both precisions, taking turns, the fastest of ``--repeats`` kept:
``--batches`` batches of 8 teaching-set dialogues (an SFT step, images included, no attention mask as SFT runs
them), a GRPO micro-batch (8 x 700 tokens, 60 scored each: :func:`spacetools.policy.scoring.target_logprobs`) and a
base-corpus batch (5 x 300, 60 labelled: ``causal_lm_loss``). For each it prints the two times, their ratio, the
losses and the cosine between the two runs' gradients (all parameters). Then ``--gen-batch`` first turns of
``--trajectories`` are decoded for ``--new-tokens`` tokens in both precisions (autocast around ``generate``), with
the share of rows whose greedy tokens are identical. The CPU's bfloat16 instructions (AVX512-BF16, AMX) decide
the ratios: on a CPU without them bfloat16 is slower.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import sys
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")
sys.path.insert(0, str(Path(__file__).parent))

from bench_scoring import _alternating  # the benchmarks' shared timing: variants take turns


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", required=True, help="a saved policy directory")
    parser.add_argument("--teaching-set", help="an SFT teaching set (trl.jsonl): SFT-step batches")
    parser.add_argument("--trajectories", help="rollouts whose first turns make the generation batch")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--batches", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--gen-batch", type=int, default=16)
    parser.add_argument("--new-tokens", type=int, default=64)
    args = parser.parse_args()

    import torch

    from spacetools.policy import load_policy
    from spacetools.policy.precision import autocast
    from spacetools.policy.scoring import causal_inputs, causal_lm_loss, target_logprobs

    torch.set_num_threads(args.threads)
    model, processor = load_policy(args.model)
    model.train()
    generator = torch.Generator().manual_seed(0)
    vocab = len(model.get_input_embeddings().weight)
    losses = {}
    if args.teaching_set:
        from spacetools.train import data
        from spacetools.train.sft import ConversationCollator

        conversations = data.read_teaching_set(Path(args.teaching_set), 0)
        collate = ConversationCollator(processor)
        sample = random.Random(0).sample
        for index in range(args.batches):
            batch = causal_inputs(collate([{"messages": c} for c in sample(conversations, 8)]))
            losses[f"sft_batch_{index}"] = (tuple(batch["input_ids"].shape), lambda batch=batch: model(**batch).loss)
    for label, (rows, length, targets) in {"grpo_micro_batch": (8, 700, 60), "base_corpus_batch": (5, 300, 60)}.items():
        ids = torch.randint(20, vocab - 1, (rows, length), generator=generator)
        mask = torch.zeros(rows, length, dtype=torch.bool)
        mask[:, length - targets:] = True
        if label == "grpo_micro_batch":
            def loss_of(ids=ids, mask=mask):
                scored, entropy = target_logprobs(model, {"input_ids": ids}, mask, with_entropy=True)
                return -scored.sum() / mask[:, 1:].sum() + 0.0 * entropy.sum()
        else:
            def loss_of(ids=ids, mask=mask):
                return causal_lm_loss(model, {"input_ids": ids, "labels": ids.masked_fill(~mask, -100)})
        losses[label] = ((rows, length), loss_of)

    def step(loss_of, precision: str) -> tuple[float, torch.Tensor]:
        with autocast(model, precision):
            loss = loss_of()
        loss.backward()
        gradient = torch.cat([p.grad.flatten().double() for p in model.parameters() if p.grad is not None])
        model.zero_grad(set_to_none=True)
        return float(loss), gradient

    results = {"threads": torch.get_num_threads(), "model": args.model}
    for label, (shape, loss_of) in losses.items():
        (loss32, grad32), (loss16, grad16) = step(loss_of, "float32"), step(loss_of, "bfloat16")  # and a warm-up
        timed = _alternating({name: lambda name=name, loss_of=loss_of: step(loss_of, name)
                              for name in ("float32", "bfloat16")}, args.repeats)
        results[label] = {"shape": list(shape), "float32_s": round(timed["float32"], 3),
                          "bfloat16_s": round(timed["bfloat16"], 3),
                          "speedup": round(timed["float32"] / timed["bfloat16"], 2),
                          "loss_float32": round(loss32, 5), "loss_bfloat16": round(loss16, 5),
                          "gradient_cosine": round(float(torch.nn.functional.cosine_similarity(grad32, grad16, dim=0)), 5)}
    if args.trajectories:
        from bench_generation import first_turns

        from spacetools.policy.generation import generate

        model.eval()
        batch = first_turns(args.trajectories, args.gen_batch)

        def decode(precision: str) -> list:
            with autocast(model, precision):
                return [o.token_ids for o in generate(model, processor, batch, max_new_tokens=args.new_tokens,
                                                      min_new_tokens=args.new_tokens, batch_size=len(batch))]

        tokens = {precision: decode(precision) for precision in ("float32", "bfloat16")}  # warm-up
        timed = _alternating({precision: lambda precision=precision: decode(precision) for precision in tokens},
                             max(1, args.repeats - 1))
        results["generation"] = {"batch": len(batch), "new_tokens": args.new_tokens,
                                 "float32_s": round(timed["float32"], 2), "bfloat16_s": round(timed["bfloat16"], 2),
                                 "speedup": round(timed["float32"] / timed["bfloat16"], 2),
                                 "identical_rows": sum(a == b for a, b in zip(tokens["float32"], tokens["bfloat16"]))}
    print(json.dumps(results, indent=2))
    for label, row in results.items():
        if isinstance(row, dict):
            print(f"{label} {row.get('shape', row.get('batch'))}: float32 {row['float32_s']:.2f} s, bfloat16 autocast "
                  f"{row['bfloat16_s']:.2f} s, {row['speedup']:.2f}x"
                  + (f", gradient cosine {row['gradient_cosine']:.4f}" if "gradient_cosine" in row else
                     f", identical greedy rows {row['identical_rows']}/{row['batch']}"))


if __name__ == "__main__":
    main()
