"""The registry of trainable variants: DIRL's phases, the baselines and the ablations, as data.

A :class:`Recipe` names its starting point and its stages; a :class:`Stage` says SFT or GRPO, which profile
section holds its hyper-parameters, where its data comes from and which prompt/tools it uses. Every variant
starts from the profile's one base checkpoint (``{R}/base_model`` or ``policy.pretrained``) or from another
variant's ``final/``; the profile's ``variants:`` list names which ones the workflow trains. The appendix
studies (Table 13: pointing reward design; Table 14: data composition) are generated from their tables' rows.
"""

from __future__ import annotations

import dataclasses
from typing import Any

__all__ = [
    "DATA_COMPOSITIONS",
    "DATA_VARIANTS",
    "FORMAT_WEIGHT",
    "POINTING_TASKS",
    "REWARD_ROWS",
    "REWARD_VARIANTS",
    "ROBOSPATIAL_TASKS",
    "VARIANTS",
    "Recipe",
    "Stage",
    "get_variant",
]

#: Tasks a 2D pointing tool answers or decides (the default profile's phase-1 IRL: relations, compatibility, free
#: space, referring to an object or a placement); not relative depth (BLINK, CV-Bench 3D), which no point tells.
POINTING_TASKS = ("robospatial_configuration", "robospatial_compatibility", "robospatial_vacant",
                  "cvbench_2d_relation", "refspatial_location", "refspatial_placement")
#: The single-tool IRL study trains on RoboSpatial-style data only and is evaluated on RefSpatial for transfer.
ROBOSPATIAL_TASKS = ("robospatial_configuration", "robospatial_compatibility", "robospatial_vacant")

#: Table 13 (reward and prompt design for pointing): the paper trains on 1k RoboSpatial vacant-space questions
#: with the Molmo pointer (our ``point2``). Rows: (name, label, metric, Norm., Clip., Format, Example in Prompt).
REWARD_ROWS: tuple[tuple[str, str, str, bool, bool, bool, bool], ...] = (
    ("reward_nndc", "NNDC (Ours)", "nndc", True, True, False, True),
    ("reward_nndc_noclip", "NNDC w/o Clip.", "nndc", True, False, False, True),
    ("reward_nndc_nonorm", "NNDC w/o Norm.", "nndc", False, True, False, True),
    ("reward_nndc_format", "NNDC w Format.", "nndc", True, True, True, True),
    ("reward_nndc_noexample", "NNDC w/o Example.", "nndc", True, True, False, False),
    ("reward_nsdh", "NSDH", "nsdh", True, True, False, True),
    ("reward_nsdh_noclip", "NSDH w/o Clip.", "nsdh", True, False, False, True),
    ("reward_nsdh_nonorm", "NSDH w/o Norm.", "nsdh", False, True, False, True),
    ("reward_nac", "NAC", "nac", True, True, False, True),
    ("reward_nac_noclip", "NAC w/o Clip.", "nac", True, False, False, True),
    ("reward_nac_nonorm", "NAC w/o Norm.", "nac", False, True, False, True),
    ("reward_binary", "Binary", "binary", True, True, False, True),
)
#: lambda of R = R_acc + lambda R_format where the format score is on ("following prior work, 0.3").
FORMAT_WEIGHT = 0.3
#: Table 14 (Tool IRL on the four RoboSpatial data types, RoboRefer pointer = our ``point1``): samples per type.
DATA_COMPOSITIONS: dict[str, tuple[str, dict[str, int]]] = {
    name: (label, dict(zip(("robospatial_configuration", "robospatial_compatibility", "grounding",
                            "robospatial_vacant"), counts)))
    for name, label, counts in (
        ("data_all_v1", "All-v1", (500, 500, 500, 500)),
        ("data_all_v2", "All-v2", (1000, 1000, 1000, 1000)),
        ("data_all_v3", "All-v3", (2000, 2000, 1000, 1000)),
        ("data_no_grounding", "w/o Ground.", (2000, 2000, 0, 2000)),
    )
}
REWARD_VARIANTS = tuple(row[0] for row in REWARD_ROWS)
DATA_VARIANTS = tuple(DATA_COMPOSITIONS)


@dataclasses.dataclass(frozen=True)
class Stage:
    """One training stage of a recipe."""

    kind: str  # "sft" | "grpo"
    section: str  # profile section with the hyper-parameters: "sft" | "phase1_irl" | "stage2_irl"
    #: "teaching_set" | "universal" | "irl_teacher" (SFT traces), "direct_answers" (tool-free SFT),
    #: "records" (RL prompts), "nirl" (per-turn prompts of the universal teacher's traces)
    data: str
    prompt: str = "tools"  # "tools" | "direct" | "cot"
    #: Prompt phase for ``profile_system_prompt`` ("phase1_irl" adds the two in-prompt examples).
    prompt_phase: str = "stage2_irl"
    qa_types: tuple[str, ...] | None = None  # None: the section's qa_types
    tools: tuple[str, ...] | None = None  # None: the section's tools (empty there: all); () with no tools: tool-free
    reward: str = "task"  # "task" | "nirl"
    max_turns: int | None = None  # None: the section's
    #: The two in-prompt tool-use examples; None: on for ``prompt_phase="phase1_irl"`` only.
    examples: bool | None = None
    #: Overrides of the profile's ``rewards:`` (RewardConfig fields), e.g. ``(("point_metric", "nsdh"),)``.
    rewards: tuple[tuple[str, Any], ...] = ()
    #: RL prompts per qa_type at the paper's scale (x the section's ``composition_scale``; yes/no balanced);
    #: empty: the section's qa_types and samples.
    composition: tuple[tuple[str, int], ...] = ()

    @property
    def uses_tools(self) -> bool:
        return self.kind == "grpo" and self.prompt == "tools" and self.reward != "nirl"


@dataclasses.dataclass(frozen=True)
class Recipe:
    """A variant: where it starts and the stages it runs (``alias_of``: same model as another variant)."""

    name: str
    description: str
    init: str = "base"  # "base" or "variant:<name>"
    stages: tuple[Stage, ...] = ()
    alias_of: str | None = None
    #: Where the workflow writes it, relative to the results dir.
    out: str = ""
    #: Evaluation notes for the tables (e.g. transfer splits).
    evaluate_on: tuple[str, ...] = ()

    @property
    def out_dir(self) -> str:
        return self.out or f"train/{self.name}"


_PHASE1 = Stage("grpo", "phase1_irl", "records", prompt_phase="phase1_irl")
_STAGE2 = Stage("grpo", "stage2_irl", "records")


def _reward_recipe(name: str, label: str, metric: str, norm: bool, clip: bool, format_: bool, example: bool
                   ) -> Recipe:
    stage = Stage("grpo", "ablation_irl", "records", prompt_phase="phase1_irl", qa_types=("robospatial_vacant",),
                  tools=("point2",), examples=example,
                  rewards=(("point_metric", metric), ("point_clip", clip), ("point_normalise", norm),
                           ("format_weight", FORMAT_WEIGHT if format_ else 0.0)))
    flags = ", ".join(f"{'with' if on else 'no'} {what}" for on, what in
                      ((norm, "[0, 1] normalisation"), (clip, "binary clip"), (format_, "format score"),
                       (example, "in-prompt examples")))
    return Recipe(name, f"Table 13 '{label}': phase-1 IRL on vacant-space pointing (point2), {metric.upper()} "
                  f"reward, {flags}.", stages=(stage,), evaluate_on=("robospatial_vacant",))


def _data_recipe(name: str, label: str, counts: dict[str, int]) -> Recipe:
    stage = Stage("grpo", "ablation_irl", "records", prompt_phase="phase1_irl", tools=("point1",),
                  composition=tuple(counts.items()))
    mix = ", ".join(f"{count / 1000:.1f}k {qa_type.replace('robospatial_', '')}" for qa_type, count in counts.items())
    return Recipe(name, f"Table 14 '{label}': Tool IRL (point1) on a RoboSpatial mix of {mix} (x the section's "
                  "composition_scale; yes/no balanced); writes composition.json.", stages=(stage,),
                  evaluate_on=("robospatial",))

VARIANTS: dict[str, Recipe] = {recipe.name: recipe for recipe in [
    Recipe("teacher_irl", "Phase-1 IRL: pointing tools only on pointing-friendly tasks, with two in-prompt "
           "examples (the IRL teacher).", stages=(_PHASE1,), out="teacher_irl"),
    Recipe("sft", "Teaching SFT on the teaching set (1 : 3 IRL-teacher : universal-teacher traces).",
           stages=(Stage("sft", "sft", "teaching_set"),)),
    Recipe("dirl", "DIRL: stage-2 IRL with all tools on all tasks from the teaching-SFT checkpoint.",
           init="variant:sft", stages=(_STAGE2,)),
    Recipe("tool_free_sft", "Baseline: SFT on the same QA pairs answered directly, no tools.",
           stages=(Stage("sft", "sft", "direct_answers", prompt="direct"),)),
    Recipe("tool_free_rl", "Baseline: GRPO without tools (R1-style reasoning, one turn) on the same QA pairs.",
           stages=(Stage("grpo", "stage2_irl", "records", prompt="cot", tools=(), max_turns=1),)),
    Recipe("tool_sft", "Baseline: SFT on universal-teacher traces only, no RL.",
           stages=(Stage("sft", "sft", "universal"),)),
    Recipe("tool_nirl", "Baseline: non-interactive RL; each universal-teacher trace split into per-turn examples, "
           "reward 1 only for an exact tool call (answer turns: task reward); tools never run.",
           stages=(Stage("grpo", "stage2_irl", "nirl", reward="nirl", tools=(), max_turns=1),)),
    Recipe("wo_irl_teacher", "Ablation: teaching SFT on universal-teacher traces only, then stage-2 IRL.",
           stages=(Stage("sft", "sft", "universal"), _STAGE2)),
    Recipe("wo_universal_teacher", "Ablation: teaching SFT on IRL-teacher traces only, then stage-2 IRL.",
           stages=(Stage("sft", "sft", "irl_teacher"), _STAGE2)),
    Recipe("wo_stage2_irl", "Ablation: DIRL without stage-2 IRL (the teaching-SFT checkpoint itself).",
           alias_of="sft"),
    Recipe("direct_irl", "Ablation: IRL with all tools on all tasks straight from the base model (no teaching).",
           stages=(_STAGE2,)),
    Recipe("single_tool_irl", "Study: tool IRL with the pointing tool on RoboSpatial-style data only, evaluated "
           "for transfer to RefSpatial-style tasks.",
           stages=(Stage("grpo", "phase1_irl", "records", prompt_phase="phase1_irl", qa_types=ROBOSPATIAL_TASKS,
                         tools=("point1",)),),
           evaluate_on=("robospatial", "refspatial")),
    *[_reward_recipe(*row) for row in REWARD_ROWS],
    *[_data_recipe(name, label, counts) for name, (label, counts) in DATA_COMPOSITIONS.items()],
]}


def get_variant(name: str) -> Recipe:
    """The recipe called ``name``; an unknown name lists the known ones.

    >>> get_variant("dirl").init
    'variant:sft'
    >>> get_variant("dirll")
    Traceback (most recent call last):
    ...
    KeyError: "unknown variant 'dirll'; known: data_all_v1, data_all_v2, data_all_v3, data_no_grounding, direct_irl, dirl, reward_binary, reward_nac, reward_nac_noclip, reward_nac_nonorm, reward_nndc, reward_nndc_format, reward_nndc_noclip, reward_nndc_noexample, reward_nndc_nonorm, reward_nsdh, reward_nsdh_noclip, reward_nsdh_nonorm, sft, single_tool_irl, teacher_irl, tool_free_rl, tool_free_sft, tool_nirl, tool_sft, wo_irl_teacher, wo_stage2_irl, wo_universal_teacher"
    """
    if name not in VARIANTS:
        raise KeyError(f"unknown variant {name!r}; known: {', '.join(sorted(VARIANTS))}")
    return VARIANTS[name]
