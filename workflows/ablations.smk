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
    params:
        config=lambda w: variant_params(PROFILE, w.variant),  # its profile sections: an edit reruns it
    threads: JOB_THREADS
    log:
        f"{R}/logs/train/{{variant}}.log",
    benchmark:
        f"{R}/benchmarks/train/{{variant}}.tsv"
    shell:
        "{SPACETOOLS} train run --profile {PROFILE_FILE} --variant {wildcards.variant} "
        "--out {R}/train/{wildcards.variant} --no-progress > {log} 2>&1"


# The appendix studies, one phase-1-style Tool-IRL run per table row (profile section `ablation_irl`): Table 13's
# pointing-reward variants (vacant-space questions, point2) and Table 14's data mixes (point1; each run also
# writes composition.json for the table). They feed the `paper_tables` target only.
from spacetools.train.variants import DATA_VARIANTS, REWARD_VARIANTS

rule irl_study:
    input:
        TRAIN_BASE,
        TRAIN_TOOL_MODELS,
        records=f"{R}/data/train/records.parquet",
    output:
        model=f"{R}/train/{{variant}}/final/config.json",
        log=f"{R}/train/{{variant}}/log.csv",
        composition=f"{R}/train/{{variant}}/composition.json",
    wildcard_constraints:
        variant="|".join(REWARD_VARIANTS + DATA_VARIANTS),
    params:
        config=lambda w: variant_params(PROFILE, w.variant),  # its profile sections: an edit reruns it
    threads: JOB_THREADS
    log:
        f"{R}/logs/train/{{variant}}.log",
    benchmark:
        f"{R}/benchmarks/train/{{variant}}.tsv"
    shell:
        "{SPACETOOLS} train run --profile {PROFILE_FILE} --variant {wildcards.variant} "
        "--out {R}/train/{wildcards.variant} --no-progress > {log} 2>&1"
