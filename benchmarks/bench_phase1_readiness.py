"""Does a base model call phase 1's tools from its in-prompt examples? First turns on phase-1 questions.

    python benchmarks/bench_phase1_readiness.py --base results/base_model [--base OTHER ...] [--n 48]
        [--temperature 0 --temperature 1] [--corpus-questions]

Phase-1 IRL (teacher IRL with the pointing tools only) can only reinforce tool use that the base already tries:
its tools are known only from the two examples in its system prompt. For each base and temperature this decodes
the first assistant turn of ``--n`` phase-1 training questions (the profile's phase-1 system prompt and tools,
the question after its image) and parses it as the rollout loop does, against the served tools' signatures.
It prints, per base and temperature: the share of turns that write a ``<tool_call>``, that name a phase-1 tool,
whose calls all bind (name and arguments), and that answer directly; then the names most often called and a few
turns. Needs the profile's training split (``snakemake results/data/train/records.parquet``). Nothing is trained.

With ``--corpus-questions`` each base is also asked, under the same system prompt and images, questions in the base
corpus's own form (``Where are the red can and the box?``): a base that calls the tool on those and not on the
benchmark's questions copies the tool from the examples, and fails on the questions' wording. With ``--per-task``,
the benchmark questions' share that names a phase-1 tool is also printed per task.
"""

from __future__ import annotations

import argparse
import collections
import os
import time

os.environ.setdefault("HF_HUB_OFFLINE", "1")


def _phase1_prompt_and_specs(profile):
    from spacetools.agent.prompts import profile_system_prompt
    from spacetools.toolshed.config import method_specs
    from spacetools.toolshed.schema import select_specs

    specs = method_specs(profile.tools.config)
    return profile_system_prompt(profile, specs, "phase1_irl"), select_specs(specs, profile.phase1_irl.tools)


def first_turns(model, processor, conversations: list, temperature: float, seed: int = 0) -> list[str]:
    """The first assistant turn of each conversation (greedy at temperature 0)."""
    import torch

    from spacetools.policy.generation import generate

    torch.manual_seed(seed)
    outputs = generate(model, processor, conversations, max_new_tokens=128, batch_size=16,
                       do_sample=temperature > 0, temperature=temperature or 1.0)
    return [output.text for output in outputs]


def readiness(texts: list[str], specs: list) -> dict:
    """Shares of turns that call, call a phase-1 tool by name, make only calls that bind, or answer."""
    from spacetools.agent.parsing import parse_turn

    names = {spec.name for spec in specs}
    counts, called = collections.Counter(), collections.Counter()
    for text in texts:
        turn = parse_turn(text, specs)
        counts["call"] += bool(turn.calls)
        counts["phase-1 tool"] += any(call.name in names for call in turn.calls)
        counts["all calls bind"] += bool(turn.calls) and all(call.ok for call in turn.calls)
        counts["answer"] += not turn.calls and turn.answer is not None
        called.update(call.name or "(no name)" for call in turn.calls)
    shares = {key: counts[key] / max(1, len(texts)) for key in ("call", "phase-1 tool", "all calls bind", "answer")}
    return {**shares, "names": called.most_common(5)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--profile", default="configs/default.yaml")
    parser.add_argument("--base", action="append", help="a base model directory (repeatable)")
    parser.add_argument("--records", default=None, help="default: the profile's train split")
    parser.add_argument("--n", type=int, default=48)
    parser.add_argument("--temperature", type=float, action="append", help="repeatable; default 0 and 1")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--examples", type=int, default=3)
    parser.add_argument("--corpus-questions", action="store_true",
                        help="also ask questions in the base corpus's form under the same prompt and images")
    parser.add_argument("--per-task", action="store_true", help="the benchmark's phase-1 tool share per task")
    args = parser.parse_args()

    import torch
    from PIL import Image

    from spacetools.agent.prompts import build_messages
    from spacetools.config import load_profile
    from spacetools.policy import load_policy
    from spacetools.train.data import load_records

    torch.set_num_threads(args.threads)
    profile = load_profile(args.profile)
    records_path = args.records or f"{profile.results_dir}/data/train/records.parquet"
    root = os.path.dirname(records_path)
    system_prompt, specs = _phase1_prompt_and_specs(profile)
    records = load_records(records_path, profile.phase1_irl.qa_types, args.n, profile.seed)
    images = [[Image.open(os.path.join(root, p)) for p in r.images] for r in records]
    question_sets = {"benchmark": [build_messages(r.question, i, system_prompt) for r, i in zip(records, images)]}
    if args.corpus_questions:
        import random

        from spacetools.policy.base_corpus import _name_phrase

        rng = random.Random(profile.seed)
        question_sets["corpus"] = [build_messages(f"Where are the {_name_phrase(rng)} and the {_name_phrase(rng)}?",
                                                  i, system_prompt) for i in images]
    print(f"{len(records)} phase-1 questions ({', '.join(profile.phase1_irl.qa_types)}); tools: "
          f"{', '.join(s.name for s in specs)}")
    print(f"{'base':<28} {'questions':>9} {'T':>4} {'call':>6} {'phase-1 tool':>13} {'all bind':>9} {'answer':>7} "
          f"{'s':>6}  names")
    for base in args.base or [f"{profile.results_dir}/base_model"]:
        model, processor = load_policy(base)
        for asked, conversations in question_sets.items():
            for temperature in args.temperature or [0.0, 1.0]:
                start = time.perf_counter()
                texts = first_turns(model, processor, conversations, temperature)
                shares = readiness(texts, specs)
                print(f"{base:<28} {asked:>9} {temperature:>4g} {shares['call']:>6.2f} {shares['phase-1 tool']:>13.2f} "
                      f"{shares['all calls bind']:>9.2f} {shares['answer']:>7.2f} "
                      f"{time.perf_counter() - start:>6.1f}  {shares['names']}")
                if args.per_task and asked == "benchmark":
                    by_task: dict = collections.defaultdict(list)
                    for record, text in zip(records, texts):
                        by_task[record.qa_type].append(text)
                    print("    phase-1 tool by task: " + ", ".join(
                        f"{task} {readiness(group, specs)['phase-1 tool']:.2f} ({len(group)})"
                        for task, group in sorted(by_task.items())))
                for text in texts[:args.examples]:
                    print("    " + text[:160].replace("\n", " | "))


if __name__ == "__main__":
    main()
