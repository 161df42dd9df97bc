# Stage: ablations of DIRL (w/o IRL teacher, w/o universal teacher, w/o stage-2 IRL, direct IRL from the base
# model) and the single-tool IRL study (RoboSpatial-style data only; evaluated for transfer to RefSpatial).

ABLATION_INPUTS = {
    "wo_irl_teacher": [f"{R}/traces/universal/trajectories.jsonl", f"{R}/data/train/records.parquet"],
    "wo_universal_teacher": [f"{R}/traces/irl_teacher/trajectories.jsonl", f"{R}/data/train/records.parquet"],
    "wo_stage2_irl": [f"{R}/train/sft/final/config.json"],
    "direct_irl": [f"{R}/data/train/records.parquet"],
    "single_tool_irl": [f"{R}/data/train/records.parquet"],
}

rule ablation:
    input:
        TRAIN_BASE,
        TRAIN_TOOL_MODELS,
        lambda wildcards: ABLATION_INPUTS[wildcards.variant],
    output:
        model=f"{R}/train/{{variant}}/final/config.json",
    wildcard_constraints:
        variant="|".join(ABLATION_INPUTS),
    threads: 2
    log:
        f"{R}/logs/train/{{variant}}.log",
    shell:
        "{SPACETOOLS} train run --profile {PROFILE_FILE} --variant {wildcards.variant} "
        "--out {R}/train/{wildcards.variant} --no-progress > {log} 2>&1"
