"""Run a variant of the registry end to end: resolve its start, its data and its tools, then train each stage.

One function, :func:`run_variant`, serves the CLI, the workflow and the tests: every variant goes through the
same code and the same profile sections. Multi-stage variants write each stage under ``<out>/<k>-<kind>/``
(a finished stage is skipped on rerun) and copy the last stage's ``final/``, log and curves to ``<out>``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import os
import shutil
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

from spacetools.train.variants import Recipe, Stage, get_variant

__all__ = ["base_checkpoint", "guard_run_state", "open_toolshed", "resolve_init", "run_matches", "run_stage",
           "run_variant", "stage_data_path", "stage_fingerprint", "stage_records", "stage_reward_config",
           "stage_system_prompt"]

logger = logging.getLogger(__name__)


def base_checkpoint(profile: Any) -> str:
    """The one starting point: ``policy.pretrained`` (paper profile) or ``{R}/base_model`` (embedded profiles)."""
    pretrained = (profile.policy or {}).get("pretrained")
    return str(pretrained) if pretrained else str(Path(profile.results_dir) / "base_model")


def resolve_init(profile: Any, recipe: Recipe, init: str | None = None) -> str:
    """Where ``recipe`` starts: ``init`` if given, the base checkpoint, or another variant's ``final/``."""
    if init:
        return str(init)
    if recipe.init == "base":
        return base_checkpoint(profile)
    if recipe.init.startswith("variant:"):
        other = get_variant(recipe.init.split(":", 1)[1])
        return str(Path(profile.results_dir) / other.out_dir / "final")
    return recipe.init


def stage_data_path(profile: Any, stage: Stage) -> Path:
    """The agreed input file of a stage's data kind under the profile's results dir."""
    root = Path(profile.results_dir)
    paths = {
        "teaching_set": root / "traces" / "teaching_set" / "trl.jsonl",
        "universal": root / "traces" / "universal" / "trajectories.jsonl",
        "irl_teacher": root / "traces" / "irl_teacher" / "trajectories.jsonl",
        "nirl": root / "traces" / "universal" / "trajectories.jsonl",
        "records": root / "data" / "train" / "records.parquet",
        "direct_answers": root / "data" / "train" / "records.parquet",
    }
    if stage.data not in paths:
        raise ValueError(f"unknown data kind {stage.data!r}; expected one of {sorted(paths)}")
    return paths[stage.data]


@contextlib.contextmanager
def open_toolshed(profile: Any, accelerator: Any = None, tools: Sequence[str] | None = None) -> Iterator[Any]:
    """The profile's Toolshed for training: connect to ``tools.address``, attach to the workflow's shared one
    (:func:`spacetools.toolshed.host.job_toolshed`) or serve the tool config locally (only ``tools`` when given:
    a pointing-only phase starts no depth, grasp or code actors).

    With several processes, rank 0 serves a named Toolshed on the local Ray cluster and the others attach.
    """
    from spacetools.toolshed import client

    os.environ.setdefault("SPACETOOLS_RESULTS", profile.results_dir)
    section = profile.tools
    if section.address:
        from spacetools.toolshed.config import load_config

        shed = client.connect(load_config(section.config).name, address=section.address)
        yield shed
        return
    world = accelerator.num_processes if accelerator is not None else 1
    if world == 1:
        from spacetools.toolshed.host import job_toolshed

        shed = job_toolshed(section.config, tools=tools, embedded=True)
        try:
            yield shed
        finally:
            with contextlib.suppress(Exception):
                shed.close()
        return
    name = f"train-{os.getppid()}"
    shed = None
    if accelerator.is_main_process:
        shed = client.serve(section.config, name=name, detached=False, replace=True, tools=tools)
    accelerator.wait_for_everyone()
    if shed is None:
        shed = client.connect(name, address="auto")
    try:
        yield shed
    finally:
        accelerator.wait_for_everyone()
        if accelerator.is_main_process:
            with contextlib.suppress(Exception):
                shed.stop()


def _conversations(profile: Any, stage: Stage, path: Path, limit: int) -> list:
    from spacetools.train import data

    if stage.data == "teaching_set":
        return data.read_teaching_set(path, limit)
    if stage.data in ("universal", "irl_teacher"):
        return data.trajectory_conversations(path, limit)
    if stage.data == "direct_answers":
        section = getattr(profile, stage.section)
        qa_types = stage.qa_types if stage.qa_types is not None else section.qa_types
        records = data.load_records(path, qa_types, limit, profile.seed)
        return data.direct_answer_conversations(records, str(path.parent), stage.prompt)
    raise ValueError(f"an SFT stage cannot read data kind {stage.data!r}")


#: Written into a GRPO stage's ``final/``: the system prompt and tool list it trained with (``spacetools eval``
#: evaluates that checkpoint with the same prompt and tools).
PROMPT_FILE = "spacetools_prompt.json"


def stage_system_prompt(profile: Any, stage: Stage, specs: Any) -> str:
    """The system prompt of a GRPO stage: the profile's prompt of its phase, or the stage's tools and examples.

    A stage naming its own tools gets the in-prompt examples written with its own pointer (``point2`` for the
    Molmo-pointer reward study), so the examples never call a tool the prompt does not list.
    """
    from spacetools.agent.prompts import build_system_prompt, profile_system_prompt

    if stage.prompt != "tools":
        return build_system_prompt(stage.prompt)
    if stage.tools is None and stage.examples is None:
        return profile_system_prompt(profile, specs, stage.prompt_phase)
    section = getattr(profile, stage.prompt_phase, None)
    names = list(stage.tools) if stage.tools is not None else list(getattr(section, "tools", None) or []) or None
    examples = stage.examples if stage.examples is not None else stage.prompt_phase == "phase1_irl"
    pointers = [name.split(".")[0] for name in names or [] if name.startswith("point")]
    pointer = f"{pointers[0]}.detect_one" if pointers else "point1.detect_one"
    style = getattr(getattr(profile, "tools", None), "prompt_style", "full")
    return build_system_prompt("tools", specs, examples=examples, pointer=pointer, tool_names=names, style=style)


def stage_reward_config(profile: Any, stage: Stage) -> Any:
    """The profile's ``rewards:``, its phase section's ``rewards:`` on top, then the stage's reward variant (Table
    13's rows)."""
    from spacetools.train.rewards import RewardConfig

    phase = dict(getattr(getattr(profile, stage.section, None), "rewards", None) or {})
    return RewardConfig.from_profile(profile, **{**phase, **dict(stage.rewards)})


def stage_records(profile: Any, stage: Stage, section: Any, path: Path) -> tuple[list, dict]:
    """The RL records of a stage and their composition report (``{"qa_types": {qa_type: count}, ...}``).

    A stage with a ``composition`` draws ``round(composition_scale x count)`` records per qa_type
    (:func:`~spacetools.train.data.compose_records`); otherwise the section's qa_types, capped at ``samples``.
    """
    from collections import Counter

    from spacetools.train import data

    if stage.composition:
        scale = getattr(section, "composition_scale", 1.0)
        counts = {qa_type: round(count * scale) for qa_type, count in stage.composition}
        records, report = data.compose_records(path, counts, profile.seed)
        report["paper_counts"] = dict(stage.composition)
        report["composition_scale"] = scale
        return records, report
    qa_types = stage.qa_types if stage.qa_types is not None else section.qa_types
    records = data.load_records(path, qa_types, section.samples, profile.seed)
    return records, {"qa_types": dict(sorted(Counter(r.qa_type for r in records).items()))}


#: What a stage's directory holds of a run in progress; a resume uses it only under the same fingerprint.
RUN_STATE = ("checkpoints", "log.csv", "tensorboard")
RUN_FILE = "run.json"
#: Section keys that change how often a run saves or logs, not what it learns.
_BOOKKEEPING = ("save_every", "log_every")


def stage_fingerprint(profile: Any, stage: Stage, init: str, data_path: str | os.PathLike,
                      max_steps: int | None = None) -> dict:
    """What training ``stage`` from ``init`` on ``data_path`` depends on (checkpoint and data files by size and
    mtime, the stage, its profile section, the seed): :func:`guard_run_state` compares it with the last run's."""
    from spacetools.io import run_fingerprint

    from spacetools.config import section_values

    values = dict(section_values(getattr(profile, stage.section, None)))
    return run_fingerprint(init_path=str(init) if os.path.exists(str(init)) else None, init=str(init),
                           data_path=str(data_path), stage=dataclasses.asdict(stage), seed=profile.seed,
                           max_steps=max_steps,
                           section={k: v for k, v in sorted(values.items()) if k not in _BOOKKEEPING})


def variant_params(profile: Any, name: str) -> str:
    """What variant ``name``'s training reads from ``profile``, as sorted JSON: the workflow's ``params`` for its
    rule, so editing one of these (a stage's section, ``rewards``, ``tools``, ``seed``) reruns that variant and
    everything downstream. Save and log intervals are left out; an alias depends on its source's rule only.

    >>> from spacetools.config import load_profile
    >>> profile = load_profile("configs/smoke.yaml")
    >>> sorted(json.loads(variant_params(profile, "dirl")))
    ['rewards', 'sections', 'seed', 'stages', 'tools']
    >>> variant_params(profile, "sft") == variant_params(profile, "dirl")
    False
    """
    from spacetools.config import section_values

    recipe = get_variant(name)
    if recipe.alias_of:
        return json.dumps({"alias_of": recipe.alias_of})
    sections = {stage.section: {k: v for k, v in sorted(section_values(getattr(profile, stage.section, None)).items())
                                if k not in _BOOKKEEPING} for stage in recipe.stages}
    values = {"stages": [dataclasses.asdict(stage) for stage in recipe.stages], "sections": sections,
              "rewards": section_values(profile.rewards), "tools": section_values(profile.tools), "seed": profile.seed}
    return json.dumps(values, sort_keys=True, default=str)


def run_matches(out_dir: str | os.PathLike, fingerprint: dict) -> bool:
    """Whether ``out_dir`` was last trained under ``fingerprint`` (its ``run.json``)."""
    path = Path(out_dir) / RUN_FILE
    return path.is_file() and json.loads(path.read_text()) == json.loads(json.dumps(fingerprint, default=str))


def guard_run_state(out_dir: str | os.PathLike, fingerprint: dict) -> Path | None:
    """Keep ``out_dir``'s checkpoints and log for a resume only if they were made under ``fingerprint``.

    Otherwise (another starting checkpoint, data or config: e.g. a retrained base model) they move into
    ``out_dir/stale-<time>/``, never deleted, and training starts afresh; returns that folder, or None. Without this a
    workflow that reruns a stage after its input changed would resume the old run's last checkpoint.
    """
    from spacetools.io import fingerprint_changes, stale_path, write_json_atomic

    out_dir = Path(out_dir)
    present = [name for name in RUN_STATE if (out_dir / name).exists()]
    aside = None
    if present and not run_matches(out_dir, fingerprint):
        path = out_dir / RUN_FILE
        previous = json.loads(path.read_text()) if path.is_file() else {}
        changed = fingerprint_changes(previous, fingerprint)
        aside = stale_path(out_dir, "stale")
        aside.mkdir(parents=True)
        for name in present:
            os.replace(out_dir / name, aside / name)
        logger.warning("%s: the saved run was made under another setup (%s differ): moved %s to %s, starting afresh",
                       out_dir, ", ".join(changed) if previous else "no run.json", ", ".join(present), aside)
    out_dir.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out_dir / RUN_FILE, json.loads(json.dumps(fingerprint, default=str)))
    return aside


def run_stage(profile: Any, stage: Stage, init: str, out_dir: str | os.PathLike, data_path: str | None = None,
              toolshed: Any = None, max_steps: int | None = None, progress: bool = True,
              rollout_overrides: dict | None = None) -> Path:
    """Train one stage from checkpoint ``init`` into ``out_dir`` (resuming there); returns ``out_dir/final``."""
    from spacetools.policy import load_policy

    section = getattr(profile, stage.section, None)
    if section is None:
        raise ValueError(f"the profile has no {stage.section!r} section")
    path = Path(data_path) if data_path else stage_data_path(profile, stage)
    if not path.exists():
        raise FileNotFoundError(f"{stage.kind} data for {stage.data!r} not found at {path}")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if int(os.environ.get("RANK", "0")) == 0:  # (other ranks of a distributed run start after rank 0 has looked)
        guard_run_state(out_dir, stage_fingerprint(profile, stage, init, path, max_steps))
    model, processor = load_policy(init)
    if stage.kind == "sft":
        from spacetools.train.sft import SFTRunConfig, train_sft

        overrides = {"max_steps": max_steps} if max_steps else {}
        conversations = _conversations(profile, stage, path, limit=0)
        if not conversations:
            # e.g. "w/o universal teacher" when the IRL teacher kept no trace: nothing to teach. The stage passes
            # its starting checkpoint on unchanged and says so (recipe.json), rather than stopping the workflow.
            logger.warning("SFT stage %s: no training conversations in %s; passing %s on unchanged",
                           out_dir.name, path, init)
            from spacetools.io import write_json_atomic
            from spacetools.policy import save_policy

            final = save_policy(model, processor, out_dir / "final")
            write_json_atomic(out_dir / "skipped.json", {"reason": f"no training conversations in {path}",
                                                         "init": str(init)})
            return final
        return train_sft(model, processor, conversations, SFTRunConfig(section, profile.seed, **overrides), out_dir,
                         progress=progress)
    return _run_grpo(profile, stage, section, model, processor, path, out_dir, toolshed, max_steps, progress,
                     rollout_overrides)


def _run_grpo(profile, stage, section, model, processor, path, out_dir, toolshed, max_steps, progress,
              rollout_overrides) -> Path:
    from collections import Counter

    import torch
    from accelerate import Accelerator

    from spacetools.io import write_json_atomic
    from spacetools.train import data
    from spacetools.train.grpo import GRPOConfig, GRPOTrainer

    accelerator = Accelerator(cpu=not torch.cuda.is_available())
    tools = list(stage.tools) if stage.tools is not None else (list(section.tools) or None)
    overrides = {"reward": stage.reward}
    if stage.max_turns:
        overrides["max_turns"] = stage.max_turns
    if max_steps:
        overrides["max_steps"] = max_steps
    with contextlib.ExitStack() as stack:
        if stage.uses_tools and toolshed is None:
            toolshed = stack.enter_context(open_toolshed(profile, accelerator, tools))
        if not stage.uses_tools:
            toolshed, tools = None, None
        records, composition = None, None
        if stage.reward == "nirl":
            prompts = data.nirl_prompts(path, limit=section.samples)
        else:
            specs = toolshed.select(tools) if stage.prompt == "tools" and toolshed is not None else None
            system = stage_system_prompt(profile, stage, specs)
            records, composition = stage_records(profile, stage, section, path)
            prompts = data.record_prompts(records, system, str(path.parent))
        if len(prompts) == 0:
            raise ValueError(f"no RL prompts for stage {stage} from {path}")
        config = GRPOConfig.from_phase(section, len(prompts), profile.seed, **overrides)
        config.tool_timeout_s = profile.tools.call_timeout_s
        reward_config = stage_reward_config(profile, stage)
        logger.info("GRPO %s: %d prompts, %d steps x %d prompts x %d rollouts, tools %s, rewards %s", out_dir.name,
                    len(prompts), config.max_steps, config.batch_size, config.num_rollouts,
                    tools if toolshed else "none", reward_config)
        trainer = GRPOTrainer(model, processor, prompts, config, out_dir, toolshed=toolshed, tools=tools,
                              reward_config=reward_config, accelerator=accelerator,
                              rollout_overrides=rollout_overrides)
        if composition is not None and accelerator.is_main_process:
            # The prompt pool's mix, and the mix the step schedule draws (max_steps x batch_size prompts).
            scheduled = Counter(records[i].qa_type for step in range(config.max_steps)
                                for i in trainer._prompt_indices(step))
            composition["scheduled_qa_types"] = {k: scheduled.get(k, 0) for k in composition["qa_types"]}
            composition["rewards"] = dataclasses.asdict(reward_config)
            write_json_atomic(out_dir / "composition.json", composition)
        final = trainer.train(progress=progress)
        if accelerator.is_main_process and stage.prompt == "tools" and stage.reward != "nirl":
            # The prompt the policy trained with travels with it: evaluation of this checkpoint uses it.
            write_json_atomic(Path(final) / PROMPT_FILE, {"system_prompt": system, "tools": tools})
        return final


def _copy_tree(source: Path, target: Path) -> None:
    partial = target.with_name(target.name + ".partial")
    shutil.rmtree(partial, ignore_errors=True)
    shutil.copytree(source, partial)
    shutil.rmtree(target, ignore_errors=True)
    os.replace(partial, target)


def run_variant(profile: Any, name: str, out_dir: str | os.PathLike, init: str | None = None,
                data_path: str | None = None, toolshed: Any = None, max_steps: int | None = None,
                progress: bool = True, rollout_overrides: dict | None = None) -> Path:
    """Train variant ``name`` into ``out_dir`` (``final/``, ``log.csv``, ``curves.png``); returns ``final/``.

    ``data_path`` replaces the first stage's data file; ``init`` the starting checkpoint.
    """
    recipe = get_variant(name)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if recipe.alias_of:
        source = Path(profile.results_dir) / get_variant(recipe.alias_of).out_dir
        if not (source / "final").is_dir():
            raise FileNotFoundError(f"{name} is {recipe.alias_of}'s checkpoint, which is not trained yet ({source})")
        _copy_tree(source / "final", out_dir / "final")
        for extra in ("log.csv", "curves.png"):
            if (source / extra).exists() and source.resolve() != out_dir.resolve():
                shutil.copyfile(source / extra, out_dir / extra)
        return out_dir / "final"
    current = resolve_init(profile, recipe, init)
    if not os.path.isdir(current) and current != (profile.policy or {}).get("pretrained"):  # hub ids: paper
        raise FileNotFoundError(f"starting checkpoint {current} of {name} does not exist")
    stages_done = []
    for number, stage in enumerate(recipe.stages, 1):
        stage_out = out_dir if len(recipe.stages) == 1 else out_dir / f"{number}-{stage.kind}-{stage.section}"
        stage_data = (Path(data_path) if data_path and number == 1 else stage_data_path(profile, stage))
        if len(recipe.stages) > 1 and (stage_out / "final").is_dir() and run_matches(
                stage_out, stage_fingerprint(profile, stage, current, stage_data, max_steps)):
            logger.info("%s: stage %d already trained (%s)", name, number, stage_out)
        else:
            run_stage(profile, stage, current, stage_out, data_path if number == 1 else None, toolshed, max_steps,
                      progress, rollout_overrides)
        current = str(stage_out / "final")
        stages_done.append({"stage": number, "kind": stage.kind, "section": stage.section, "data": stage.data,
                            "dir": str(stage_out)})
    if len(recipe.stages) > 1:
        last = Path(current).parent
        _copy_tree(Path(current), out_dir / "final")
        for extra in ("log.csv", "curves.png"):
            if (last / extra).exists():
                shutil.copyfile(last / extra, out_dir / extra)
    from spacetools.io import write_json_atomic

    write_json_atomic(out_dir / "recipe.json", {"variant": name, "description": recipe.description,
                                                "init": resolve_init(profile, recipe, init), "stages": stages_done})
    return out_dir / "final"


def describe_variants() -> str:
    """One line per registered variant (for ``spacetools train variants``)."""
    from spacetools.train.variants import VARIANTS

    lines = []
    for recipe in VARIANTS.values():
        stages = " -> ".join(f"{s.kind}({s.section}, {s.data})" for s in recipe.stages) or f"= {recipe.alias_of}"
        lines.append(f"{recipe.name:22s} from {recipe.init:12s} {stages}\n{'':22s} {recipe.description}")
    return "\n".join(lines)

