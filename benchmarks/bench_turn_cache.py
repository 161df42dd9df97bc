"""Cross-turn KV reuse in a real evaluation: the same records, checkpoint and tools, with and without it, in one run.

Runs ``spacetools.eval.runner.run_evaluation`` (the rollout loop, the profile's tools served once and shared,
their result cache off) on ``--per-task`` records of each task of a split, first with ``reuse_turns`` off and
then on, and prints the wall time of each, their ratio, the generation calls, and how many trajectories came out
identical turn for turn (greedy decoding: reuse changes float rounding only).

``--sampler rl``: the records are rolled out as stage 2 samples them (``TokenPolicy`` at the stage's
temperature, one random stream per rollout and turn), the policy GRPO's rollouts use; the prompt is the profile's
stage-2 prompt.

``--compare compact``: both runs reuse, the first decoding every batch until its longest row stops, the second
leaving out the rows that have stopped every ``spacetools.policy.generation.COMPACT_EVERY`` tokens.

``--compare window``: both runs reuse, the first with the rollout loop's old gathering window (10 ms) and the
second with its default (up to 1 s, at most a tenth of the last generation call), which merges conversations
that come back from their tools a little apart into one generation call.

Usage: python benchmarks/bench_turn_cache.py [--model results/train/dirl/final]
           [--records results/data/test/records.parquet] [--per-task 4] [--threads 2] [--compare reuse|window|compact]
           [--sampler greedy|rl]
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("RAY_AUTH_MODE", "disabled")


def _named_rollouts():
    from spacetools.train.rollout import ROLLOUT_KEY, TokenPolicy

    class NamedRollouts(TokenPolicy):
        """Names each rollout by its question, as GRPO names its rollouts, so both runs draw the same noise."""

        def generate(self, conversations, max_new_tokens=None):
            for conversation in conversations:
                user = next(m for m in conversation if m.get("role") == "user")
                items = user["content"] if isinstance(user["content"], list) else [{"text": user["content"]}]
                name = [str(item.get("text") or item.get("image")) for item in items
                        if isinstance(item.get("text") or item.get("image"), str)]
                user.setdefault(ROLLOUT_KEY, "|".join(name))
            return super().generate(conversations, max_new_tokens)

    return NamedRollouts


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default="results/train/dirl/final")
    parser.add_argument("--records", default="results/data/test/records.parquet")
    parser.add_argument("--profile", default="configs/default.yaml")
    parser.add_argument("--per-task", type=int, default=4, help="records of each task (11 tasks)")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--compare", choices=("reuse", "window", "compact"), default="reuse")
    parser.add_argument("--sampler", choices=("greedy", "rl"), default="greedy")
    args = parser.parse_args()

    import torch

    from spacetools.agent.trajectory import read_trajectories
    from spacetools.benchmarks import read_records
    from spacetools.config import load_profile
    from spacetools.eval.runner import EvalSettings, _open_toolshed, _trained_prompt, run_evaluation
    from spacetools.policy import load_policy

    torch.set_num_threads(args.threads)
    profile = load_profile(args.profile)
    records = read_records(args.records)
    root = os.path.dirname(os.path.abspath(args.records))
    spec = f"checkpoint:{args.model}"
    trained = _trained_prompt(spec) or {}
    client, started = _open_toolshed(profile, None, trained.get("tools"))
    results, texts = {}, {}
    try:
        client.set_caching(False, clear=True)
        from spacetools.policy import generation

        compact_every = generation.COMPACT_EVERY
        variants = {"reuse": {"full_prefill": {"reuse_turns": False}, "reuse": {"reuse_turns": True}},
                    "window": {"window_10ms": {"batch_window_s": 0.01}, "window_default": {}},
                    "compact": {"no_compaction": {"compact_every": 0},
                                "compaction": {"compact_every": compact_every}}}[args.compare]
        for name, options in variants.items():
            options = dict(options)
            generation.COMPACT_EVERY = options.pop("compact_every", compact_every)
            settings = EvalSettings.from_profile(profile, max_samples_per_task=args.per_task, **options)
            policy = spec
            if args.sampler == "rl":
                model, processor = load_policy(args.model)
                policy = _named_rollouts()(model, processor, temperature=profile.stage2_irl.temperature,
                                           seed=profile.seed, batch_size=settings.batch_size,
                                           max_new_tokens=settings.max_new_tokens,
                                           reuse_turns=settings.reuse_turns, name="stage-2 sampler")
            with tempfile.TemporaryDirectory() as out:
                started_at = time.perf_counter()
                scores = run_evaluation(records, out, profile=profile, policy=policy, toolshed=client,
                                        settings=settings, records_root=root, progress=False)
                wall = time.perf_counter() - started_at
                trajectories = read_trajectories(out)
            texts[name] = {t.id: [turn.text for turn in t.turns] for t in trajectories}
            turns = [turn for t in trajectories for turn in t.turns]
            calls = {(turn.index, round(turn.generation_s or 0.0, 6)) for turn in turns}  # one per generation call
            results[name] = {"wall_s": round(wall, 1), "conversations": len(trajectories), "turns": len(turns),
                             "generation_calls": len(calls),
                             "generated_tokens": sum(turn.num_tokens or 0 for turn in turns),
                             "columns": {k: round(v["score"], 1) for k, v in scores["columns"].items()}}
    finally:
        if started:
            client.close()
    before, after = variants
    same = sum(texts[after].get(key) == value for key, value in texts[before].items())
    ratio = results[before]["wall_s"] / results[after]["wall_s"]
    print(json.dumps({"model": args.model, "records": args.records, "per_task": args.per_task, "sampler": args.sampler,
                      "threads": args.threads, **results, "identical_trajectories": same}, indent=2))
    print(f"{before} {results[before]['wall_s']:.1f} s | {after} {results[after]['wall_s']:.1f} s | "
          f"{after} is {ratio:.2f}x faster | identical trajectories: {same} of {len(texts[before])}")


if __name__ == "__main__":
    main()
