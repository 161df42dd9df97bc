"""One policy-spec parser for every command that runs a policy."""

import pytest

from spacetools.agent.policy_specs import PolicySpec, make_policy, parse_policy_spec


def test_every_accepted_form_parses_to_one_spec():
    assert parse_policy_spec("hf:runs/dirl/final") == parse_policy_spec("checkpoint:runs/dirl/final")
    assert parse_policy_spec("checkpoint:runs/dirl/final").name == "dirl"
    assert parse_policy_spec("anthropic:claude-sonnet-4-5") == parse_policy_spec("api:anthropic:claude-sonnet-4-5")
    assert parse_policy_spec("scripted_robot_teacher") == PolicySpec("named", "scripted_robot_teacher")
    for bad in ("", "checkpoint:", "api:claude", "mistral:large", "scripted"):
        with pytest.raises(ValueError, match="expected one of checkpoint:<dir>"):
            parse_policy_spec(bad)


def test_make_policy_builds_checkpoints_and_named_policies(tmp_path, tiny_policy):
    from spacetools.policy import save_policy

    model, processor = tiny_policy
    save_policy(model, processor, tmp_path / "run" / "final")
    policy = make_policy(f"checkpoint:{tmp_path / 'run' / 'final'}", temperature=0.7, max_new_tokens=12)
    assert policy.name == "run" and policy.do_sample and policy.max_new_tokens == 12
    teacher = make_policy("scripted_teacher", seed=3, options={"slip_rate": 0.0})
    assert teacher.seed == 3 and teacher.slip_rate == 0.0
    with pytest.raises(FileNotFoundError, match="does not exist"):
        make_policy(f"checkpoint:{tmp_path / 'missing' / 'final'}")
