# Stage: teaching SFT of the base model on the teaching set (1 : 3 IRL-teacher : universal-teacher traces).

rule sft:
    input:
        TRAIN_BASE,
        data=f"{R}/traces/teaching_set/trl.jsonl",
    output:
        model=f"{R}/train/sft/final/config.json",
        log=f"{R}/train/sft/log.csv",
    params:
        config=variant_params(PROFILE, "sft"),  # its profile sections: an edit reruns it
    threads: JOB_THREADS
    log:
        f"{R}/logs/train/sft.log",
    benchmark:
        f"{R}/benchmarks/train/sft.tsv"
    shell:
        "{SPACETOOLS} train run --profile {PROFILE_FILE} --variant sft --out {R}/train/sft --no-progress > {log} 2>&1"
