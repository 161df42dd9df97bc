# Stage: the simulated robot manipulation study (the paper's Table 3 and its per-task table).
# Policies, seeds and tasks come from the profile's `robot:` section; the learned pointers are inputs.

rule robot_study:
    input:
        pointers=expand(f"{R}/tools/models/{{pointer}}/model.safetensors", pointer=["point1", "point2"]),
        depth=f"{R}/tools/models/depth/model.safetensors",
    output:
        table=f"{R}/robot/robot_table.csv",
        tasks=f"{R}/robot/robot_tasks.csv",
        episodes=f"{R}/robot/episodes.jsonl",
    threads: JOB_THREADS
    log:
        f"{R}/logs/robot/robot_study.log",
    benchmark:
        f"{R}/benchmarks/robot/robot_study.tsv"
    shell:
        "{SPACETOOLS} robot run --profile {PROFILE_FILE} --out {R}/robot --quiet > {log} 2>&1"
