# Stage: the learned default tool models (depth, point1, point2) trained on the synthetic train split,
# their accuracy on the test split, and one CSV of every default backend's accuracy.

import json

POINTER_TOOLS = ["point1", "point2"]

rule tools_depth:
    input:
        train=f"{R}/data/train/records.parquet",
        test=f"{R}/data/test/records.parquet",
    output:
        model=f"{R}/tools/models/depth/model.safetensors",
        metrics=f"{R}/tools/depth.json",
    threads: BESIDE_BASE_THREADS  # runs while the base model trains
    log:
        f"{R}/logs/tools/depth.log",
    benchmark:
        f"{R}/benchmarks/tools/depth.tsv"
    params:
        training=json.dumps(PROFILE.tools.training.get("depth", {}), sort_keys=True),  # an edit retrains
    shell:
        "{SPACETOOLS} tools train-depth --profile {PROFILE_FILE} --train {input.train} --test {input.test} "
        "--out {R}/tools/models/depth --metrics {output.metrics} --quiet > {log} 2>&1"

rule tools_pointer:
    input:
        train=f"{R}/data/train/records.parquet",
        test=f"{R}/data/test/records.parquet",
    output:
        model=f"{R}/tools/models/{{pointer}}/model.safetensors",
        metrics=f"{R}/tools/{{pointer}}.json",
    threads: BESIDE_BASE_THREADS  # runs while the base model trains
    log:
        f"{R}/logs/tools/{{pointer}}.log",
    benchmark:
        f"{R}/benchmarks/tools/{{pointer}}.tsv"
    wildcard_constraints:
        pointer="|".join(POINTER_TOOLS),
    params:
        training=json.dumps(PROFILE.tools.training.get("pointer", {}), sort_keys=True),  # an edit retrains
    shell:
        "{SPACETOOLS} tools train-pointer --profile {PROFILE_FILE} --name {wildcards.pointer} --train {input.train} "
        "--test {input.test} "
        "--out {R}/tools/models/{wildcards.pointer} --metrics {output.metrics} --quiet > {log} 2>&1"

rule tools_accuracy:
    input:
        metrics=[f"{R}/tools/depth.json"] + expand(f"{R}/tools/{{pointer}}.json", pointer=POINTER_TOOLS),
        test=f"{R}/data/test/records.parquet",
    output:
        csv=f"{R}/tools/accuracy.csv",
        png=f"{R}/tools/overlays_learned.png",
    log:
        f"{R}/logs/tools/accuracy.log",
    benchmark:
        f"{R}/benchmarks/tools/accuracy.tsv"
    params:
        image_size=PROFILE.data.get("image_size", 128),
        scenes=PROFILE.tools.accuracy_scenes,
    shell:
        "{SPACETOOLS} tools accuracy --metrics {input.metrics} --image-size {params.image_size} "
        "--classical-scenes {params.scenes} "
        "--out {output.csv} --overlays {output.png} --models {R}/tools/models --test {input.test} > {log} 2>&1"
