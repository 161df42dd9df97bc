# Stage: baselines trained from the same base checkpoint with the same code and profile sections:
# tool-free SFT / RL on the same QA pairs, Tool SFT (universal-teacher traces only) and Tool NIRL.

BASELINE_INPUTS = {
    "tool_free_sft": [f"{R}/data/train/records.parquet"],
    "tool_free_rl": [f"{R}/data/train/records.parquet"],
    "tool_sft": [f"{R}/traces/universal/trajectories.jsonl"],
    "tool_nirl": [f"{R}/traces/universal/trajectories.jsonl"],
}

rule baseline:
    input:
        TRAIN_BASE,
        lambda wildcards: BASELINE_INPUTS[wildcards.variant],
    output:
        model=f"{R}/train/{{variant}}/final/config.json",
        log=f"{R}/train/{{variant}}/log.csv",
    wildcard_constraints:
        variant="|".join(BASELINE_INPUTS),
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
