# Stage: the paper's tables, each a papermill-executed notebook (parameters cell first) writing a CSV and a
# PNG under {R}/tables/ (the main table at {R}/main_table.csv); executed copies under {R}/notebooks/.
# Each table lists the models it would show; only ENABLED_MODELS (eval.smk) are required as inputs.

import json

SPLIT = PROFILE.eval.splits[0]
MAIN_TABLE_MODELS = ["dirl", "tool_free_sft", "tool_free_rl", "base", "scripted_teacher", *REFERENCE_POLICIES,
                     *[name for name in EVAL_MODELS if name.startswith(("claude", "gpt"))]]
ABLATION_MODELS = ["dirl", "wo_irl_teacher", "wo_universal_teacher", "wo_stage2_irl", "tool_sft", "tool_nirl",
                   "direct_irl"]
INTERACTIVE_RL_MODELS = ["base", "base_cot", "base_toolshed", "tool_free_sft", "tool_free_rl", "single_tool_irl"]
REWARD_MODELS = [name for name in EVAL_MODELS if name.startswith("reward_")]
DATA_MODELS = [name for name in EVAL_MODELS if name.startswith("data_")]
COMPARISON_PAIRS = [["Base policy", "base", "base_toolshed"]] + [
    [name, name, f"{name}_toolshed"] for name in PROFILE.eval.api_models if name in EVAL_MODELS]
FAILURE_MODELS = ["dirl", "scripted_teacher", "base_toolshed", "tool_sft"]
TOOLSHED_BENCH = ["table8_scaling", "table9_pipeline", "table10_io"]


def _enabled(models):
    return [model for model in models if model in ENABLED_MODELS]


def _scores(models, splits=(SPLIT,)):
    return expand(f"{R}/eval/{{model}}/{{split}}/scores.json", model=_enabled(models), split=list(splits))


def _yaml_list(paths):
    return "[" + ", ".join(f'"{p}"' for p in paths) + "]"


def _train_files(models, name):
    return _yaml_list(f"{R}/train/{model}/{name}" for model in models)


PAPERMILL = "papermill {input.notebook} {output.notebook} -k python3 --log-output"


rule paper_reference:
    output:
        f"{R}/paper_reference.csv",
    log:
        f"{R}/logs/tables/paper_reference.log",
    benchmark:
        f"{R}/benchmarks/tables/paper_reference.tsv"
    shell:
        "{SPACETOOLS} tables reference --out {output} > {log} 2>&1"


rule main_table:
    input:
        scores=_scores(MAIN_TABLE_MODELS, PROFILE.eval.splits),
        notebook="notebooks/main_table.ipynb",
    output:
        csv=report(f"{R}/main_table.csv", category="Tables"),
        png=report(f"{R}/main_table.png", category="Tables"),
        notebook=f"{R}/notebooks/main_table.ipynb",
    log:
        f"{R}/logs/tables/main_table.log",
    benchmark:
        f"{R}/benchmarks/tables/main_table.tsv"
    params:
        scores=lambda wildcards, input: _yaml_list(input.scores),
    shell:
        PAPERMILL + " -y 'score_files: {params.scores}' -p csv_path {output.csv} -p png_path {output.png} > {log} 2>&1"


rule ablation_table:
    input:
        scores=_scores(ABLATION_MODELS),
        notebook="notebooks/ablation_table.ipynb",
    output:
        csv=f"{R}/tables/ablation_table.csv",
        png=report(f"{R}/tables/ablation_table.png", category="Tables"),
        notebook=f"{R}/notebooks/ablation_table.ipynb",
    log:
        f"{R}/logs/tables/ablation_table.log",
    benchmark:
        f"{R}/benchmarks/tables/ablation_table.tsv"
    params:
        scores=lambda wildcards, input: _yaml_list(input.scores),
    shell:
        PAPERMILL + " -y 'score_files: {params.scores}' -p split {SPLIT} -p csv_path {output.csv} "
        "-p png_path {output.png} > {log} 2>&1"


rule interactive_rl_table:
    input:
        scores=_scores(INTERACTIVE_RL_MODELS),
        notebook="notebooks/interactive_rl_table.ipynb",
    output:
        csv=f"{R}/tables/interactive_rl_table.csv",
        png=report(f"{R}/tables/interactive_rl_table.png", category="Tables"),
        notebook=f"{R}/notebooks/interactive_rl_table.ipynb",
    log:
        f"{R}/logs/tables/interactive_rl_table.log",
    benchmark:
        f"{R}/benchmarks/tables/interactive_rl_table.tsv"
    params:
        scores=lambda wildcards, input: _yaml_list(input.scores),
        logs=_train_files(INTERACTIVE_RL_MODELS, "log.csv"),
    shell:
        PAPERMILL + " -y 'score_files: {params.scores}' -y 'log_files: {params.logs}' -p split {SPLIT} "
        "-p csv_path {output.csv} -p png_path {output.png} > {log} 2>&1"


rule reward_ablation:
    input:
        scores=_scores(REWARD_MODELS),
        notebook="notebooks/reward_ablation.ipynb",
    output:
        csv=f"{R}/tables/reward_ablation.csv",
        png=report(f"{R}/tables/reward_ablation.png", category="Tables"),
        notebook=f"{R}/notebooks/reward_ablation.ipynb",
    log:
        f"{R}/logs/tables/reward_ablation.log",
    benchmark:
        f"{R}/benchmarks/tables/reward_ablation.tsv"
    params:
        scores=lambda wildcards, input: _yaml_list(input.scores),
        logs=_train_files(REWARD_MODELS, "log.csv"),
    shell:
        PAPERMILL + " -y 'score_files: {params.scores}' -y 'log_files: {params.logs}' -p split {SPLIT} "
        "-p csv_path {output.csv} -p png_path {output.png} > {log} 2>&1"


rule data_composition:
    input:
        scores=_scores(DATA_MODELS),
        notebook="notebooks/data_composition.ipynb",
    output:
        csv=f"{R}/tables/data_composition.csv",
        png=report(f"{R}/tables/data_composition.png", category="Tables"),
        notebook=f"{R}/notebooks/data_composition.ipynb",
    log:
        f"{R}/logs/tables/data_composition.log",
    benchmark:
        f"{R}/benchmarks/tables/data_composition.tsv"
    params:
        scores=lambda wildcards, input: _yaml_list(input.scores),
        compositions=_train_files(DATA_MODELS, "composition.json"),
    shell:
        PAPERMILL + " -y 'score_files: {params.scores}' -y 'composition_files: {params.compositions}' "
        "-p split {SPLIT} -p csv_path {output.csv} -p png_path {output.png} > {log} 2>&1"


rule toolshed_comparison:
    input:
        scores=_scores([model for pair in COMPARISON_PAIRS for model in pair[1:]]),
        notebook="notebooks/toolshed_comparison.ipynb",
    output:
        csv=f"{R}/tables/toolshed_comparison.csv",
        png=report(f"{R}/tables/toolshed_comparison.png", category="Tables"),
        notebook=f"{R}/notebooks/toolshed_comparison.ipynb",
    log:
        f"{R}/logs/tables/toolshed_comparison.log",
    benchmark:
        f"{R}/benchmarks/tables/toolshed_comparison.tsv"
    params:
        scores=lambda wildcards, input: _yaml_list(input.scores),
        pairs=json.dumps(COMPARISON_PAIRS),
    shell:
        PAPERMILL + " -y 'score_files: {params.scores}' -y 'pairs: {params.pairs}' -p split {SPLIT} "
        "-p csv_path {output.csv} -p png_path {output.png} > {log} 2>&1"


rule toolshed_bench:
    output:
        expand(f"{R}/toolshed/{{name}}.csv", name=TOOLSHED_BENCH),
    log:
        f"{R}/logs/tables/toolshed_bench.log",
    benchmark:
        f"{R}/benchmarks/tables/toolshed_bench.tsv"
    params:
        quick="--quick" if PROFILE.profile == "smoke" else "",
    # A timing benchmark has the machine to itself; the smoke profile's quick run only proves the path (its
    # numbers mean nothing), so it shares the machine like any other job.
    threads: JOB_THREADS if PROFILE.profile == "smoke" else workflow.cores
    shell:
        "{SPACETOOLS} bench toolshed --output-dir {R}/toolshed {params.quick} > {log} 2>&1"


rule toolshed_tables:
    input:
        bench=expand(f"{R}/toolshed/{{name}}.csv", name=TOOLSHED_BENCH),
        notebook="notebooks/toolshed_tables.ipynb",
    output:
        csv=f"{R}/tables/toolshed_tables.csv",
        png=report(f"{R}/tables/toolshed_tables.png", category="Tables"),
        notebook=f"{R}/notebooks/toolshed_tables.ipynb",
    log:
        f"{R}/logs/tables/toolshed_tables.log",
    benchmark:
        f"{R}/benchmarks/tables/toolshed_tables.tsv"
    shell:
        PAPERMILL + " -p toolshed_dir {R}/toolshed -p csv_path {output.csv} -p png_path {output.png} > {log} 2>&1"


rule failure_breakdown:
    input:
        samples=expand(f"{R}/eval/{{model}}/{SPLIT}/samples.jsonl", model=_enabled(FAILURE_MODELS)),
        notebook="notebooks/failure_breakdown.ipynb",
    output:
        csv=f"{R}/tables/failure_breakdown.csv",
        png=report(f"{R}/tables/failure_breakdown.png", category="Tables"),
        notebook=f"{R}/notebooks/failure_breakdown.ipynb",
    log:
        f"{R}/logs/tables/failure_breakdown.log",
    benchmark:
        f"{R}/benchmarks/tables/failure_breakdown.tsv"
    params:
        dirs=_yaml_list(f"{R}/eval/{model}/{SPLIT}" for model in FAILURE_MODELS),
    shell:
        PAPERMILL + " -y 'eval_dirs: {params.dirs}' -p csv_path {output.csv} -p png_path {output.png} > {log} 2>&1"


rule robot_table:
    input:
        robot=f"{R}/robot/robot_table.csv",
        notebook="notebooks/robot_table.ipynb",
    output:
        csv=f"{R}/tables/robot_table.csv",
        png=report(f"{R}/tables/robot_table.png", category="Tables"),
        notebook=f"{R}/notebooks/robot_table.ipynb",
    log:
        f"{R}/logs/tables/robot_table.log",
    benchmark:
        f"{R}/benchmarks/tables/robot_table.tsv"
    shell:
        PAPERMILL + " -p robot_csv {input.robot} -p csv_path {output.csv} -p png_path {output.png} > {log} 2>&1"


rule tables:
    input:
        f"{R}/main_table.csv",
        f"{R}/paper_reference.csv",
        expand(f"{R}/tables/{{name}}.csv", name=["ablation_table", "interactive_rl_table", "reward_ablation",
                                                 "data_composition", "toolshed_comparison", "toolshed_tables",
                                                 "failure_breakdown"]),
    output:
        f"{R}/tables/check.json",
    log:
        f"{R}/logs/tables/check.log",
    benchmark:
        f"{R}/benchmarks/tables/check.tsv"
    shell:
        "{SPACETOOLS} tables check {R} --require main_table > {output} 2> {log}"
