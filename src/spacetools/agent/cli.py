"""``spacetools rollout`` and ``spacetools trajectories export-html``: argument parsing and printing only.

``rollout`` reads benchmark records (parquet), serves or attaches to a Toolshed, runs the one rollout loop with
the chosen policy (a checkpoint directory, ``tiny``, or ``openai:MODEL`` / ``anthropic:MODEL``) and appends
trajectories to ``--out`` (resumable). API policies without a key or endpoint are skipped with a message.
"""

from __future__ import annotations

import argparse
import json
import sys


def _policy(args, toolshed):
    """``(policy, native_tools)`` for ``--policy``: a shared policy spec (``spacetools.agent.policy_specs``), a
    bare checkpoint path, or ``tiny`` (a random-init embedded policy, for trying the loop)."""
    from spacetools.agent.api_models import APIModelNotConfigured
    from spacetools.agent.policies import HFPolicy
    from spacetools.agent.policy_specs import make_policy, parse_policy_spec

    spec = args.policy
    sampling = {"max_new_tokens": args.max_new_tokens, "batch_size": args.batch_size, "temperature": args.temperature}
    if spec == "tiny":
        from spacetools.policy import PolicyConfig, build_policy

        model, processor = build_policy(PolicyConfig())
        return HFPolicy(model, processor, max_new_tokens=args.max_new_tokens, batch_size=args.batch_size,
                        do_sample=args.temperature > 0, temperature=max(args.temperature, 1e-5), name="tiny"), False
    try:
        parsed = parse_policy_spec(spec)
    except ValueError:
        parsed = parse_policy_spec(f"checkpoint:{spec}")  # a bare path or hub id
    if parsed.kind == "api":
        try:
            return make_policy(parsed, toolshed=toolshed, tools=args.tools or None,
                               native_tools=args.tools_mode == "tools", base_url=args.base_url,
                               cache_dir=args.cache_dir, requests_per_minute=args.requests_per_minute,
                               **sampling), True
        except APIModelNotConfigured as error:
            print(f"skipping {spec}: {error}", file=sys.stderr)
            raise SystemExit(0)
    return make_policy(parsed, toolshed=toolshed, **sampling), False


def _rollout(args) -> None:
    from spacetools.agent.prompts import build_system_prompt
    from spacetools.agent.rollout import RolloutConfig, RolloutEngine, RolloutTask
    from spacetools.agent.trajectory import TrajectoryWriter
    from spacetools.benchmarks import read_records

    records = read_records(args.records)
    if args.limit:
        records = records[: args.limit]
    toolshed = None
    if args.tools_mode == "tools":
        from spacetools.toolshed import connect, serve

        toolshed = serve(args.tool_config, detached=False, replace=True) if args.tool_config else connect(args.toolshed)
    try:
        policy, native = _policy(args, toolshed)
        if args.tools_mode == "tools":
            block = None if native else toolshed
            system = build_system_prompt("tools", block, tool_names=args.tools or None, examples=args.examples)
        else:
            system = build_system_prompt(args.tools_mode)
        root = args.image_root
        if root is None:
            from pathlib import Path

            root = str(Path(args.records).parent)
        tasks = [RolloutTask.from_record(record, system, root=root) for record in records]
        if args.num_rollouts > 1:  # a GRPO-style group per record, each rollout its own trajectory id
            import dataclasses

            tasks = [dataclasses.replace(task, id=f"{task.id}#{k}", metadata={**task.metadata, "rollout": k})
                     for task in tasks for k in range(args.num_rollouts)]
        writer = TrajectoryWriter(args.out)
        config = RolloutConfig(max_turns=args.max_turns, max_new_tokens=args.max_new_tokens)
        engine = RolloutEngine(policy, toolshed, config, tools=args.tools or None, writer=writer)
        trajectories = engine.run(tasks)
    finally:
        if toolshed is not None and args.tool_config:
            toolshed.stop()
    rewards = [t.reward for t in trajectories if t.reward is not None]
    print(json.dumps({"out": args.out, "written": len(trajectories), "skipped": len(tasks) - len(trajectories),
                      "mean_reward": sum(rewards) / len(rewards) if rewards else None,
                      "wall_s": round(engine.stats.get("wall_s", 0.0), 2)}))


def _export_html(args) -> None:
    from spacetools.agent.trajectory import export_html

    path = export_html(args.trajectories, args.out)
    print(json.dumps({"out": str(path)}))


def add_subparsers(subparsers) -> None:
    """Add ``rollout`` and ``trajectories`` to the main ``spacetools`` command's subparsers."""
    rollout = subparsers.add_parser("rollout", help="roll out a policy with tools on benchmark records")
    rollout.add_argument("--policy", required=True,
                         help="a policy spec (checkpoint:DIR, anthropic:MODEL, openai:MODEL, scripted_teacher), a checkpoint path, or tiny")
    rollout.add_argument("--records", required=True, help="records parquet (spacetools.benchmarks)")
    rollout.add_argument("--out", required=True, help="output directory (trajectories.jsonl + images/)")
    rollout.add_argument("--image-root", help="folder record image paths are relative to (default: the records')")
    rollout.add_argument("--mode", dest="tools_mode", choices=["tools", "direct", "cot"], default="tools")
    rollout.add_argument("--tool-config", help="serve this tool config (else attach to --toolshed)")
    rollout.add_argument("--toolshed", default="toolshed", help="name of a running Toolshed")
    rollout.add_argument("--tools", nargs="*", help="restrict to these tools (names or tool.method)")
    rollout.add_argument("--examples", action="store_true", help="add the two phase-1 IRL examples")
    rollout.add_argument("--max-turns", type=int, default=6)
    rollout.add_argument("--max-new-tokens", type=int, default=256)
    rollout.add_argument("--batch-size", type=int, default=16)
    rollout.add_argument("--num-rollouts", type=int, default=1)
    rollout.add_argument("--temperature", type=float, default=0.0)
    rollout.add_argument("--limit", type=int, help="only the first N records")
    rollout.add_argument("--base-url", help="OpenAI-compatible endpoint (vLLM / SGLang)")
    rollout.add_argument("--cache-dir", help="on-disk API response cache")
    rollout.add_argument("--requests-per-minute", type=float)
    rollout.set_defaults(handler=_rollout)

    trajectories = subparsers.add_parser("trajectories", help="browse trajectory records")
    actions = trajectories.add_subparsers(dest="trajectories_command", required=True)
    export = actions.add_parser("export-html", help="one HTML page with every turn and tool image")
    export.add_argument("trajectories", help="trajectories.jsonl or its directory")
    export.add_argument("--out", required=True, help="HTML file to write")
    export.set_defaults(handler=_export_html)
