# Stage: evaluation of every model on every evaluation split; one folder per (model, split) with
# samples.jsonl, scores.json and trajectories.jsonl (+ images/), written by `spacetools eval`.

import os

REFERENCE_POLICIES = ["oracle", "chance"]

# Every model name the tables know -> (policy spec, prompt mode). Checkpoints are HF folders; a rule that
# trains one must output its config.json (f"{R}/train/{variant}/final/config.json").
TRAINED_TOOL_MODELS = [
    "dirl", "tool_sft", "tool_nirl", "wo_irl_teacher", "wo_universal_teacher", "wo_stage2_irl", "direct_irl",
    "single_tool_irl",
    "reward_nndc", "reward_nndc_noclip", "reward_nndc_nonorm", "reward_nndc_format", "reward_nndc_noexample",
    "reward_nsdh", "reward_nsdh_noclip", "reward_nsdh_nonorm", "reward_nac", "reward_nac_noclip",
    "reward_nac_nonorm", "reward_binary",
    "data_all_v1", "data_all_v2", "data_all_v3", "data_no_grounding",
]
# The untrained starting point: the base-model stage's output, or the profile's pretrained checkpoint (paper).
BASE_CHECKPOINT = (PROFILE.policy or {}).get("pretrained") or f"{R}/base_model"
EVAL_MODELS = {name: (f"checkpoint:{R}/train/{name}/final", "tools") for name in TRAINED_TOOL_MODELS}
EVAL_MODELS.update({
    "tool_free_sft": (f"checkpoint:{R}/train/tool_free_sft/final", "direct"),
    "tool_free_rl": (f"checkpoint:{R}/train/tool_free_rl/final", "cot"),
    "base": (f"checkpoint:{BASE_CHECKPOINT}", "direct"),
    "base_cot": (f"checkpoint:{BASE_CHECKPOINT}", "cot"),
    "base_toolshed": (f"checkpoint:{BASE_CHECKPOINT}", "tools"),
    "scripted_teacher": ("scripted_teacher", "tools"),
})
# API models of the profile (eval.api_models: {name: "anthropic:<model>"}), only when their key is set:
# each gives a tool-free row (chain of thought) and a "<name>_toolshed" row.
_API_KEYS = {"anthropic": "ANTHROPIC_API_KEY", "openai": "OPENAI_API_KEY"}
for _name, _target in PROFILE.eval.api_models.items():
    if os.environ.get(_API_KEYS.get(_target.split(":")[0], ""), ""):
        EVAL_MODELS[_name] = (f"api:{_target}", "cot")
        EVAL_MODELS[f"{_name}_toolshed"] = (f"api:{_target}", "tools")

# The models this pipeline evaluates. Extend it as the stages that produce their checkpoints land;
# every table lists only enabled models (the others are named as missing in the table's notes).
# Trained variants come from spacetools.train's registry (the profile's `variants:`), plus the teacher-free rows.
_TRAINED = {"dirl", "tool_free_sft", "tool_free_rl", *PROFILE.variants}
ENABLED_MODELS = [*REFERENCE_POLICIES, "base", "base_cot", "base_toolshed", "scripted_teacher",
                  *[name for name in EVAL_MODELS if name in _TRAINED],
                  *[name for name in EVAL_MODELS if name.startswith(("claude", "gpt"))]]
TOOL_MODEL_FILES = [f"{R}/tools/models/{name}/model.safetensors" for name in ("depth", "point1", "point2")]


def _eval_inputs(wildcards):
    spec, mode = EVAL_MODELS[wildcards.model]
    inputs = {"records": f"{R}/data/{wildcards.split}/records.parquet"}
    if spec.startswith(f"checkpoint:{R}/"):  # a checkpoint this workflow trains (not a hub id or outside path)
        inputs["checkpoint"] = f"{spec.split(':', 1)[1]}/config.json"
    if mode == "tools":
        inputs["tool_models"] = TOOL_MODEL_FILES
    return inputs


rule eval_reference:
    input:
        records=f"{R}/data/{{split}}/records.parquet",
    output:
        scores=f"{R}/eval/{{policy}}/{{split}}/scores.json",
        samples=f"{R}/eval/{{policy}}/{{split}}/samples.jsonl",
    log:
        f"{R}/logs/eval/{{policy}}-{{split}}.log",
    benchmark:
        f"{R}/benchmarks/eval/{{policy}}-{{split}}.tsv"
    wildcard_constraints:
        policy="|".join(REFERENCE_POLICIES),
    shell:
        "{SPACETOOLS} eval reference --policy {wildcards.policy} --records {input.records} "
        "--split {wildcards.split} --out {R}/eval/{wildcards.policy}/{wildcards.split} > {log} 2>&1"


rule eval_policy:
    input:
        unpack(_eval_inputs),
    output:
        scores=f"{R}/eval/{{model}}/{{split}}/scores.json",
        samples=f"{R}/eval/{{model}}/{{split}}/samples.jsonl",
        trajectories=f"{R}/eval/{{model}}/{{split}}/trajectories.jsonl",
    log:
        f"{R}/logs/eval/{{model}}-{{split}}.log",
    benchmark:
        f"{R}/benchmarks/eval/{{model}}-{{split}}.tsv"
    wildcard_constraints:
        model="|".join(sorted(EVAL_MODELS, key=len, reverse=True)),
        split="train|test|ood",
    params:
        policy=lambda wildcards: EVAL_MODELS[wildcards.model][0],
        mode=lambda wildcards: EVAL_MODELS[wildcards.model][1],
        config=sections_json(PROFILE, "eval", "tools", "rewards", "seed"),  # an edit reruns the evaluations
    threads: PROFILE.eval.job_threads  # generation-bound: two 1-thread evaluations at once beat two 2-thread in turn
    shell:
        "{SPACETOOLS} eval run --profile {PROFILE_FILE} --policy {params.policy} --mode {params.mode} "
        "--records {input.records} --split {wildcards.split} --model-name {wildcards.model} "
        "--out {R}/eval/{wildcards.model}/{wildcards.split} --quiet > {log} 2>&1"
