"""Policy specs: one string names any policy the rollout loop can run, in every command that runs one.

Evaluation, trace collection, the robot study, the demo and ``spacetools agent rollout`` all parse specs here:

- ``checkpoint:<dir>`` (alias ``hf:<dir>``): a local HF policy directory or a hub id, through :class:`HFPolicy`;
- ``<provider>:<model>`` or ``api:<provider>:<model>`` (provider ``anthropic`` or ``openai``; ``openai`` also
  reaches vLLM / SGLang with ``base_url``): an API model with native tool calling;
- a name from :data:`NAMED_POLICIES` (``scripted_teacher``, ``scripted_robot_teacher``), built lazily.

Context-specific answerers (evaluation's ``oracle`` / ``chance``, the demo's ``scripted_tools``) stay with their
command; everything else goes through :func:`make_policy`.
"""

from __future__ import annotations

import dataclasses
import importlib
import inspect
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

__all__ = ["API_PROVIDERS", "NAMED_POLICIES", "PolicySpec", "make_policy", "parse_policy_spec"]

API_PROVIDERS = ("anthropic", "openai")
#: Scripted policies by name -> "module:attribute" (a class taking keyword options such as ``seed``).
NAMED_POLICIES = {
    "scripted_teacher": "spacetools.teachers.scripted:ScriptedTeacher",
    "scripted_robot_teacher": "spacetools.robot_study.scripted:ScriptedRobotTeacher",
}
FORMS = "checkpoint:<dir> (or hf:<dir>), anthropic:<model>, openai:<model> (or api:<provider>:<model>), " + \
    ", ".join(NAMED_POLICIES)


@dataclasses.dataclass(frozen=True)
class PolicySpec:
    """A parsed spec: ``kind`` is ``checkpoint``, ``api`` or ``named``."""

    kind: str
    argument: str

    @property
    def provider(self) -> str:
        return self.argument.partition(":")[0] if self.kind == "api" else ""

    @property
    def model(self) -> str:
        return self.argument.partition(":")[2] if self.kind == "api" else ""

    @property
    def name(self) -> str:
        """A short name for trajectories and tables: the checkpoint's run folder, the model, or the policy name."""
        if self.kind == "checkpoint":
            path = Path(self.argument)
            return path.parent.name if path.name == "final" else path.name
        return self.model if self.kind == "api" else self.argument


def parse_policy_spec(spec: str) -> PolicySpec:
    """Parse ``spec``; a malformed one raises ``ValueError`` naming every accepted form.

    >>> parse_policy_spec("checkpoint:results/train/dirl/final")
    PolicySpec(kind='checkpoint', argument='results/train/dirl/final')
    >>> parse_policy_spec("hf:Qwen/Qwen2.5-VL-3B-Instruct").name
    'Qwen2.5-VL-3B-Instruct'
    >>> spec = parse_policy_spec("api:anthropic:claude-sonnet-4-5")
    >>> (spec.kind, spec.provider, spec.model) == ("api", "anthropic", "claude-sonnet-4-5")
    True
    >>> parse_policy_spec("openai:gpt-5").argument
    'openai:gpt-5'
    >>> parse_policy_spec("scripted_teacher").kind
    'named'
    >>> parse_policy_spec("chekpoint:x")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    ValueError: policy spec 'chekpoint:x': expected one of checkpoint:<dir> (or hf:<dir>), ...
    """
    spec = str(spec).strip()
    kind, _, argument = spec.partition(":")
    if spec in NAMED_POLICIES:
        return PolicySpec("named", spec)
    if kind in ("checkpoint", "hf") and argument:
        return PolicySpec("checkpoint", argument)
    if kind == "api":
        kind, _, argument = argument.partition(":")
    if kind in API_PROVIDERS and argument:
        return PolicySpec("api", f"{kind}:{argument}")
    raise ValueError(f"policy spec {spec!r}: expected one of {FORMS}")


def make_policy(spec: str | PolicySpec, *, toolshed: Any = None, tools: Sequence[str] | None = None,
                native_tools: bool = True, max_new_tokens: int = 256, batch_size: int = 16,
                temperature: float = 0.0, seed: int = 0, options: dict | None = None, reuse_turns: bool = True,
                **api_options: Any) -> Any:
    """The policy object of ``spec``.

    Checkpoints decode greedily at ``temperature`` 0 and sample otherwise. API policies get Toolshed's schemas
    in the provider's format when ``native_tools`` and a ``toolshed`` are given (``api_options`` such as
    ``base_url``, ``cache_dir``, ``requests_per_minute`` go to the client); an API model without a key raises
    :class:`~spacetools.agent.api_models.APIModelNotConfigured`. Named policies are built with ``seed`` when
    they take one, plus ``options``. ``reuse_turns``: a checkpoint's cross-turn KV reuse (:class:`HFPolicy`).
    """
    parsed = spec if isinstance(spec, PolicySpec) else parse_policy_spec(spec)
    if parsed.kind == "checkpoint":
        from spacetools.agent.policies import HFPolicy

        if not Path(parsed.argument).exists() and not re.fullmatch(r"[\w.-]+/[\w.-]+", parsed.argument):
            raise FileNotFoundError(f"checkpoint {parsed.argument} does not exist (nor is it a hub id org/name)")
        policy = HFPolicy.from_pretrained(parsed.argument, max_new_tokens=max_new_tokens, batch_size=batch_size,
                                          do_sample=temperature > 0, temperature=max(temperature, 1e-5),
                                          reuse_turns=reuse_turns)
        policy.name = parsed.name
        return policy
    if parsed.kind == "api":
        from spacetools.agent.api_models import make_api_policy

        return make_api_policy(parsed.provider, parsed.model, toolshed if native_tools else None, tools=tools,
                               max_tokens=max_new_tokens, temperature=temperature, **api_options)
    module, _, attribute = NAMED_POLICIES[parsed.argument].partition(":")
    cls = getattr(importlib.import_module(module), attribute)
    kwargs = dict(options or {})
    if "seed" in inspect.signature(cls).parameters:
        kwargs.setdefault("seed", seed)
    return cls(**kwargs)
