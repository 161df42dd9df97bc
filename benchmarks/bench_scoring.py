"""Training forward+backward with the LM head at the target positions only, against the full logits (one run).

    python benchmarks/bench_scoring.py --model results/base_model [--threads 2] [--batch 8]

The baselines are the code this replaced: GRPO's log-softmax and entropy over every position, and the base
stage's ``model(**batch).loss``. Two shapes: a GRPO micro-batch (long context, a short answer: ``--length 700 --targets 60``, stage 2's rollouts) and
a base-corpus batch (``--pretrain-batch 5 --pretrain-length 300 --pretrain-targets 60``: after the curriculum about
22% of a batch's tokens are answer tokens). Each is timed alternately, the fastest of
``--repeats`` kept; the printed ratios are full / target-only from this one run.
"""

from __future__ import annotations

import argparse
import json
import os
import time

os.environ.setdefault("HF_HUB_OFFLINE", "1")


def _alternating(steps: dict, repeats: int) -> dict:
    """The fastest of ``repeats`` runs of each step, the steps taking turns (so a busy machine slows both alike)."""
    best = dict.fromkeys(steps, float("inf"))
    for _ in range(repeats):
        for name, step in steps.items():
            started = time.perf_counter()
            step()
            best[name] = min(best[name], time.perf_counter() - started)
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", help="a saved policy directory (default: a fresh default-size policy)")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--batch", type=int, default=8)
    parser.add_argument("--length", type=int, default=700)
    parser.add_argument("--targets", type=int, default=60)
    parser.add_argument("--pretrain-batch", type=int, default=5)
    parser.add_argument("--pretrain-length", type=int, default=300)
    parser.add_argument("--pretrain-targets", type=int, default=60)
    parser.add_argument("--repeats", type=int, default=4)
    args = parser.parse_args()

    import torch

    from spacetools.policy import build_policy, load_policy
    from spacetools.policy.scoring import causal_lm_loss, keeps_target_positions, target_logprobs

    torch.set_num_threads(args.threads)
    model, _ = load_policy(args.model) if args.model else build_policy()
    model.train()
    generator = torch.Generator().manual_seed(0)
    results = {"threads": torch.get_num_threads(), "fast_path_available": keeps_target_positions()}
    shapes = {"grpo_micro_batch": (args.batch, args.length, args.targets),
              "base_corpus_batch": (args.pretrain_batch, args.pretrain_length, args.pretrain_targets)}
    for label, (batch, length, targets) in shapes.items():
        ids = torch.randint(20, len(model.get_input_embeddings().weight) - 1, (batch, length), generator=generator)
        mask = torch.zeros(batch, length, dtype=torch.bool)
        mask[:, length - targets:] = True
        inputs = {"input_ids": ids, "attention_mask": torch.ones_like(ids)}
        labels = ids.masked_fill(~mask, -100)
        if label == "grpo_micro_batch":
            def before() -> torch.Tensor:  # GRPO's scoring before: log-softmax and entropy at every position
                log_probs = torch.log_softmax(model(**inputs).logits[:, :-1].float(), dim=-1)
                chosen = log_probs.gather(-1, ids[:, 1:].unsqueeze(-1)).squeeze(-1)
                -(log_probs.exp() * log_probs).sum(-1)
                return (chosen * mask[:, 1:]).sum()

            def after() -> torch.Tensor:
                return target_logprobs(model, inputs, mask, with_entropy=True)[0].sum()
        else:
            def before() -> torch.Tensor:  # the base stage's loss before: transformers' own over every position
                return model(**inputs, labels=labels).loss

            def after() -> torch.Tensor:
                return causal_lm_loss(model, dict(inputs, labels=labels))

        def step(loss_of) -> None:
            loss_of().backward()
            model.zero_grad(set_to_none=True)

        assert torch.allclose(before().detach(), after().detach(), rtol=1e-4)  # the same value either way
        step(before), step(after)  # warm-up
        timed = _alternating({"before": lambda: step(before), "after": lambda: step(after)}, args.repeats)
        results[label] = {"batch": batch, "length": length, "targets": targets,
                          "full_logits_s": round(timed["before"], 4), "target_positions_s": round(timed["after"], 4),
                          "speedup": round(timed["before"] / timed["after"], 2)}
    print(json.dumps(results, indent=2))
    for label in shapes:
        row = results[label]
        print(f"{label}: {row['batch']} x {row['length']} tokens, {row['targets']} targets each: full logits "
              f"{row['full_logits_s']:.3f} s, target positions {row['target_positions_s']:.3f} s, "
              f"speedup {row['speedup']:.2f}x")


if __name__ == "__main__":
    main()
