# Stage: stage-2 IRL (DIRL): GRPO with every tool on every task, from the teaching-SFT checkpoint.

rule dirl:
    input:
        TRAIN_TOOL_MODELS,
        sft=f"{R}/train/sft/final/config.json",
        records=f"{R}/data/train/records.parquet",
    output:
        model=f"{R}/train/dirl/final/config.json",
        log=f"{R}/train/dirl/log.csv",
        curves=report(f"{R}/train/dirl/curves.png", category="Training curves"),
    params:
        config=variant_params(PROFILE, "dirl"),  # its profile sections: an edit reruns it
    threads: JOB_THREADS
    log:
        f"{R}/logs/train/dirl.log",
    benchmark:
        f"{R}/benchmarks/train/dirl.tsv"
    shell:
        "{SPACETOOLS} train run --profile {PROFILE_FILE} --variant dirl --out {R}/train/dirl --no-progress > {log} 2>&1"
