"""Score a policy's outputs on a split and write per-sample records plus per-column scores.

Any answerer fits: a reference policy, a scripted teacher or a model driven through the rollout loop
produces one text per record; :func:`score_outputs` scores each with the rewards library and
:func:`write_evaluation` writes ``samples.jsonl`` and ``scores.json`` atomically.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any

from ..io import write_json_atomic, write_text_atomic
from ..rewards import score
from .columns import aggregate

# Evaluation scores points as the official benchmarks do: inside the target region or not.
EVAL_POINT_METRIC = "binary"


def score_output(record: Any, output_text: str, point_metric: str = EVAL_POINT_METRIC) -> dict:
    """One sample's score record: ids, the output, the reward, its reason and every metric."""
    ground_truth = dict(record.scoring_ground_truth())
    if record.task_type == "point":
        ground_truth.setdefault("metric", point_metric)
    result = score(record.task_type, output_text, ground_truth)
    return {
        "id": record.id, "qa_type": record.qa_type, "task_type": record.task_type, "split": record.split,
        "output": output_text, "value": result.value, "reason": result.reason, **result.metrics,
    }


def score_outputs(records: Iterable[Any], answer: Callable[[Any], str]) -> list[dict]:
    """Score ``answer(record)`` for every record; an answerer that raises scores 0 with the reason."""
    samples = []
    for record in records:
        try:
            text = answer(record)
        except Exception as error:  # noqa: BLE001 - one failing sample must not lose the others
            sample = score_output(record, "")
            sample.update(value=0.0, reason=f"answerer failed: {type(error).__name__}: {error}")
            samples.append(sample)
            continue
        samples.append(score_output(record, text))
    return samples


def write_evaluation(samples: list[Mapping], out_dir: str | Path, model: str, split: str, group: str = "",
                     extra: Mapping | None = None) -> dict:
    """Write ``samples.jsonl`` and ``scores.json`` (main-table columns) under ``out_dir``.

    ``extra`` adds fields to ``scores.json`` (the policy spec, mode and settings of the run); samples that
    carry ``tool_calls`` / ``tool_errors`` / ``stop_reason`` also give a ``tool_use`` summary.
    """
    out_dir = Path(out_dir)
    write_text_atomic(out_dir / "samples.jsonl", "".join(json.dumps(s, default=str) + "\n" for s in samples))
    per_qa_type: dict[str, dict] = {}
    for sample in samples:
        entry = per_qa_type.setdefault(sample["qa_type"], {"n": 0, "sum": 0.0})
        entry["n"] += 1
        entry["sum"] += float(sample["value"])
    scores = {
        "model": model, "split": split, "group": group, "n": len(samples),
        "columns": aggregate(samples),
        "qa_types": {k: {"n": v["n"], "mean": v["sum"] / v["n"]} for k, v in sorted(per_qa_type.items())},
    }
    if samples and all("tool_calls" in sample for sample in samples):
        stops: dict[str, int] = {}
        for sample in samples:
            stops[str(sample.get("stop_reason"))] = stops.get(str(sample.get("stop_reason")), 0) + 1
        scores["tool_use"] = {
            "mean_tool_calls": sum(s["tool_calls"] for s in samples) / len(samples),
            "samples_with_tool_calls": sum(1 for s in samples if s["tool_calls"]),
            "tool_error_rate": (sum(s.get("tool_errors", 0) for s in samples)
                                / max(1, sum(s["tool_calls"] for s in samples))),
            "stop_reasons": dict(sorted(stops.items())),
        }
        names = sum(s.get("name_arguments", 0) for s in samples)
        if names:  # the share of obj_name arguments that name something of the question
            scores["tool_use"]["name_arguments"] = names
            scores["tool_use"]["name_argument_grounding"] = sum(s.get("name_arguments_in_question", 0)
                                                                for s in samples) / names
    scores.update(dict(extra or {}))
    write_json_atomic(out_dir / "scores.json", scores)
    return scores
