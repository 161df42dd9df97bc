# Stage: phase-1 IRL (the IRL teacher): GRPO with the pointing tools only, on pointing-friendly tasks, from the
# base model. Thin rules over `spacetools train run`; a run cut short resumes from {R}/teacher_irl/checkpoints/.

# The one starting point: {R}/base_model/ (embedded profiles) or policy.pretrained (paper profile, no file rule).
TRAIN_BASE = [] if (PROFILE.policy or {}).get("pretrained") else [f"{R}/base_model/config.json"]
TRAIN_TOOL_MODELS = [f"{R}/tools/models/{m}/model.safetensors" for m in ("depth", "point1", "point2")] \
    if "default" in PROFILE.tools.config else []

rule teacher_irl:
    input:
        TRAIN_BASE,
        TRAIN_TOOL_MODELS,
        records=f"{R}/data/train/records.parquet",
    output:
        model=f"{R}/teacher_irl/final/config.json",
        log=f"{R}/teacher_irl/log.csv",
        curves=report(f"{R}/teacher_irl/curves.png", category="Training curves"),
    params:
        config=variant_params(PROFILE, "teacher_irl"),  # its profile sections: an edit reruns it
    threads: JOB_THREADS
    log:
        f"{R}/logs/train/teacher_irl.log",
    benchmark:
        f"{R}/benchmarks/train/teacher_irl.tsv"
    shell:
        "{SPACETOOLS} train run --profile {PROFILE_FILE} --variant teacher_irl --out {R}/teacher_irl "
        "--no-progress > {log} 2>&1"
