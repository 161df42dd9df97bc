"""System prompts: the paper's structure, a <tools> block from Toolshed's specs, and tool-free variants."""

from __future__ import annotations

import json

from spacetools.agent.parsing import parse_turn
from spacetools.agent.prompts import build_messages, build_system_prompt, phase1_examples, tools_block
from spacetools.toolshed.schema import describe_tool, openai_schema
from spacetools.toolshed.testing import LatencyPointer, RegionSegmenter


def _specs():
    return [*describe_tool("point1", LatencyPointer).values(), *describe_tool("sam2", RegionSegmenter).values()]


def test_tools_block_is_generated_from_specs():
    block = tools_block(_specs())
    lines = block.splitlines()
    assert lines[0] == "<tools>" and lines[-1] == "</tools>"
    schemas = [json.loads(line) for line in lines[1:-1]]
    assert schemas == [openai_schema(spec, identifier=False) for spec in _specs()]
    assert tools_block(_specs(), tools=["sam2"]).count('"name"') == 1


def test_tool_prompt_structure_and_conventions():
    prompt = build_system_prompt("tools", _specs(), examples=True)
    for needle in ("<think>", "<tool_call>", "<answer>", "[0, 1]", "top-left", '"$depth_map"', "# Tools",
                   '"point1.detect_one"', "Example 1", "Example 2"):
        assert needle in prompt, needle
    assert "Example" not in build_system_prompt("tools", _specs())
    assert "# Tools" not in build_system_prompt("tools", None)  # native tool calling


def test_examples_use_the_format_the_parser_reads():
    specs = {spec.name: spec for spec in _specs()}
    turn = parse_turn(phase1_examples(), specs)
    assert len(turn.calls) == 4 and all(call.ok for call in turn.calls)
    assert turn.answer == "[0.2, 0.35, 0.46, 0.71]"


def test_tool_free_variants():
    direct, cot = build_system_prompt("direct"), build_system_prompt("cot")
    assert "<answer>" in direct and "<think>" not in direct
    assert "<think>" in cot and "tool" not in cot.lower()
    messages = build_messages("Where is the mug?", ["x.png"], cot)
    assert messages[0] == {"role": "system", "content": cot}
    assert messages[1]["content"][0] == {"type": "image", "image": "x.png"}


def test_compact_tools_block_is_shorter_and_names_every_method():
    full, compact = tools_block(_specs()), tools_block(_specs(), compact=True)
    assert len(compact) < 0.6 * len(full)
    assert "point1.detect_one(image: image, obj_name: string): Point at one instance" in compact
    assert compact.count("\n") == len(_specs()) + 1


def test_names_block_lists_every_method_and_nothing_else():
    names, brief = tools_block(_specs(), names=True), tools_block(_specs(), brief=True)
    assert names.splitlines()[1:-1] == [spec.name for spec in _specs()]
    assert "(" not in names and "obj_name" in brief
    prompt = build_system_prompt("tools", _specs(), style="names")
    assert "point1.detect_one\n" in prompt and "<answer>" in prompt and "obj_name" not in prompt


def test_profile_system_prompt_follows_the_phase_tools_and_style():
    from spacetools.agent.prompts import profile_system_prompt
    from spacetools.config import load_profile
    from spacetools.toolshed.schema import describe_tool
    from spacetools.toolshed.testing import Echo, LatencyPointer

    specs = list(describe_tool("point1", LatencyPointer).values()) + list(describe_tool("echo", Echo).values())
    profile = load_profile("configs/default.yaml")
    assert profile.tools.prompt_style == "names"
    phase1 = profile_system_prompt(profile, specs, "phase1_irl")
    stage2 = profile_system_prompt(profile, specs, "stage2_irl")
    assert "Example 1" in phase1 and "Example 1" not in stage2  # the in-prompt examples are phase 1's
    assert "echo." not in phase1 and "echo." in stage2  # phase 1 lists its pointing tools only
    paper = load_profile("configs/paper.yaml")
    full = profile_system_prompt(paper, specs, "stage2_irl")
    assert '"parameters"' in full and '"parameters"' not in stage2  # JSON schemas only in the full style
    assert len(stage2) < len(full) / 2
    direct = profile_system_prompt(profile, specs, "stage2_irl", mode="direct")
    assert "<tools>" not in direct and "<tool_call>" not in direct
