"""Training forward+backward with the LM head at the target positions only, against the full logits (one run);
and a right-padded batch without its attention mask (SDPA's causal kernel), against the masked forward.

    python benchmarks/bench_scoring.py --model results/base_model [--threads 2] [--batch 8]
        [--teaching-set results/traces/teaching_set/trl.jsonl]

The baselines are the code this replaced: GRPO's log-softmax and entropy over every position, and the base
stage's ``model(**batch).loss``. Two shapes: a GRPO micro-batch (long context, a short answer: ``--length 700 --targets 60``, stage 2's rollouts) and
a base-corpus batch (``--pretrain-batch 5 --pretrain-length 300 --pretrain-targets 60``: after the curriculum about
22% of a batch's tokens are answer tokens). Each is timed alternately, the fastest of
``--repeats`` kept; the printed ratios are full / target-only from this one run.

The padding comparison takes ``--padded-batches`` batches of ``--batch`` dialogues of the teaching set at random (the
SFT stage's batches, images included) or, without one, right-padded random ids of ``--length`` to twice that; the ratio
is masked / unmasked, the sum over the batches.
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
    parser.add_argument("--teaching-set", help="an SFT teaching set (trl.jsonl) for the padding comparison")
    parser.add_argument("--padded-batches", type=int, default=3)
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
    results["right_padded_batches"] = _padding_comparison(model, args, generator)
    print(json.dumps(results, indent=2))
    for label in shapes:
        row = results[label]
        print(f"{label}: {row['batch']} x {row['length']} tokens, {row['targets']} targets each: full logits "
              f"{row['full_logits_s']:.3f} s, target positions {row['target_positions_s']:.3f} s, "
              f"speedup {row['speedup']:.2f}x")
    row = results["right_padded_batches"]
    print(f"right-padded batches ({row['source']}, shapes {row['shapes']}): with the attention mask "
          f"{row['masked_s']:.2f} s, without it {row['causal_s']:.2f} s, speedup {row['speedup']:.2f}x")


def _padding_comparison(model, args, generator) -> dict:
    """Forward+backward of right-padded batches with and without their attention mask (same loss asserted)."""
    import random

    import torch

    from spacetools.policy.scoring import causal_inputs

    if args.teaching_set:
        from pathlib import Path

        from spacetools.policy import load_policy
        from spacetools.train import data
        from spacetools.train.sft import ConversationCollator

        _, processor = load_policy(args.model)
        conversations = data.read_teaching_set(Path(args.teaching_set), 0)
        sample = random.Random(0).sample
        collate = ConversationCollator(processor)
        batches = [collate([{"messages": c} for c in sample(conversations, args.batch)])
                   for _ in range(args.padded_batches)]
        source = args.teaching_set
    else:
        batches = []
        for _ in range(args.padded_batches):
            lengths = torch.randint(args.length, 2 * args.length, (args.batch,), generator=generator)
            ids = torch.randint(20, len(model.get_input_embeddings().weight) - 1, (args.batch, int(lengths.max())),
                                generator=generator)
            mask = (torch.arange(ids.shape[1])[None] < lengths[:, None]).long()
            batches.append({"input_ids": ids * mask, "attention_mask": mask, "labels": ids.masked_fill(mask == 0, -100)})
        source = "random ids"

    def step(batch) -> float:
        loss = model(**batch).loss
        loss.backward()
        model.zero_grad(set_to_none=True)
        return loss.item()

    for batch in batches:
        assert abs(step(batch) - step(causal_inputs(batch))) < 1e-4  # the same loss either way (and a warm-up)
    timed = {"masked": 0.0, "causal": 0.0}
    for batch in batches:
        best = _alternating({"masked": lambda batch=batch: step(batch),
                             "causal": lambda batch=batch: step(causal_inputs(batch))}, max(1, args.repeats // 2))
        timed = {name: timed[name] + best[name] for name in timed}
    return {"source": source, "shapes": [list(b["input_ids"].shape) for b in batches],
            "real_token_fraction": round(sum(float(b["attention_mask"].float().mean()) for b in batches) / len(batches), 3),
            "masked_s": round(timed["masked"], 3), "causal_s": round(timed["causal"], 3),
            "speedup": round(timed["masked"] / timed["causal"], 2)}


if __name__ == "__main__":
    main()
