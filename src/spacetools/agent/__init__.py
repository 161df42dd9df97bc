"""The agent: prompts, turn parsing, the one rollout loop (Algorithm 1), trajectory records, API policies.

Every consumer — teacher IRL, trace collection, SFT data, stage-2 RL, evaluation, the demo — runs
:class:`RolloutEngine` with some policy and a Toolshed client. Names load lazily, so importing this package
imports neither Ray nor torch.
"""

from __future__ import annotations

from .._lazy import lazy_exports

_EXPORTS = {
    "build_system_prompt": "prompts", "profile_system_prompt": "prompts", "build_messages": "prompts", "tools_block": "prompts",
    "phase1_examples": "prompts", "format_tool_call": "prompts",
    "parse_turn": "parsing", "ParsedTurn": "parsing", "ToolCall": "parsing", "extract_answer": "parsing",
    "Policy": "policies", "PolicyOutput": "policies", "ScriptedPolicy": "policies", "HFPolicy": "policies",
    "RolloutConfig": "rollout", "RolloutTask": "rollout", "RolloutEngine": "rollout", "run_rollouts": "rollout",
    "Trajectory": "trajectory", "Turn": "trajectory", "ToolCallRecord": "trajectory",
    "TrajectoryWriter": "trajectory", "read_trajectories": "trajectory", "write_trajectories": "trajectory",
    "export_html": "trajectory",
    "OpenAIChatPolicy": "api_models", "AnthropicPolicy": "api_models", "make_api_policy": "api_models",
    "APIModelNotConfigured": "api_models", "ResponseCache": "api_models", "RateLimiter": "api_models",
}

__all__ = [
    "APIModelNotConfigured",
    "AnthropicPolicy",
    "HFPolicy",
    "OpenAIChatPolicy",
    "ParsedTurn",
    "Policy",
    "PolicyOutput",
    "RateLimiter",
    "ResponseCache",
    "RolloutConfig",
    "RolloutEngine",
    "RolloutTask",
    "ScriptedPolicy",
    "ToolCall",
    "ToolCallRecord",
    "Trajectory",
    "TrajectoryWriter",
    "Turn",
    "build_messages",
    "build_system_prompt",
    "profile_system_prompt",
    "export_html",
    "extract_answer",
    "format_tool_call",
    "make_api_policy",
    "parse_turn",
    "phase1_examples",
    "read_trajectories",
    "run_rollouts",
    "tools_block",
    "write_trajectories",
]


__getattr__ = lazy_exports(__name__, _EXPORTS)
