"""Where a base's relation answers go wrong: each step of a ``tool_example`` relation, against the reference.

The base is asked held-out relation questions of the corpus ("Which is further left: the A or the B?") with its
made-up tool. Its calling turn's ``<think>`` is its own (a ``planned`` base plans the comparison there), its calls
and the tool's responses are the reference's; then it continues freely. Each step of its final ``<think>`` is
checked against the reference's: both points written back, the axis, the two coordinates zero-padded, the column
marks, the sign asked, the verdict, and the answer. An ``axes`` base compares both axes, then copies its plan and
picks the asked axis: ``question_copied`` counts calling turns that copy the question whole, ``coordinates`` and
``marks`` both axis lines right, ``axis`` and ``sign`` its pick, and ``plan_copied`` a final plan equal to its own
calling turn's. Greedy decoding, one thread.

    python benchmarks/bench_relation_steps.py --base results/base_model --n 200 --scratchpad planned
"""

from __future__ import annotations

import argparse
import json
import re

STEP = re.compile(r" ([xy]) (\d{3}\.\d{3}) vs (\d{3}\.\d{3}): ([=<> ]+), asked ([<>]): (.+?)</think>")
PLAN = re.compile(r"Then compare ([xy]), asked ([<>]), answer (a name|yes or no)\.")
POINTS = re.compile(r"\(([\d.]+), ([\d.]+)\)")
AXES_PLAN = re.compile(r"Asked [xy] [<>], answer (?:a name|yes or no)\.")
AXES_LINES = re.compile(r"x (\d{3}\.\d{3}) vs (\d{3}\.\d{3}): [=<> ]+ found x ([<>=])\. "
                        r"y (\d{3}\.\d{3}) vs (\d{3}\.\d{3}): [=<> ]+ found y ([<>=])\.")
AXES_PICK = re.compile(r"found ([xy]) ([<>=]), asked ([xy]) ([<>]): (.+?)</think>")


def _axes_steps(reference: str, text: str, own_plan: str | None, counts: dict) -> None:
    """Counts the steps of an ``axes`` comparison (:func:`spacetools.policy.base_corpus._axes_relation`)."""
    want_lines, got_lines = AXES_LINES.search(reference), AXES_LINES.search(text)
    want, got = AXES_PICK.search(reference), AXES_PICK.search(text)
    if want_lines and got_lines:
        counts["coordinates"] += want_lines.group(1, 2, 4, 5) == got_lines.group(1, 2, 4, 5)
        counts["marks"] += want_lines.group(3, 6) == got_lines.group(3, 6)
    copied = AXES_PLAN.findall(text)
    counts["plan_copied"] += bool(own_plan and copied and copied[-1] == own_plan)
    if want and got:
        counts["compared"] += 1
        counts["axis"] += want.group(1) == got.group(1)
        counts["found"] += want.group(2) == got.group(2)
        counts["sign"] += want.group(4) == got.group(4)
        counts["verdict"] += want.group(5).strip() == got.group(5).strip()


def _text(content) -> str:
    return content if isinstance(content, str) else " ".join(b.get("text", "") for b in content)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--base", required=True, help="a base-model policy directory")
    parser.add_argument("--n", type=int, default=200, help="tool_example items drawn (about a quarter are relations)")
    parser.add_argument("--scratchpad", default="aligned", help="the base's base_model.compare_scratchpad")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--show", type=int, default=4, help="print this many outputs beside their references")
    args = parser.parse_args()

    import torch

    from spacetools.policy import load_policy
    from spacetools.policy.base_corpus import BaseCorpus, extract_answer, first_thinks, own_first_think
    from spacetools.policy.generation import generate

    torch.set_num_threads(args.threads)
    model, processor = load_policy(args.base)
    model.eval()
    corpus = BaseCorpus(seed=1234, split="probe", compare_scratchpad=args.scratchpad)
    items = [i for i in corpus.items_of(("tool_example",), args.n) if i.meta["form"] == "relation"]
    axes = args.scratchpad == "axes"
    thinks = first_thinks(model, processor, items)
    asked = [own_first_think(item, think) for item, think in zip(items, thinks)]
    outputs = generate(model, processor, [i.messages[:-1] for i in asked], tools=[i.tools for i in asked],
                       max_new_tokens=170 if axes else 110, batch_size=16)
    counts = {key: 0 for key in ("relations", "plan_written", "plan_right", "points", "compared", "axis",
                                 "coordinates", "marks", "sign", "verdict", "answer", "plan_copied", "found", "question_copied")}
    plan_pattern = AXES_PLAN if axes else PLAN
    for number, (item, think, output) in enumerate(zip(items, thinks, outputs)):
        reference, text = _text(item.messages[-1]["content"]), output.text
        counts["relations"] += 1
        own_plan, reference_plan = plan_pattern.search(think or ""), plan_pattern.search(_text(item.messages[2]["content"]))
        counts["plan_written"] += own_plan is not None
        counts["question_copied"] += f"Then compare: {_text(item.messages[1]['content']).strip()} " in (think or "")
        counts["plan_right"] += bool(own_plan and reference_plan and own_plan.group(0) == reference_plan.group(0))
        counts["points"] += POINTS.findall(reference)[:2] == POINTS.findall(text)[:2]
        want, got = STEP.search(reference), STEP.search(text)
        if axes:
            _axes_steps(reference, text, own_plan.group(0) if own_plan else None, counts)
        elif want and got:
            counts["compared"] += 1
            counts["axis"] += want.group(1) == got.group(1)
            counts["coordinates"] += want.group(2, 3) == got.group(2, 3)
            counts["marks"] += want.group(4).strip() == got.group(4).strip()
            counts["sign"] += want.group(5) == got.group(5)
            counts["verdict"] += want.group(6).strip() == got.group(6).strip()
        counts["answer"] += extract_answer(text) == item.answer
        if number < args.show:
            print(f"question: {_text(item.messages[1]['content']).strip()}\nits plan: {think}\n"
                  f"reference: {reference}\noutput:    {text}\n")
    total = max(1, counts["relations"])
    print(json.dumps({**counts, **{f"{k}_rate": round(v / total, 3) for k, v in counts.items() if k != "relations"}}))


if __name__ == "__main__":
    main()
