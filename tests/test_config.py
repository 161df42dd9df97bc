import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from spacetools.config import ConfigError, Profile, json_schema, load_profile, validate_profile

ROOT = Path(__file__).resolve().parents[1]
PROFILES = sorted((ROOT / "configs").glob("*.yaml"))


@pytest.mark.parametrize("path", PROFILES, ids=lambda p: p.name)
def test_every_profile_validates(path):
    profile = load_profile(path)
    assert profile.profile == path.stem


def test_paper_profile_has_table_6_hyperparameters():
    paper = load_profile(ROOT / "configs" / "paper.yaml")
    assert (paper.phase1_irl.samples, paper.phase1_irl.batch_size, paper.phase1_irl.epochs) == (4000, 64, 5)
    assert paper.phase1_irl.learning_rate == 1e-6 and paper.phase1_irl.kl_coef == 1e-4
    assert paper.phase1_irl.num_rollouts == 5 and paper.phase1_irl.temperature == 1.0
    assert (paper.sft.samples, paper.sft.batch_size, paper.sft.learning_rate, paper.sft.epochs) == (8000, 8, 1e-5, 2)
    assert paper.sft.warmup_ratio == 0.1 and paper.sft.lr_scheduler == "cosine"
    assert (paper.stage2_irl.batch_size, paper.stage2_irl.epochs, paper.stage2_irl.num_rollouts) == (64, 2, 5)
    assert paper.policy["pretrained"] == "Qwen/Qwen2.5-VL-3B-Instruct"
    assert {paper.phase1_irl.trainable, paper.sft.trainable, paper.stage2_irl.trainable} == {"llm"}
    assert paper.traces.mix_ratio == [1, 3]


def _write(tmp_path, mapping):
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(mapping))
    return path


def test_misspelt_key_names_file_and_key(tmp_path):
    mapping = yaml.safe_load((ROOT / "configs" / "paper.yaml").read_text())
    mapping["sft"]["lerning_rate"] = mapping["sft"].pop("learning_rate")
    path = _write(tmp_path, mapping)
    with pytest.raises(ConfigError, match=r"bad\.yaml: sft\.lerning_rate: unknown key \(did you mean 'learning_rate'"):
        load_profile(path)


@pytest.mark.parametrize("section,key,value,message", [
    ("phase1_irl", "epochs", "five", "expected an integer"),
    ("phase1_irl", "batch_size", 0, "batch_size must be >= 1"),
    ("rewards", "point_metric", "euclid", "is not one of"),
    ("eval", "splits", "test", "expected a list"),
    ("phase1_irl", "learning_rate", True, "expected a number"),
    ("tools", "accuracy_scenes", -1, "accuracy_scenes must be >= 0, got -1"),
    ("traces", "irl_temperature", -0.5, r"irl_temperature must be >= 0 \(0: greedy\), got -0.5"),
    ("traces", "irl_attempts_factor", 0, "irl_attempts_factor must be > 0, got 0"),
])
def test_mistyped_values_fail_with_the_key(tmp_path, section, key, value, message):
    mapping = yaml.safe_load((ROOT / "configs" / "default.yaml").read_text())
    mapping[section][key] = value
    with pytest.raises(ConfigError, match=message) as error:
        load_profile(_write(tmp_path, mapping))
    assert section in str(error.value)


@pytest.mark.parametrize("section", [None, "eval"])
def test_job_threads_must_be_positive(tmp_path, section):
    mapping = yaml.safe_load((ROOT / "configs" / "default.yaml").read_text())
    (mapping.setdefault(section, {}) if section else mapping)["job_threads"] = 0
    with pytest.raises(ConfigError, match="job_threads must be >= 1, got 0"):
        load_profile(_write(tmp_path, mapping))


def test_missing_required_and_non_mapping():
    with pytest.raises(ConfigError, match="profile: missing required key"):
        validate_profile({})
    with pytest.raises(ConfigError, match="expected a mapping"):
        validate_profile(["not", "a", "mapping"])


def test_json_schema_rejects_extra_keys():
    schema = json_schema(Profile)
    assert schema["additionalProperties"] is False
    assert schema["properties"]["phase1_irl"]["anyOf"][0]["properties"]["kl_coef"] == {"type": "number"}


def test_cli_config_check_and_version(tmp_path):
    run = lambda *args: subprocess.run([sys.executable, "-m", "spacetools.cli", *args], capture_output=True, text=True)  # noqa: E731
    assert run("--version").stdout.startswith("spacetools ")
    good = run("config", "check", str(ROOT / "configs" / "paper.yaml"))
    assert good.returncode == 0 and "ok" in good.stdout
    bad = _write(tmp_path, {"profile": "x", "sedd": 1})
    result = run("config", "check", str(bad))
    assert result.returncode == 1 and "sedd: unknown key (did you mean 'seed'" in result.stderr


@pytest.mark.parametrize("section,key,message", [
    ("data", "image_sise", r"bad\.yaml: data\.image_sise: unknown key"),
    ("policy", "hiden_size", r"bad\.yaml: policy\.hiden_size: unknown key \(did you mean 'hidden_size'"),
    ("base_model", "stepz", r"bad\.yaml: base_model\.stepz: unknown key \(did you mean 'steps'"),
])
def test_owned_sections_are_validated_by_their_own_dataclass(tmp_path, section, key, message):
    mapping = yaml.safe_load((ROOT / "configs" / "default.yaml").read_text())
    mapping[section] = {**(mapping.get(section) or {}), key: 96}
    with pytest.raises(ConfigError, match=message):
        load_profile(_write(tmp_path, mapping))


@pytest.mark.parametrize("training,message", [
    ({"pointr": {"steps": 3}}, r"bad\.yaml: tools\.training\.pointr: unknown key \(expected one of: depth, pointer"),
    ({"pointer": {"stpes": 3}}, r"bad\.yaml: tools\.training\.pointer\.stpes: unknown key \(did you mean 'steps'"),
    ({"depth": {"max_epochs": "two"}}, r"bad\.yaml: tools\.training\.depth\.max_epochs: expected a number"),
    ({"pointer": {"architecture": "cnn"}}, r"tools\.training\.pointer: pointer architecture 'cnn'"),
])
def test_tool_training_overrides_are_checked_against_the_trainers_knobs(tmp_path, training, message):
    mapping = yaml.safe_load((ROOT / "configs" / "default.yaml").read_text())
    mapping["tools"]["training"] = training
    with pytest.raises(ConfigError, match=message):
        load_profile(_write(tmp_path, mapping))


def test_tool_training_cli_takes_the_profiles_knobs_and_set_wins(tmp_path):
    import argparse

    from spacetools.tools.cli import _training

    mapping = yaml.safe_load((ROOT / "configs" / "default.yaml").read_text())
    mapping["tools"]["training"] = {"pointer": {"steps": 24, "batch_size": 8}, "depth": {"steps": 16}}
    profile = _write(tmp_path, mapping)
    args = argparse.Namespace(profile=profile, set=["steps=5"])
    assert _training(args, "pointer") == {"steps": 5, "batch_size": 8}
    assert _training(args, "depth") == {"steps": 5}
    assert _training(argparse.Namespace(profile=profile, set=[]), "depth") == {"steps": 16}
    assert _training(argparse.Namespace(profile=None, set=[]), "pointer") == {}


@pytest.mark.parametrize("name", ["default", "smoke"])
def test_validating_a_profile_imports_no_torch(name):
    # `spacetools config check` and the Snakefile validate a profile on every start: that must not pay for torch
    # (the smoke profile's tools.training is checked against the trainers' knobs, which live apart from torch).
    code = ("import sys; from spacetools.config import load_profile; load_profile(sys.argv[1]); "
            "print(sorted(m for m in ('torch', 'transformers', 'ray') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code, str(ROOT / "configs" / f"{name}.yaml")], check=True,
                         capture_output=True, text=True).stdout
    assert out.strip() == "[]"
