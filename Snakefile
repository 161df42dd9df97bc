# SpaceTools pipeline: config, includes and target rules only; each stage lives in workflows/*.smk.
# Profiles: `--configfile configs/<name>.yaml` (any path) or `--config profile=<name>` (configs/<name>.yaml).
import os

from spacetools.config import load_profile, sections_json
from spacetools.launcher import close_workflow_launcher, open_workflow_launcher, socket_path_for
from spacetools.toolshed.host import close_workflow_host, open_workflow_host
from spacetools.train.runner import variant_params

configfile: "configs/default.yaml"

# A profile is a whole file, not a patch over the default: validate it at start-up, then use it.
_given = list(workflow.overwrite_configfiles or [])
PROFILE_FILE = str(_given[-1]) if _given else f"configs/{config['profile']}.yaml"
PROFILE = load_profile(PROFILE_FILE)
R = PROFILE.results_dir
JOB_THREADS = PROFILE.job_threads  # cores a job reserves (its torch threads too)
# The base-model stage reserves base_model.num_threads cores for its CPU budget (the default: both cores, 17 min;
# one thread takes ~32 min for ~17% more steps, benchmarks/bench_base_threads.py). The jobs that never wait for it (tool
# models, universal and mock-robot traces) take the cores it leaves: on a larger machine they run beside it.
BASE_THREADS = 0 if PROFILE.policy.get("pretrained") else int(PROFILE.base_model.get("num_threads") or 2)
BESIDE_BASE_THREADS = max(1, min(JOB_THREADS, (workflow.cores or JOB_THREADS) - BASE_THREADS))
SPACETOOLS = "spacetools"
# Tool profiles find the workflow's trained tool models through this (configs/tools/default.yaml).
os.environ["SPACETOOLS_RESULTS"] = R

# One Ray cluster for the run: tool-using jobs attach to its shared Toolsheds instead of each starting Ray and every
# tool actor (spacetools.toolshed.host; a profile's `tools.share_across_jobs: false` turns it off).
TOOLSHED_HOST = f"{R}/.toolshed/host.json"
# One warm process that has imported torch & co: `spacetools` jobs fork from it instead of importing for ~6 s each
# (spacetools.launcher; a profile's `warm_launcher: false` turns it off).
LAUNCHER = socket_path_for(f"{R}/.launcher")


onstart:
    if PROFILE.warm_launcher:
        open_workflow_launcher(LAUNCHER, log_path=f"{R}/logs/launcher.log")
    if PROFILE.tools.share_across_jobs and not PROFILE.tools.address:
        open_workflow_host(TOOLSHED_HOST, log_path=f"{R}/logs/toolshed_host.log")


onsuccess:
    close_workflow_host(TOOLSHED_HOST)
    close_workflow_launcher(LAUNCHER)


onerror:
    close_workflow_host(TOOLSHED_HOST)
    close_workflow_launcher(LAUNCHER)

include: "workflows/data.smk"
include: "workflows/base_model.smk"
include: "workflows/tools.smk"
include: "workflows/teacher_irl.smk"
include: "workflows/traces.smk"
include: "workflows/sft.smk"
include: "workflows/stage2_irl.smk"
include: "workflows/baselines.smk"
include: "workflows/ablations.smk"
include: "workflows/eval.smk"
include: "workflows/robot.smk"
include: "workflows/tables.smk"

# `snakemake results/main_table.csv` is the main job; `all` adds the tool accuracies; `paper_tables` builds
# every table of the paper (ablations, reward and data studies, Toolshed and robot tables) and checks them.
rule all:
    default_target: True
    input:
        f"{R}/main_table.csv",
        f"{R}/tools/accuracy.csv",


rule paper_tables:
    input:
        f"{R}/tables/check.json",
        f"{R}/tables/robot_table.csv",
