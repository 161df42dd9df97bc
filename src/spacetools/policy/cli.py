"""``spacetools policy …`` subcommands: build-tokenizer, build-model, pretrain-base, probe.

Only argument parsing and printing live here; each command calls one library function. Sizes and training knobs
come from a profile's ``policy:`` / ``base_model:`` sections (``--config``) with ``--set section.key=value`` overrides.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def _load_sections(config_path: str | None, overrides: list[str], profile=None) -> tuple[dict, dict]:
    import yaml

    if profile is not None:
        data = {"policy": profile.policy, "base_model": profile.base_model}
    else:
        data = yaml.safe_load(Path(config_path).read_text()) if config_path else {}
    policy, base_model = dict(data.get("policy") or {}), dict(data.get("base_model") or {})
    for override in overrides:
        key, _, value = override.partition("=")
        section, _, field = key.partition(".")
        if not value or section not in ("policy", "base_model") or not field:
            raise SystemExit(f"--set expects policy.KEY=VALUE or base_model.KEY=VALUE, got {override!r}")
        (policy if section == "policy" else base_model)[field] = yaml.safe_load(value)
    return policy, base_model


def _add_config_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", help="any YAML with policy: / base_model: sections (unvalidated)")
    parser.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                        help="override one config value (repeatable)")


def _build_tokenizer(args) -> None:
    from .configuration_policy import PolicyConfig
    from .tokenization_policy import builtin_tokenizer_corpus, train_tokenizer

    policy, _ = _load_sections(args.config, args.set)
    config = PolicyConfig.from_dict(policy)
    texts = Path(args.corpus).read_text().splitlines() if args.corpus else builtin_tokenizer_corpus(args.corpus_items)
    tokenizer = train_tokenizer(texts, vocab_size=config.vocab_size, model_max_length=config.max_length)
    tokenizer.save_pretrained(args.out)
    print(json.dumps({"out": args.out, "vocab": len(tokenizer)}))


def _build_model(args) -> None:
    from .configuration_policy import PolicyConfig
    from .modeling_policy import build_policy, count_parameters, save_policy

    policy, _ = _load_sections(args.config, args.set)
    tokenizer = None
    if args.tokenizer:
        from transformers import AutoTokenizer

        tokenizer = AutoTokenizer.from_pretrained(args.tokenizer, local_files_only=True)
    model, processor = build_policy(PolicyConfig.from_dict(policy), tokenizer=tokenizer)
    save_policy(model, processor, args.out)
    print(json.dumps({"out": args.out, "parameters": count_parameters(model)}))


def _pretrain_base(args) -> int:
    from .configuration_policy import PolicyConfig
    from .pretrain import BaseModelConfig, pretrain_base_model, profile_prompt_texts

    profile = None
    if args.profile:
        from ..config import load_profile

        profile = load_profile(args.profile)
    policy, base_model = _load_sections(args.config, args.set, profile)
    if args.threads:
        base_model["num_threads"] = args.threads
    out = args.out or (f"{profile.results_dir}/base_model" if profile else None)
    if out is None:
        raise SystemExit("pretrain-base needs --out or --profile")
    # The tokenizer also learns the real tools' system prompts, so tool names tokenise compactly.
    texts = profile_prompt_texts(profile) if profile is not None else ()
    tool_names, tool_arguments = (), ()
    if profile is not None:
        from ..toolshed.config import method_specs
        from .base_corpus import served_argument_keys

        specs = method_specs(profile.tools.config)
        tool_names, tool_arguments = tuple(spec.name for spec in specs), served_argument_keys(specs)
    summary = pretrain_base_model(BaseModelConfig.from_dict(base_model), out, steps=args.steps,
                                  policy_config=PolicyConfig.from_dict(policy), resume=not args.no_resume,
                                  progress=not args.quiet, tokenizer_texts=texts,
                                  tool_names=tool_names, tool_arguments=tool_arguments)
    summary.pop("config"), summary.pop("policy")
    print(json.dumps(summary, indent=2))
    return 0


def _probe(args) -> None:
    from .base_corpus import probe
    from .modeling_policy import load_policy

    system_prompts, tool_prompt, scratchpad = (), "names", "sign"
    if args.profile:
        from ..config import load_profile
        from .base_config import BaseModelConfig
        from .pretrain import profile_prompt_texts

        profile = load_profile(args.profile)
        system_prompts = profile_prompt_texts(profile)
        base_model = BaseModelConfig.from_dict(profile.base_model)
        tool_prompt, scratchpad = base_model.tool_prompt, base_model.compare_scratchpad
    model, processor = load_policy(args.model)
    report = probe(model, processor, n=args.n, system_prompts=system_prompts, tool_prompt=tool_prompt,
                   compare_scratchpad=scratchpad).to_dict()
    if args.out:
        from spacetools.io import write_json_atomic

        write_json_atomic(args.out, report)
    print(json.dumps(report, indent=2))


def add_subparsers(subparsers) -> argparse.ArgumentParser:
    """Register ``policy`` and its subcommands on the main CLI's ``subparsers``; each sets ``handler``."""
    policy = subparsers.add_parser("policy", help="build, pre-train and probe the embedded policy")
    commands = policy.add_subparsers(dest="policy_command", required=True)

    tokenizer = commands.add_parser("build-tokenizer", help="train the BPE tokenizer offline")
    tokenizer.add_argument("--out", required=True)
    tokenizer.add_argument("--corpus", help="text file, one training string a line (default: built-in corpus)")
    tokenizer.add_argument("--corpus-items", type=int, default=6000)
    _add_config_arguments(tokenizer)
    tokenizer.set_defaults(handler=_build_tokenizer)

    model = commands.add_parser("build-model", help="random-init tiny Qwen2.5-VL policy directory")
    model.add_argument("--out", required=True)
    model.add_argument("--tokenizer", help="directory of a tokenizer from build-tokenizer (default: train one)")
    _add_config_arguments(model)
    model.set_defaults(handler=_build_model)

    pretrain = commands.add_parser("pretrain-base", help="pre-train the base model on the synthetic corpus")
    pretrain.add_argument("--profile", help="pipeline profile (configs/*.yaml): its validated policy: / base_model: "
                                            "sections, its tools' system prompts for the tokenizer, and the default "
                                            "--out {results_dir}/base_model")
    pretrain.add_argument("--out", help="output policy directory (default: the profile's {results_dir}/base_model)")
    pretrain.add_argument("--steps", type=int)
    pretrain.add_argument("--threads", type=int, help="torch threads (overrides base_model.num_threads)")
    pretrain.add_argument("--no-resume", action="store_true", help="ignore an existing checkpoint in --out")
    pretrain.add_argument("--quiet", action="store_true", help="no progress bar")
    _add_config_arguments(pretrain)
    pretrain.set_defaults(handler=_pretrain_base)

    probe = commands.add_parser("probe", help="copy / comparison / format probe by free generation")
    probe.add_argument("--model", required=True, help="policy directory or hub id")
    probe.add_argument("--n", type=int, default=64)
    probe.add_argument("--profile", help="also copy names with the question in this profile's real prompt layout "
                                         "(its system prompts and an image): in_prompt_copy_accuracy")
    probe.add_argument("--out", help="write the report JSON here")
    probe.set_defaults(handler=_probe)
    return policy
