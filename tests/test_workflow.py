"""The Snakemake workflow: dry runs, profile validation, and the README's main-job command on the smoke profile."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def _workdir(tmp_path: Path) -> Path:
    for name in ("Snakefile", "workflows", "configs", "notebooks"):
        source = ROOT / name
        (shutil.copytree if source.is_dir() else shutil.copy)(source, tmp_path / name)
    return tmp_path


def _snakemake(workdir: Path, *args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PATH": f"{BIN}{os.pathsep}{os.environ['PATH']}"}
    return subprocess.run([str(BIN / "snakemake"), *args], cwd=workdir, env=env, capture_output=True, text=True)


def test_dry_run_of_every_profile_plans_the_main_table(tmp_path):
    workdir = _workdir(tmp_path)
    for profile in ("default", "smoke", "paper"):
        result = _snakemake(workdir, "-n", "--configfile", f"configs/{profile}.yaml")
        assert result.returncode == 0, result.stderr[-2000:]
        assert "main_table" in result.stdout + result.stderr


def _planned_threads(output: str) -> dict[str, int]:
    """Rule name -> the cores its jobs reserve, from a dry run's job blocks (Snakemake prints only ``threads: N > 1``)."""
    threads: dict[str, int] = {}
    rule = None
    for line in output.splitlines():
        if line.startswith(("rule ", "localrule ")):
            rule = line.split()[1].rstrip(":")
            threads.setdefault(rule, 1)
        elif rule and line.strip().startswith("threads:"):
            threads[rule] = int(line.split(":")[1])
        elif not line.strip():
            rule = None
    return threads


def test_the_base_takes_its_threads_and_jobs_that_do_not_need_it_take_what_is_left(tmp_path):
    # The default base trains at one thread: on 2 cores the tool models and the universal and mock-robot traces
    # run beside it on the core it leaves, one at a time; on 4 cores, two at a time with two threads each.
    workdir = _workdir(tmp_path)
    beside_rules = ("tools_depth", "tools_pointer", "traces_universal", "traces_mock_robot")
    for cores, beside in ((2, 1), (4, 2)):
        result = _snakemake(workdir, "-n", "--cores", str(cores), "--configfile", "configs/default.yaml")
        assert result.returncode == 0, result.stderr[-2000:]
        threads = _planned_threads(result.stdout)
        assert threads["base_model"] == 1 and threads["sft"] == 2
        assert {rule: threads[rule] for rule in beside_rules} == dict.fromkeys(beside_rules, beside)


def test_bad_profile_fails_before_any_job(tmp_path):
    workdir = _workdir(tmp_path)
    text = (workdir / "configs" / "smoke.yaml").read_text().replace("max_turns: 2", "max_turn: 2", 1)
    (workdir / "configs" / "broken.yaml").write_text(text)
    result = _snakemake(workdir, "-n", "--configfile", "configs/broken.yaml")
    assert result.returncode != 0
    assert "broken.yaml: phase1_irl.max_turn: unknown key" in result.stderr + result.stdout


# Every stage of the main job: ~4 min on 2 quiet cores, >10 min on a loaded machine, a quarter of the default suite on
# a slow one. So it is `slow`: CI runs it after the default suite (`make test-main-job`), then the whole smoke DAG.
@pytest.mark.slow
@pytest.mark.timeout(1800)
def test_readme_main_job_command_runs_on_the_smoke_profile(tmp_path):
    """`make table` (the README's first command) with PROFILE=smoke, reusing this venv."""
    workdir = _workdir(tmp_path)
    for name in ("Makefile", "pyproject.toml"):
        shutil.copy2(ROOT / name, workdir / name)  # keep mtimes: the venv stamp stays up to date
    venv = Path(sys.prefix)
    if not (venv / ".installed").exists() or not (ROOT / "Makefile").exists():
        pytest.skip("needs the Makefile-built virtual environment")
    (workdir / ".venv").symlink_to(venv)
    env = {**os.environ, "PATH": f"{BIN}{os.pathsep}{os.environ['PATH']}"}
    result = subprocess.run(["make", "table", "PROFILE=smoke"], cwd=workdir, capture_output=True, text=True, env=env)
    assert result.returncode == 0, (result.stdout + result.stderr)[-3000:]
    assert "pip install" not in result.stdout  # a second run installs nothing
    results = workdir / "results" / "smoke"
    table = pd.read_csv(results / "main_table.csv")
    # Every row of the main table, through every stage: base model, tools, teacher IRL, traces, SFT, DIRL, baselines.
    assert set(table.model) == {"dirl", "tool_free_sft", "tool_free_rl", "base", "scripted_teacher", "oracle", "chance"}
    oracle = table[table.model == "oracle"].iloc[0]
    assert oracle["RoboSpatial Overall"] == 100.0 and oracle["BOP-ASK Grasp-SR"] == 100.0
    numbers = table.drop(columns=["group", "model", "split"])
    assert ((numbers >= 0) & (numbers <= 100)).all().all()
    assert (results / "main_table.png").stat().st_size > 1000 and (results / "notebooks" / "main_table.ipynb").exists()
    for stage in ("base_model", "teacher_irl", "traces/teaching_set", "train/sft", "train/dirl"):
        assert (results / stage).is_dir(), stage
    assert list((results / "benchmarks").rglob("*.tsv"))  # every rule measures itself
    # The tool-using jobs shared the run's Toolshed host, which ended with the run.
    assert "attached to the workflow's shared Toolshed" in (results / "logs" / "eval" / "dirl-test.log").read_text()
    assert not (results / ".toolshed" / "host.json").exists()
    # The spacetools jobs forked from the run's warm launcher (all but those that started before it served).
    import json

    forked = [json.loads(line) for line in (results / "logs" / "launcher.jsonl").read_text().splitlines()]
    assert len(forked) >= 10 and all(r["exit"] == 0 for r in forked), forked[:3]
    assert any(r["argv"][:2] == ["eval", "run"] for r in forked) and any(r["argv"][:2] == ["train", "run"] for r in forked)
    assert not list((results / ".launcher").glob("launcher.*"))  # the launcher ended with the run
    check = subprocess.run([str(BIN / "spacetools"), "tables", "check", str(results), "--require", "main_table"],
                           capture_output=True, text=True, env=env)
    assert check.returncode == 0, check.stdout + check.stderr
    # A finished run is not redone.
    again = subprocess.run(["make", "table", "PROFILE=smoke"], cwd=workdir, capture_output=True, text=True, env=env)
    assert again.returncode == 0 and "Nothing to be done" in again.stdout + again.stderr
