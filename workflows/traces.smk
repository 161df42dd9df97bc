# Stage: teacher traces and the teaching set (spacetools.teachers). Collection is resumable: a killed rule
# rerun continues from {R}/traces/<teacher>/attempts/. Kept traces: {R}/traces/<teacher>/trajectories.jsonl.

TRACE_TOOL_MODELS = [f"{R}/tools/models/{name}/model.safetensors" for name in ("depth", "point1", "point2")]


rule traces_universal:
    input:
        records=f"{R}/data/train/records.parquet",
        tool_models=TRACE_TOOL_MODELS,
    output:
        traces=f"{R}/traces/universal/trajectories.jsonl",
        stats=f"{R}/traces/universal/collection.json",
    params:
        config=sections_json(PROFILE, "traces", "tools", "rewards", "seed"),  # an edit reruns the collection
    threads: BESIDE_BASE_THREADS  # runs while the base model trains
    log:
        f"{R}/logs/traces/universal.log",
    benchmark:
        f"{R}/benchmarks/traces/universal.tsv"
    shell:
        "{SPACETOOLS} traces collect --profile {PROFILE_FILE} --teacher universal --records {input.records} "
        "--out {R}/traces/universal > {log} 2>&1"


rule traces_irl_teacher:
    input:
        records=f"{R}/data/train/records.parquet",
        checkpoint=f"{R}/teacher_irl/final/config.json",
        tool_models=TRACE_TOOL_MODELS,
    output:
        traces=f"{R}/traces/irl_teacher/trajectories.jsonl",
        stats=f"{R}/traces/irl_teacher/collection.json",
    params:
        config=sections_json(PROFILE, "traces", "tools", "rewards", "seed"),  # an edit reruns the collection
    threads: JOB_THREADS
    log:
        f"{R}/logs/traces/irl_teacher.log",
    benchmark:
        f"{R}/benchmarks/traces/irl_teacher.tsv"
    shell:
        "{SPACETOOLS} traces collect --profile {PROFILE_FILE} --teacher irl_teacher --records {input.records} "
        "--checkpoint {input.checkpoint} --out {R}/traces/irl_teacher > {log} 2>&1"


rule traces_mock_robot:
    input:
        records=f"{R}/data/train/records.parquet",
        tool_models=TRACE_TOOL_MODELS,
    output:
        traces=f"{R}/traces/mock_robot/trajectories.jsonl",
        stats=f"{R}/traces/mock_robot/collection.json",
    params:
        config=sections_json(PROFILE, "traces", "tools", "rewards", "seed"),  # an edit reruns the collection
    threads: BESIDE_BASE_THREADS  # runs while the base model trains
    log:
        f"{R}/logs/traces/mock_robot.log",
    benchmark:
        f"{R}/benchmarks/traces/mock_robot.tsv"
    shell:
        "{SPACETOOLS} traces collect --profile {PROFILE_FILE} --teacher mock_robot --records {input.records} "
        "--out {R}/traces/mock_robot > {log} 2>&1"


rule traces_teaching_set:
    input:
        universal=f"{R}/traces/universal/trajectories.jsonl",
        irl_teacher=f"{R}/traces/irl_teacher/trajectories.jsonl",
        mock_robot=f"{R}/traces/mock_robot/trajectories.jsonl",
    output:
        trl=f"{R}/traces/teaching_set/trl.jsonl",
        sharegpt=f"{R}/traces/teaching_set/sharegpt.json",
        info=f"{R}/traces/teaching_set/dataset_info.json",
        card=f"{R}/traces/teaching_set/data_card.json",
        card_md=f"{R}/traces/teaching_set/data_card.md",
        card_png=f"{R}/traces/teaching_set/data_card.png",
    params:
        config=sections_json(PROFILE, "traces", "seed"),
    log:
        f"{R}/logs/traces/teaching_set.log",
    benchmark:
        f"{R}/benchmarks/traces/teaching_set.tsv"
    shell:
        "{SPACETOOLS} traces teaching-set --profile {PROFILE_FILE} --traces {R}/traces "
        "--out {R}/traces/teaching_set > {log} 2>&1"
