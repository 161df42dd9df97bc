"""Assemble per-model score files into the paper's tables, as CSV and as a figure, beside the published numbers.

A score file is the JSON that evaluation writes for one model on one split:
``{"model": name, "split": split, "group": row group, "columns": {header: {"score", "n"}}}``. Each table
is a fixed list of rows (our model names, the paper's labels) and columns that read main-table headers;
a row whose model was not evaluated is left out and named in the notes, never filled in. The paper's
numbers (``paper_reference.csv``, package data) are drawn in a separate panel labelled as published, and
never enter a measured CSV. :func:`check_tables` re-derives every measured cell from its score file.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Iterable, Mapping, Sequence
from importlib import resources
from pathlib import Path
from typing import Any

import pandas as pd

from .columns import MAIN_TABLE_HEADERS

PAPER_REFERENCE_FILE = "paper_reference.csv"
MAIN_ID_COLUMNS = ("group", "model", "split")

#: Row order and groups of the main table; models not listed keep their score file's group and come last.
MAIN_TABLE_ROWS: tuple[tuple[str, str], ...] = (
    ("dirl", "SpaceTools (DIRL)"),
    ("tool_free_sft", "Tool-free fine-tuning"), ("tool_free_rl", "Tool-free fine-tuning"),
    ("base", "Untrained base"), ("base_cot", "Untrained base"), ("base_toolshed", "Untrained base"),
    ("scripted_teacher", "Teachers with Toolshed"),
    ("oracle", "reference"), ("chance", "reference"),
)


# ------------------------------------------------------------------------------------------- score files
def load_scores(paths: Iterable[str | Path]) -> list[dict]:
    """Read score files; a missing file is an error naming it."""
    loaded = []
    for path in paths:
        path = Path(path)
        if not path.exists():
            raise FileNotFoundError(f"score file {path} does not exist")
        loaded.append(json.loads(path.read_text()))
    return loaded


def load_available_scores(paths: Iterable[str | Path]) -> tuple[list[dict], list[str]]:
    """(score files that exist, notes naming those that do not): tables show what was run."""
    loaded, notes = [], []
    for path in paths:
        path = Path(path)
        if path.exists():
            loaded.append(json.loads(path.read_text()))
        else:
            notes.append(f"not evaluated: {path}")
    return loaded, notes


def _score_of(entry: Mapping | None, header: str) -> float:
    """One column's percent from a score file entry (NaN when absent or without samples)."""
    if entry is None:
        return math.nan
    value = entry.get("columns", {}).get(header, {}).get("score")
    return round(float(value), 2) if value is not None else math.nan


def build_table(scores: Iterable[dict], headers: Iterable[str] = MAIN_TABLE_HEADERS) -> pd.DataFrame:
    """One row per (model, split); columns are the headers, values percent rounded to 2 decimals.

    >>> row = {"model": "oracle", "split": "test", "group": "reference",
    ...        "columns": {"BLINK Depth": {"score": 100.0, "n": 4}}}
    >>> build_table([row], ["BLINK Depth", "RefSpatial"]).to_dict("records")
    [{'group': 'reference', 'model': 'oracle', 'split': 'test', 'BLINK Depth': 100.0, 'RefSpatial': nan}]
    """
    headers = list(headers)
    rows = []
    for entry in scores:
        row = {"group": entry.get("group", ""), "model": entry["model"], "split": entry.get("split", "")}
        for header in headers:
            row[header] = _score_of(entry, header)
        rows.append(row)
    return pd.DataFrame(rows, columns=[*MAIN_ID_COLUMNS, *headers])


def main_table(score_files: Sequence[str | Path]) -> TableResult:
    """The paper's Table 2 for every evaluated model, in the canonical row order and groups."""
    scores, notes = load_available_scores(score_files)
    order = {model: position for position, (model, _group) in enumerate(MAIN_TABLE_ROWS)}
    groups = dict(MAIN_TABLE_ROWS)
    for entry in scores:
        entry["group"] = groups.get(entry["model"], entry.get("group") or "other")
    scores.sort(key=lambda e: (order.get(e["model"], len(order)), e["model"], e.get("split", "")))
    return TableResult("main_table", build_table(scores), published_table("main_table"), notes,
                       "Main table (Table 2): normalised accuracy (%)")


# ------------------------------------------------------------------------------------------- published numbers
def paper_reference(table: str | None = None) -> pd.DataFrame:
    """The paper's published numbers in long form (``table, paper_table, latex_label, group, label, model,
    column, value, text``), optionally for one of our tables.

    >>> reference = paper_reference("main_table")
    >>> float(reference[(reference.model == "dirl") & (reference.column == "RoboSpatial Overall")].value.iloc[0])
    70.0
    """
    with resources.files("spacetools.eval").joinpath(PAPER_REFERENCE_FILE).open() as handle:
        frame = pd.read_csv(handle, keep_default_na=False, na_values={"value": [""]},
                            dtype={"model": str, "text": str, "group": str})
    return frame[frame.table == table].reset_index(drop=True) if table else frame


def copy_paper_reference(out: str | Path) -> Path:
    """Write the published numbers to ``out`` (``{R}/paper_reference.csv``), atomically."""
    from ..io import atomic_path

    with atomic_path(out) as temporary:
        paper_reference().to_csv(temporary, index=False)
    return Path(out)


def published_table(table: str) -> pd.DataFrame:
    """One of our tables' published rows in wide form (``paper_table, group, label, model`` + columns)."""
    reference = paper_reference(table)
    if reference.empty:
        return pd.DataFrame()
    keys = ["paper_table", "group", "label", "model"]
    rows: dict[tuple, dict] = {}
    for record in reference.itertuples(index=False):
        key = tuple(getattr(record, k) for k in keys)
        rows.setdefault(key, dict(zip(keys, key)))[record.column] = record.value
    return pd.DataFrame(list(rows.values()), columns=[*keys, *dict.fromkeys(reference.column)])


# ------------------------------------------------------------------------------------------- generic score tables
@dataclasses.dataclass(frozen=True)
class Row:
    """One row of a table: our model name, the paper's label, its group and fixed flags (recipe checkmarks)."""

    model: str
    label: str
    group: str = ""
    flags: Mapping[str, int] = dataclasses.field(default_factory=dict)
    paper_table: str = ""


@dataclasses.dataclass(frozen=True)
class ScoreTable:
    """A table whose cells read main-table headers from score files (``columns``: output name -> header)."""

    name: str
    title: str
    rows: tuple[Row, ...]
    columns: Mapping[str, str]
    flags: tuple[str, ...] = ()
    mean: str = ""  # name of a column holding the mean of ``columns`` (Table 4's "Mean")

    @property
    def id_columns(self) -> list[str]:
        return ["paper_table", "group", "label", "model", "split"]

    def output_columns(self) -> list[str]:
        return [*self.id_columns, *self.flags, *self.columns, *([self.mean] if self.mean else [])]


@dataclasses.dataclass
class TableResult:
    """A measured table, its published counterpart (never mixed) and notes on what is missing."""

    name: str
    measured: pd.DataFrame
    published: pd.DataFrame
    notes: list[str]
    title: str = ""
    #: Training curves shown under the table (``{variant: frame with step, reward}``).
    curves: dict = dataclasses.field(default_factory=dict)

    def panels(self) -> list[tuple[str, pd.DataFrame]]:
        """The figure's panels: measured rows first, then the published ones under their own title."""
        if self.name == "toolshed_tables":
            return toolshed_panels(self)
        return [(f"Measured here: {self.title}", self.measured),
                ("Published in the paper (not measured here)", self.published)]

    def write(self, csv_path: str | Path, png_path: str | Path | None = None) -> None:
        """The measured rows to ``csv_path``; the figure (measured beside published) to ``png_path``."""
        from ..io import atomic_path

        with atomic_path(csv_path) as temporary:
            self.measured.to_csv(temporary, index=False)
        if png_path:
            plot_panels(png_path, self.panels(), notes=self.notes, curves=self.curves)


def _index_scores(scores: Iterable[dict], split: str | None) -> dict[str, dict]:
    indexed: dict[str, dict] = {}
    for entry in scores:
        if split is None or entry.get("split") == split:
            indexed.setdefault(entry["model"], entry)
    return indexed


def score_table(spec: ScoreTable, score_files: Sequence[str | Path], split: str | None = None) -> TableResult:
    """Fill ``spec``'s rows from the score files that exist (one split); missing models go to the notes."""
    scores, notes = load_available_scores(score_files)
    indexed = _index_scores(scores, split)
    rows = []
    for row in spec.rows:
        entry = indexed.get(row.model)
        if entry is None:
            notes.append(f"{row.label} ({row.model}): no score file for this table")
            continue
        values = {"paper_table": row.paper_table, "group": row.group, "label": row.label, "model": row.model,
                  "split": entry.get("split", "")}
        values.update({flag: int(row.flags.get(flag, 0)) for flag in spec.flags})
        values.update({name: _score_of(entry, header) for name, header in spec.columns.items()})
        if spec.mean:
            values[spec.mean] = _mean([values[name] for name in spec.columns])
        rows.append(values)
    measured = pd.DataFrame(rows, columns=spec.output_columns())
    return TableResult(spec.name, measured, published_table(spec.name), notes, spec.title)


def _mean(values: Sequence[float]) -> float:
    return round(sum(values) / len(values), 2) if values and not any(math.isnan(v) for v in values) else math.nan


_RECIPE = ("IRL-T", "Univ-T", "S2-IRL")


def _recipe(irl_teacher: int, universal_teacher: int, stage2: int) -> dict[str, int]:
    return dict(zip(_RECIPE, (irl_teacher, universal_teacher, stage2)))


ABLATION_TABLE = ScoreTable(
    "ablation_table", "Ablation on training recipes (Tables 4 and 12)",
    rows=(
        Row("dirl", "SpaceTools (DIRL)", "with Interactive RL", _recipe(1, 1, 1), "Table 4"),
        Row("wo_irl_teacher", "w/o IRL Teacher", "with Interactive RL", _recipe(0, 1, 1), "Table 4"),
        Row("wo_universal_teacher", "w/o Univ. Teacher", "with Interactive RL", _recipe(1, 0, 1), "Table 4"),
        Row("wo_stage2_irl", "w/o Stage 2 IRL", "with Interactive RL", _recipe(1, 1, 0), "Table 4"),
        Row("tool_sft", "Tool SFT", "without Interactive RL", _recipe(0, 1, 0), "Table 4"),
        Row("tool_nirl", "Tool NIRL", "without Interactive RL", _recipe(0, 1, 0), "Table 4"),
        Row("dirl", "SpaceTools (DIRL)", "", _recipe(1, 1, 1), "Table 12"),
        Row("direct_irl", "Direct IRL All.", "", _recipe(0, 0, 1), "Table 12"),
    ),
    columns={"RoboSpatial": "RoboSpatial Overall", "RefSpatial": "RefSpatial", "Pose": "BOP-ASK Pose"},
    flags=_RECIPE, mean="Mean")

INTERACTIVE_RL_TABLE = ScoreTable(
    "interactive_rl_table", "Inference variants and fine-tuned models (Table 11)",
    rows=(
        Row("base", "Direct Inference", "Inference Baseline (no fine-tuning)", paper_table="Table 11"),
        Row("base_cot", "CoT", "Inference Baseline (no fine-tuning)", paper_table="Table 11"),
        Row("base_toolshed", "+Toolshed", "Inference Baseline (no fine-tuning)", paper_table="Table 11"),
        Row("tool_free_sft", "Tool-free SFT", "Fine-tuned", paper_table="Table 11"),
        Row("tool_free_rl", "Tool-free RL", "Fine-tuned", paper_table="Table 11"),
        Row("single_tool_irl", "Tool IRL", "Fine-tuned", paper_table="Table 11"),
    ),
    columns={"RoboSpatial VQA": "RoboSpatial VQA", "RoboSpatial Vacant": "RoboSpatial Vacant",
             "RoboSpatial Overall": "RoboSpatial Overall", "RefSpatial": "RefSpatial"})

_REWARD_FLAGS = ("Norm.", "Clip.", "Format", "Example in Prompt")


def _reward_rows() -> tuple[Row, ...]:
    rows = []
    for metric, label in (("nndc", "NNDC (Ours)"), ("nsdh", "NSDH"), ("nac", "NAC"), ("binary", "Binary")):
        group = label.split(" ")[0]
        rows.append(Row(f"reward_{metric}", label, group, dict(zip(_REWARD_FLAGS, (1, 1, 0, 1))), "Table 13"))
        if metric == "binary":
            continue
        variants = [("noclip", "w/o Clip.", (1, 0, 0, 1)), ("nonorm", "w/o Norm.", (0, 1, 0, 1))]
        if metric == "nndc":
            variants += [("format", "w Format.", (1, 1, 1, 1)), ("noexample", "w/o Example.", (1, 1, 0, 0))]
        for suffix, text, flags in variants:
            rows.append(Row(f"reward_{metric}_{suffix}", f"{group} {text}", group, dict(zip(_REWARD_FLAGS, flags)),
                            "Table 13"))
    return tuple(rows)


REWARD_ABLATION_TABLE = ScoreTable(
    "reward_ablation", "Reward and prompt design for pointing (Table 13): vacant-space accuracy (%)",
    rows=_reward_rows(), columns={"Acc.": "RoboSpatial Vacant"}, flags=_REWARD_FLAGS)

#: Table 14's count columns and the qa_types they count in a variant's training data.
COMPOSITION_COLUMNS = {"Config.": "robospatial_configuration", "Compat.": "robospatial_compatibility",
                       "Ground.": "grounding", "Vacant": "robospatial_vacant"}

DATA_COMPOSITION_TABLE = ScoreTable(
    "data_composition", "Tool IRL under different data compositions (Table 14)",
    rows=(Row("data_all_v1", "All-v1", paper_table="Table 14"), Row("data_all_v2", "All-v2", paper_table="Table 14"),
          Row("data_all_v3", "All-v3", paper_table="Table 14"),
          Row("data_no_grounding", "w/o Ground.", paper_table="Table 14")),
    columns={"Overall Acc.": "RoboSpatial Overall"})

COMPARISON_COLUMNS = {"RoboSpatial": "RoboSpatial Overall", "BLINK": "BLINK Depth", "RefSpatial": "RefSpatial",
                      "BOP-ASK Pose": "BOP-ASK Pose", "BOP-ASK Grasp (MACE)": "BOP-ASK Grasp-MACE"}
#: Table 5's pairs: (label, model evaluated without tools, the same model with Toolshed).
DEFAULT_COMPARISON_PAIRS = (
    ("Base policy", "base", "base_toolshed"),
    ("Claude", "claude", "claude_toolshed"),
    ("GPT-5", "gpt5", "gpt5_toolshed"),
)


def toolshed_comparison_spec(pairs: Sequence[Sequence[str]] = DEFAULT_COMPARISON_PAIRS) -> ScoreTable:
    """Table 5 for the given (label, without, with) model pairs: each pair gives two rows, tools 0 and 1."""
    rows = []
    for label, without, with_tools in pairs:
        rows.append(Row(without, label, label, {"Toolshed": 0}, "Table 5"))
        rows.append(Row(with_tools, f"{label} + Toolshed", label, {"Toolshed": 1}, "Table 5"))
    return ScoreTable("toolshed_comparison", "Models with and without Toolshed (Table 5)", tuple(rows),
                      COMPARISON_COLUMNS, flags=("Toolshed",))


SCORE_TABLES = {spec.name: spec for spec in (ABLATION_TABLE, INTERACTIVE_RL_TABLE, REWARD_ABLATION_TABLE,
                                             DATA_COMPOSITION_TABLE, toolshed_comparison_spec())}


def ablation_table(score_files: Sequence[str | Path], split: str | None = None) -> TableResult:
    """Tables 4 and 12: recipe checkmarks, RoboSpatial / RefSpatial / Pose and their mean."""
    return score_table(ABLATION_TABLE, score_files, split)


def toolshed_comparison(score_files: Sequence[str | Path], split: str | None = None,
                        pairs: Sequence[Sequence[str]] = DEFAULT_COMPARISON_PAIRS) -> TableResult:
    """Table 5: each model without and with Toolshed; a pair with one side missing shows the side it has."""
    return score_table(toolshed_comparison_spec(pairs), score_files, split)


# ------------------------------------------------------------------------------------------- training logs
#: log.csv columns read (first present wins): the optimiser step and the mean rollout reward of that step.
LOG_STEP_COLUMNS = ("step", "global_step")
LOG_REWARD_COLUMNS = ("reward", "reward_mean", "mean_reward")
TRAINING_COLUMNS = ("train_steps", "train_reward_first", "train_reward_last")


def read_training_log(path: str | Path) -> pd.DataFrame | None:
    """``step, reward`` of a training ``log.csv`` (None when the file or the columns are absent).

    ``train_reward_first`` / ``_last`` in the tables are the means of the first / last tenth of the logged
    steps (at least one step), so one noisy step does not decide them.
    """
    path = Path(path)
    if not path.exists():
        return None
    try:
        frame = pd.read_csv(path)
    except (pd.errors.EmptyDataError, pd.errors.ParserError):
        return None
    step = next((c for c in LOG_STEP_COLUMNS if c in frame), None)
    reward = next((c for c in LOG_REWARD_COLUMNS if c in frame), None)
    if step is None or reward is None:
        return None
    frame = frame[[step, reward]].rename(columns={step: "step", reward: "reward"})
    frame = frame.apply(pd.to_numeric, errors="coerce").dropna()
    return frame if not frame.empty else None


def _training_summary(log: pd.DataFrame | None) -> dict[str, float]:
    if log is None:
        return dict.fromkeys(TRAINING_COLUMNS, math.nan)
    tenth = max(1, len(log) // 10)
    return {"train_steps": float(log.step.max()), "train_reward_first": round(float(log.reward.iloc[:tenth].mean()), 4),
            "train_reward_last": round(float(log.reward.iloc[-tenth:].mean()), 4)}


def _logs_by_variant(log_files: Sequence[str | Path]) -> dict[str, pd.DataFrame]:
    """``{R}/train/{variant}/log.csv`` files keyed by variant (the folder name)."""
    logs = {}
    for path in log_files:
        log = read_training_log(path)
        if log is not None:
            logs[Path(path).parent.name] = log
    return logs


def _with_training(result: TableResult, log_files: Sequence[str | Path]) -> TableResult:
    logs = _logs_by_variant(log_files)
    summaries = [_training_summary(logs.get(model)) for model in result.measured.model]
    for column in TRAINING_COLUMNS:
        result.measured[column] = [summary[column] for summary in summaries]
    result.curves = {model: logs[model] for model in result.measured.model if model in logs}
    return result


def interactive_rl_table(score_files: Sequence[str | Path], log_files: Sequence[str | Path] = (),
                         split: str | None = None) -> TableResult:
    """Table 11: the base with direct / CoT / Toolshed prompting and the fine-tuned variants, plus training
    reward from each variant's ``log.csv`` where it exists."""
    return _with_training(score_table(INTERACTIVE_RL_TABLE, score_files, split), log_files)


def reward_ablation(score_files: Sequence[str | Path], log_files: Sequence[str | Path] = (),
                    split: str | None = None) -> TableResult:
    """Table 13: vacant-space accuracy of the pointing-reward variants, with their training reward."""
    return _with_training(score_table(REWARD_ABLATION_TABLE, score_files, split), log_files)


def read_composition(path: str | Path) -> dict[str, float]:
    """Training samples per qa_type from a JSON file (``{"qa_types": {...}}`` or a flat mapping)."""
    data = json.loads(Path(path).read_text())
    counts = data.get("qa_types", data) if isinstance(data, dict) else {}
    return {str(k): float(v) for k, v in counts.items() if isinstance(v, (int, float))}


def data_composition(score_files: Sequence[str | Path], composition_files: Sequence[str | Path] = (),
                     split: str | None = None) -> TableResult:
    """Table 14: each variant's training mix (from ``{R}/train/{variant}/composition.json``) and its
    RoboSpatial accuracy; counts stay empty where a variant recorded no composition."""
    result = score_table(DATA_COMPOSITION_TABLE, score_files, split)
    compositions = {Path(p).parent.name: read_composition(p) for p in composition_files if Path(p).exists()}
    for model in result.measured.model:
        if model not in compositions:
            result.notes.append(f"{model}: no composition.json; sample counts left empty")
    for column, qa_type in COMPOSITION_COLUMNS.items():
        result.measured.insert(result.measured.columns.get_loc("Overall Acc."), column,
                               [compositions.get(m, {}).get(qa_type, math.nan) for m in result.measured.model])
    return result


# ------------------------------------------------------------------------------------------- Toolshed tables
#: Our benchmark CSVs (``spacetools bench toolshed``) and the columns each table shows.
TOOLSHED_FILES = {
    "Table 8": ("table8_scaling.csv", ["system", "instances"], ["wall_clock_s", "wall_clock_std_s", "speedup_vs_http"]),
    "Table 9": ("table9_pipeline.csv", ["system", "instances"],
                ["wall_clock_s", "wall_clock_std_s", "throughput_pipelines_per_s", "per_pipeline_ms"]),
    "Table 10": ("table10_io.csv", ["step"], ["http_io_ms", "http_io_std_ms", "toolshed_io_ms", "toolshed_io_std_ms"]),
}


def toolshed_tables(toolshed_dir: str | Path) -> TableResult:
    """Tables 8-10 in long form (``paper_table, row, metric, value``) from the Toolshed benchmark CSVs."""
    toolshed_dir = Path(toolshed_dir)
    rows, notes = [], []
    for paper_table, (filename, keys, metrics) in TOOLSHED_FILES.items():
        path = toolshed_dir / filename
        if not path.exists():
            notes.append(f"{paper_table}: {path} not found (run `spacetools bench toolshed`)")
            continue
        frame = pd.read_csv(path)
        for _, record in frame.iterrows():
            label = " ".join(f"{record[k]}" + (" inst" if k == "instances" else "") for k in keys if k in frame)
            for metric in metrics:
                if metric in frame:
                    rows.append({"paper_table": paper_table, "row": label, "metric": metric,
                                 "value": float(record[metric])})
    measured = pd.DataFrame(rows, columns=["paper_table", "row", "metric", "value"])
    reference = paper_reference("toolshed_tables")
    published = reference.rename(columns={"label": "row", "column": "metric"})[["paper_table", "row", "metric",
                                                                                "value", "text"]]
    return TableResult("toolshed_tables", measured, published, notes,
                       "Toolshed scaling, pipeline latency and I/O (Tables 8-10)")


def toolshed_panels(result: TableResult) -> list[tuple[str, pd.DataFrame]]:
    """One wide panel per paper table, measured then published, for the figure."""
    panels = []
    for paper_table in TOOLSHED_FILES:
        for source, frame in (("measured here", result.measured), ("published", result.published)):
            part = frame[frame.paper_table == paper_table]
            if part.empty:
                continue
            rows: dict[str, dict] = {}
            for record in part.itertuples(index=False):
                rows.setdefault(record.row, {"row": record.row})[record.metric] = record.value
            panels.append((f"{paper_table} ({source})", pd.DataFrame(list(rows.values()))))
    return panels


# ------------------------------------------------------------------------------------------- failure breakdown
FAILURE_KINDS = ("tool_error", "planning_error", "reasoning_error", "other_error")
#: Tool-side failures: the tool or its service broke, whatever the call.
TOOL_SIDE_ERRORS = {"tool_exception", "timeout", "actor_crashed", "cancelled", "unavailable", "transport",
                    "unknown_session"}


def is_success(sample: Mapping) -> bool:
    """A sample counts as solved: full marks on choice / yes-no / point (inside the region), a successful grasp
    (MACE > 0.40), pose and box IoU of at least 0.5."""
    if sample.get("task_type") == "grasp":
        return bool(sample.get("success", 0.0))
    if sample.get("task_type") in ("pose", "boxes"):
        return float(sample.get("value", 0.0)) >= 0.5
    return float(sample.get("binary", sample.get("value", 0.0))) >= 1.0


def classify_failure(trajectory: Any, sample: Mapping) -> str:
    """The most direct cause of one failed sample: ``tool_error``, ``planning_error``, ``reasoning_error`` or
    ``other_error`` (the policy or the loop failed).

    Planning: no answer was reached (turn limit, no action) or a malformed / invalid call was never followed
    by a successful call to the same tool. Tool: a tool failed on its side and that tool never succeeded
    afterwards. Reasoning: everything the tools returned was usable, and the final answer was wrong.
    """
    if trajectory is None or trajectory.stop_reason in ("error", "missing"):
        return "other_error"
    if trajectory.stop_reason != "answer":
        return "planning_error"
    calls = [call for turn in trajectory.turns for call in turn.calls]
    tool_failed = planning_failed = False
    for position, call in enumerate(calls):
        if not call.error:
            continue
        tool = (call.name or "").split(".")[0]
        recovered = any(not later.error and (later.name or "").split(".")[0] == tool for later in calls[position + 1:])
        if recovered:
            continue
        if call.error_kind in TOOL_SIDE_ERRORS:
            tool_failed = True
        else:
            planning_failed = True
    if tool_failed:
        return "tool_error"
    if planning_failed:
        return "planning_error"
    return "reasoning_error"


def _setting_of(sample: Mapping) -> str:
    from .columns import MAIN_TABLE_COLUMNS

    for column in MAIN_TABLE_COLUMNS:
        if sample.get("qa_type") in column.qa_types and column.metric != "success":
            return column.name.replace("BOP-ASK Grasp-MACE", "BOP-ASK Grasp")
    return str(sample.get("qa_type"))


def failure_breakdown(eval_dirs: Sequence[str | Path]) -> TableResult:
    """Failures of each evaluated model by primary cause, per benchmark column and over all samples."""
    from spacetools.agent.trajectory import read_trajectories

    rows, notes = [], []
    for directory in eval_dirs:
        directory = Path(directory)
        samples_path = directory / "samples.jsonl"
        if not samples_path.exists():
            notes.append(f"not evaluated: {directory}")
            continue
        samples = [json.loads(line) for line in samples_path.read_text().splitlines() if line.strip()]
        trajectories = {t.id: t for t in read_trajectories(directory)}
        if not trajectories:
            notes.append(f"{directory}: no trajectories.jsonl; failures counted as other_error")
        scores_path = directory / "scores.json"
        meta = json.loads(scores_path.read_text()) if scores_path.exists() else {}
        model, split = meta.get("model", directory.parent.name), meta.get("split", directory.name)
        counts: dict[str, dict[str, int]] = {}
        for sample in samples:
            for setting in (_setting_of(sample), "All"):
                entry = counts.setdefault(setting, {"samples": 0, "failures": 0, **dict.fromkeys(FAILURE_KINDS, 0)})
                entry["samples"] += 1
                if not is_success(sample):
                    entry["failures"] += 1
                    entry[classify_failure(trajectories.get(sample["id"]), sample)] += 1
        for setting in sorted(counts, key=lambda s: (s == "All", s)):
            rows.append({"model": model, "split": split, "setting": setting, **counts[setting]})
    measured = pd.DataFrame(rows, columns=["model", "split", "setting", "samples", "failures", *FAILURE_KINDS])
    return TableResult("failure_breakdown", measured, published_table("failure_breakdown"), notes,
                       "Failures by primary error source")


# ------------------------------------------------------------------------------------------- figures
def plot_table(table: pd.DataFrame, path: str | Path, title: str = "") -> None:
    """Draw the table as a heat map (rows: model/split, columns: benchmark columns) to a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    headers = [c for c in table.columns if c not in MAIN_ID_COLUMNS]
    values = table[headers].to_numpy(dtype=float)
    labels = [f"{m} ({s})" if s else m for m, s in zip(table["model"], table["split"])]
    figure, axis = plt.subplots(figsize=(1.1 * len(headers) + 3, 0.45 * len(labels) + 1.8))
    image = axis.imshow(values, cmap="viridis", vmin=0, vmax=100, aspect="auto")
    axis.set_xticks(range(len(headers)), headers, rotation=35, ha="right", fontsize=8)
    axis.set_yticks(range(len(labels)), labels, fontsize=8)
    for (i, j), value in pd.DataFrame(values).stack(future_stack=True).items():
        text = "–" if math.isnan(value) else f"{value:.1f}"
        axis.text(j, i, text, ha="center", va="center", fontsize=7, color="white" if not value > 60 else "black")
    figure.colorbar(image, ax=axis, label="normalised accuracy (%)")
    if title:
        axis.set_title(title)
    figure.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=130)
    plt.close(figure)


def _cell_text(value: Any) -> str:
    if isinstance(value, float):
        if math.isnan(value):
            return "–"
        return f"{value:.2f}" if abs(value) < 1000 else f"{value:,.0f}"
    return str(value)


def plot_panels(path: str | Path, panels: Sequence[tuple[str, pd.DataFrame]], notes: Sequence[str] = (),
                curves: Mapping[str, pd.DataFrame] | None = None, percent_columns: Iterable[str] = ()) -> None:
    """Render tables as stacked panels (each titled, e.g. measured vs published) to one PNG.

    Cells of ``percent_columns`` (default: every column whose values lie in [0, 100] and is not a flag)
    are shaded by value; ``curves`` (``{variant: frame with step, reward}``) adds a training-reward plot.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [(title, frame) for title, frame in panels if frame is not None]
    heights = [max(1.0, 0.28 * (len(frame) + 2)) if not frame.empty else 0.6 for _, frame in panels]
    if curves:
        heights.append(2.6)
    width = max([1.25 * len(frame.columns) for _, frame in panels if not frame.empty] + [8.0])
    figure, axes = plt.subplots(len(heights), 1, figsize=(min(width, 22), sum(heights) + 0.5 + 0.18 * len(notes)),
                                gridspec_kw={"height_ratios": heights}, squeeze=False)
    colormap = plt.get_cmap("YlGn")
    shade = set(percent_columns)
    for axis, (title, frame) in zip(axes[:, 0], panels):
        axis.axis("off")
        axis.set_title(title, fontsize=9, loc="left", fontweight="bold")
        if frame.empty:
            axis.text(0.0, 0.5, "no rows", fontsize=8, color="gray", transform=axis.transAxes)
            continue
        text = [[_cell_text(v) for v in row] for row in frame.itertuples(index=False)]
        table = axis.table(cellText=text, colLabels=[str(c) for c in frame.columns], loc="center", cellLoc="center")
        table.auto_set_font_size(False)
        table.set_fontsize(7)
        table.auto_set_column_width(list(range(len(frame.columns))))
        for column, name in enumerate(frame.columns):
            values = pd.to_numeric(frame[name], errors="coerce")
            numeric = values.dropna()
            auto = not shade and not numeric.empty and numeric.between(0, 100).all() and not numeric.isin([0, 1]).all()
            if name in shade or (auto and name not in ("split", "instances", "samples", "failures")):
                for row, value in enumerate(values):
                    if not math.isnan(value):
                        table[row + 1, column].set_facecolor(colormap(0.15 + 0.6 * min(max(value, 0), 100) / 100))
    if curves:
        axis = axes[-1, 0]
        for name, log in curves.items():
            axis.plot(log.step, log.reward, label=name, linewidth=1.2)
        axis.set_xlabel("step", fontsize=8)
        axis.set_ylabel("mean rollout reward", fontsize=8)
        axis.set_title("Training reward (log.csv)", fontsize=9, loc="left", fontweight="bold")
        axis.legend(fontsize=7)
    if notes:
        figure.text(0.01, 0.005, "\n".join(notes[:12]) + ("\n…" if len(notes) > 12 else ""), fontsize=6,
                    color="dimgray", va="bottom")
    figure.tight_layout(rect=(0, 0.02 + 0.012 * min(len(notes), 13), 1, 1))
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=130)
    plt.close(figure)


# ------------------------------------------------------------------------------------------- CI check
@dataclasses.dataclass(frozen=True)
class TableCheck:
    """What one table CSV must hold: its columns, which are percents / 0-1 flags / counts."""

    path: str
    columns: tuple[str, ...]
    percent: tuple[str, ...] = ()
    flags: tuple[str, ...] = ()
    counts: tuple[str, ...] = ()
    spec: ScoreTable | None = None


def _score_check(spec: ScoreTable, extra: Sequence[str] = (), counts: Sequence[str] = ()) -> TableCheck:
    columns = spec.output_columns()
    if extra:
        columns = columns + [c for c in extra if c not in columns]
    if counts:  # Table 14's counts sit before its accuracy column
        columns = [c for c in columns if c not in counts]
        position = columns.index("Overall Acc.")
        columns[position:position] = list(counts)
    percent = tuple(spec.columns) + ((spec.mean,) if spec.mean else ())
    return TableCheck(f"tables/{spec.name}.csv", tuple(columns), percent, spec.flags, tuple(counts), spec)


TABLE_CHECKS: dict[str, TableCheck] = {
    "main_table": TableCheck("main_table.csv", (*MAIN_ID_COLUMNS, *MAIN_TABLE_HEADERS), tuple(MAIN_TABLE_HEADERS)),
    "ablation_table": _score_check(ABLATION_TABLE),
    "interactive_rl_table": _score_check(INTERACTIVE_RL_TABLE, TRAINING_COLUMNS),
    "reward_ablation": _score_check(REWARD_ABLATION_TABLE, TRAINING_COLUMNS),
    "data_composition": _score_check(DATA_COMPOSITION_TABLE, counts=tuple(COMPOSITION_COLUMNS)),
    "toolshed_comparison": _score_check(toolshed_comparison_spec()),
    "toolshed_tables": TableCheck("tables/toolshed_tables.csv", ("paper_table", "row", "metric", "value")),
    "failure_breakdown": TableCheck("tables/failure_breakdown.csv",
                                    ("model", "split", "setting", "samples", "failures", *FAILURE_KINDS),
                                    counts=("samples", "failures", *FAILURE_KINDS)),
    "robot_table": TableCheck("tables/robot_table.csv", ()),
}


def _scores_file(results_dir: Path, model: str, split: str) -> Path:
    return results_dir / "eval" / model / split / "scores.json"


def _check_frame(name: str, check: TableCheck, frame: pd.DataFrame, results_dir: Path,
                 required: bool = False) -> list[str]:
    problems = []
    missing = [c for c in check.columns if c not in frame.columns]
    if missing:
        return [f"{name}: missing columns {missing}"]
    if frame.empty:
        return [f"{name}: no rows"] if required else []
    if name == "toolshed_tables":
        values = pd.to_numeric(frame["value"], errors="coerce")
        if values.isna().any() or (values < 0).any() or values.isin([math.inf]).any():
            problems.append(f"{name}: every value must be a finite number >= 0")
    for column in check.percent:
        values = pd.to_numeric(frame[column], errors="coerce")
        bad = values.dropna()[~values.dropna().between(0, 100)]
        if not bad.empty:
            problems.append(f"{name}: {column} outside [0, 100]: {bad.tolist()[:5]}")
    for column in check.flags:
        if not frame[column].isin([0, 1]).all():
            problems.append(f"{name}: {column} must be 0 or 1")
    for column in check.counts:
        values = pd.to_numeric(frame[column], errors="coerce").dropna()
        if (values < 0).any() or (values != values.round()).any():
            problems.append(f"{name}: {column} must be whole counts >= 0")
    if not check.columns:  # a rendered table of another stage: numbers must at least be finite and >= 0
        numeric = frame.select_dtypes("number")
        if numeric.isin([math.inf, -math.inf]).any().any() or (numeric < 0).any().any():
            problems.append(f"{name}: numbers must be finite and >= 0")
    problems += _check_against_scores(name, check, frame, results_dir)
    if name == "failure_breakdown":
        kinds = frame[list(FAILURE_KINDS)].sum(axis=1)
        if (kinds != frame.failures).any() or (frame.failures > frame.samples).any():
            problems.append(f"{name}: failure kinds must add up to failures <= samples")
    return problems


def _check_against_scores(name: str, check: TableCheck, frame: pd.DataFrame, results_dir: Path) -> list[str]:
    """Every measured cell equals what its score file says (the table was not edited or mixed)."""
    if name == "main_table":
        columns = {header: header for header in MAIN_TABLE_HEADERS}
    elif check.spec is not None:
        columns = dict(check.spec.columns)
        known = {(row.model, row.label) for row in check.spec.rows}
        if name != "toolshed_comparison":  # Table 5's pairs are a parameter of the notebook
            unknown = [(m, l) for m, l in zip(frame.model, frame.label) if (m, l) not in known]
            if unknown:
                return [f"{name}: rows not in the table's definition: {unknown[:5]}"]
    else:
        return []
    problems = []
    for _, row in frame.iterrows():
        path = _scores_file(results_dir, str(row["model"]), str(row["split"]))
        if not path.exists():
            problems.append(f"{name}: row {row['model']}/{row['split']} has no score file {path}")
            continue
        entry = json.loads(path.read_text())
        for column, header in columns.items():
            expected, actual = _score_of(entry, header), float(row[column])
            if not (math.isnan(expected) and math.isnan(actual)) and not math.isclose(expected, actual, abs_tol=0.006):
                problems.append(f"{name}: {row['model']} {column} = {actual}, but {path} gives {expected}")
        if check.spec is not None and check.spec.mean:
            mean = _mean([float(row[c]) for c in check.spec.columns])
            if not (math.isnan(mean) and math.isnan(float(row[check.spec.mean]))) and \
                    not math.isclose(mean, float(row[check.spec.mean]), abs_tol=0.011):
                problems.append(f"{name}: {row['model']} {check.spec.mean} is not the mean of its columns")
    return problems


def check_tables(results_dir: str | Path, require: Iterable[str] = ("main_table",)) -> tuple[list[str], list[str]]:
    """(problems, checked table names) for every table CSV under ``results_dir``; ``require`` must exist.

    Checks columns, numbers in range (percents in [0, 100], flags 0/1, whole counts) and, for tables built
    from score files, that every row has its score file and every cell equals it.
    """
    results_dir = Path(results_dir)
    problems, checked = [], []
    require = list(require)
    for name in require:
        if name not in TABLE_CHECKS:
            problems.append(f"unknown table {name!r}; expected one of {sorted(TABLE_CHECKS)}")
    for name, check in TABLE_CHECKS.items():
        path = results_dir / check.path
        if not path.exists():
            if name in require:
                problems.append(f"{name}: {path} does not exist")
            continue
        try:
            frame = pd.read_csv(path)
        except (pd.errors.EmptyDataError, pd.errors.ParserError) as error:
            problems.append(f"{name}: {path} is not a readable CSV: {error}")
            continue
        checked.append(name)
        problems += _check_frame(name, check, frame, results_dir, required=name in require)
    return problems, checked
