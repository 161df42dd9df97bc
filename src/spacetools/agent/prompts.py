"""System prompts for the rollout loop: the paper's think / tool_call / answer structure, tool-free variants.

The ``<tools>`` block is rendered from Toolshed's method specs (``hermes_tools_block``), so schemas have one
source of truth; policies that take native tools (API models) get the same prompt without the block. The two
phase-1 IRL examples (a spatial relation and a 2D box, both solved with the pointing tool) are opt-in.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from typing import Any

__all__ = [
    "CONVENTIONS",
    "COT_INSTRUCTIONS",
    "DIRECT_INSTRUCTIONS",
    "EXAMPLES_HEADING",
    "FORMAT_INSTRUCTIONS",
    "PROMPT_STYLES",
    "PromptMode",
    "build_messages",
    "build_system_prompt",
    "format_tool_call",
    "has_examples",
    "phase1_examples",
    "profile_system_prompt",
    "tools_block",
]

PromptMode = str  # "tools" | "direct" | "cot"
MODES = ("tools", "direct", "cot")
#: "full": the paper's instructions + JSON schemas; "compact": signature + description lines; "brief": short
#: instructions + bare signatures (a few hundred tokens); "names": short instructions + the method names only
#: (~200 tokens: a from-scratch policy learns each tool's arguments from its teaching traces, not from a schema).
PROMPT_STYLES = ("full", "compact", "brief", "names")

FORMAT_INSTRUCTIONS = """\
You are a spatial reasoning assistant for images and robots. You can call tools to look at the image(s) \
and measure things before you answer.
Work in turns:
1. Reason step by step inside <think> ... </think>.
2. To use tools, write one or more calls after your reasoning, each as
<tool_call>
{"name": "<tool.method>", "arguments": {"<argument>": <value>}}
</tool_call>
then stop. The tool outputs come back in the next message inside <tool_response> ... </tool_response>; \
read them carefully before you continue. A tool that fails returns an error message: fix the call or try \
another way.
3. When you know the answer, write your final reasoning inside <think> ... </think>, then the answer once \
inside <answer> ... </answer>, at the very end."""

CONVENTIONS = """\
Conventions:
- Coordinates are normalised to [0, 1] with the origin at the top-left corner of the image: x grows to the \
right, y grows downwards. A point is (x, y); a 2D box is [x_min, y_min, x_max, y_max].
- Images are referred to by index: 0 is the first image of the question; images returned by tools get the \
next indices (each tool output says which).
- Tools store their results as variables. Pass a stored value to a later call by name, as a string \
starting with $ (for example "$depth_map" or "$segmentation_mask"), instead of copying numbers.
- Call only the tools listed below, with their documented arguments."""

BRIEF_INSTRUCTIONS = """\
Think in <think> ... </think>. Call tools as <tool_call>{"name": ..., "arguments": {...}}</tool_call> and stop; \
results come back in <tool_response>. Finish with <answer> ... </answer>. Points are normalised (x, y), origin \
top-left; image 0 is the question's image; pass stored results as "$name"."""

DIRECT_INSTRUCTIONS = """\
You are a spatial reasoning assistant for images. Answer the question directly inside \
<answer> ... </answer>, with no reasoning and no other text. Coordinates are normalised to [0, 1] with the \
origin at the top-left corner of the image; a point is (x, y), a 2D box is [x_min, y_min, x_max, y_max]."""

COT_INSTRUCTIONS = """\
You are a spatial reasoning assistant for images. First reason step by step inside <think> ... </think>, \
then give the answer once inside <answer> ... </answer>, at the very end. Coordinates are normalised to \
[0, 1] with the origin at the top-left corner of the image; a point is (x, y), a 2D box is \
[x_min, y_min, x_max, y_max]."""


def tools_block(source: Any, tools: Iterable[str] | None = None, compact: bool = False, brief: bool = False,
                names: bool = False) -> str:
    """The Hermes ``<tools>`` block for a :class:`~spacetools.toolshed.Toolshed` or a list of ``MethodSpec``.

    ``tools`` restricts the block to the named tools or ``tool.method`` names (Toolshed's ``select``).
    ``compact`` writes one signature line per method instead of JSON schemas (about a third of the tokens:
    for small policies whose context cannot hold the full schemas); ``brief`` writes bare signatures; ``names``
    only the ``tool.method`` names, one a line.
    """
    from spacetools.toolshed.schema import hermes_tools_block

    if hasattr(source, "select"):
        specs = source.select(tools)
    else:
        specs = list(source)
        if tools is not None:
            wanted = set(tools)
            specs = [s for s in specs if s.name in wanted or s.tool in wanted]
    if names:
        return "<tools>\n" + "\n".join(spec.name for spec in specs) + "\n</tools>"
    if brief:
        return "<tools>\n" + "\n".join(spec.signature() for spec in specs) + "\n</tools>"
    if not compact:
        return hermes_tools_block(specs)
    lines = [f"{spec.signature()}: {spec.description}" for spec in specs]
    return "<tools>\n" + "\n".join(lines) + "\n</tools>"


def format_tool_call(name: str, arguments: dict) -> str:
    """The canonical text of one call, as the model writes it (and as API tool calls are rendered).

    >>> print(format_tool_call("point1.detect_one", {"image": 0, "obj_name": "mug"}))
    <tool_call>
    {"name": "point1.detect_one", "arguments": {"image": 0, "obj_name": "mug"}}
    </tool_call>
    """
    body = json.dumps({"name": name, "arguments": arguments}, ensure_ascii=False)
    return f"<tool_call>\n{body}\n</tool_call>"


#: The heading of a system prompt's in-prompt tool-use examples (phase 1's, and the base corpus's ``tool_example``).
EXAMPLES_HEADING = "# Examples"


def has_examples(system_prompt: str) -> bool:
    """Whether ``system_prompt`` holds in-prompt tool-use examples (an :data:`EXAMPLES_HEADING` section).

    >>> has_examples(build_system_prompt("tools", "<tools>\\n</tools>", examples=True)), has_examples("Be brief.")
    (True, False)
    """
    return f"\n{EXAMPLES_HEADING}\n" in f"\n{system_prompt}\n"


def phase1_examples(pointer: str = "point1.detect_one") -> str:
    """The two in-prompt tool-use examples of phase-1 IRL, both with the pointing tool ``pointer``.

    One solves a spatial relation by pointing at both objects; one estimates a 2D box by pointing at two
    opposite corners.

    >>> text = phase1_examples()
    >>> text.count("<tool_call>"), text.count("<answer>")
    (4, 2)
    """
    from spacetools.tools.pointing import detection_response

    relation_calls = "\n".join([
        format_tool_call(pointer, {"image": 0, "obj_name": "red mug"}),
        format_tool_call(pointer, {"image": 0, "obj_name": "blue bowl"}),
    ])
    box_calls = "\n".join([
        format_tool_call(pointer, {"image": 0, "obj_name": "top-left corner of the green box"}),
        format_tool_call(pointer, {"image": 0, "obj_name": "bottom-right corner of the green box"}),
    ])

    def responses(*found):  # as the served tool answers (its overlays take image indices 1, 2)
        return "User: " + "\n".join(f"<tool_response>\n{detection_response(name, point, score, index)}\n"
                                    "</tool_response>" for index, (name, point, score) in enumerate(found, 1))

    return f"""\
{EXAMPLES_HEADING}

## Example 1: a spatial relation
User: Is the red mug to the left of the blue bowl?
Assistant: <think>I need where both objects are. I will call {pointer} on the red mug and the blue bowl.</think>
{relation_calls}
{responses(("red mug", (0.31, 0.62), 0.91), ("blue bowl", (0.74, 0.58), 0.87))}
Assistant: <think>The red mug is at x = 0.310 and the blue bowl at x = 0.740. A smaller x is further left, so \
the mug is to the left of the bowl.</think>
<answer>Yes</answer>

## Example 2: a 2D bounding box
User: Give the 2D bounding box of the green box.
Assistant: <think>A box is fixed by two opposite corners. I will call {pointer} on the top-left corner of the \
green box and the bottom-right corner of the green box.</think>
{box_calls}
{responses(("top-left corner of the green box", (0.2, 0.35), 0.78),
           ("bottom-right corner of the green box", (0.46, 0.71), 0.74))}
Assistant: <think>The corners give x from 0.200 to 0.460 and y from 0.350 to 0.710.</think>
<answer>[0.2, 0.35, 0.46, 0.71]</answer>"""


def build_system_prompt(mode: PromptMode = "tools", tools: str | Any | None = None, *, examples: bool = False,
                        pointer: str = "point1.detect_one", tool_names: Iterable[str] | None = None,
                        compact_tools: bool = False, extra: str | None = None, style: str | None = None) -> str:
    """The system prompt for ``mode``: ``tools`` (the paper's), ``direct`` or ``cot`` (tool-free, Table 11).

    ``tools`` is a ready ``<tools>`` block, a Toolshed, a list of ``MethodSpec`` or ``None`` (no block: for
    policies that receive native tool schemas); ``compact_tools`` lists signatures instead of JSON schemas.
    ``examples`` adds the two phase-1 IRL examples; ``extra``
    appends instructions (e.g. a teacher's notes). ``style`` (one of ``PROMPT_STYLES``) overrides
    ``compact_tools``: ``brief`` uses the short instructions and bare signatures.

    >>> prompt = build_system_prompt("tools", "<tools>\\n{}\\n</tools>", examples=True)
    >>> "<think>" in prompt and "# Tools" in prompt and "Example 2" in prompt
    True
    >>> "<tool_call>" in build_system_prompt("cot")
    False
    """
    if mode not in MODES:
        raise ValueError(f"unknown prompt mode {mode!r}; expected one of {MODES}")
    if style is not None and style not in PROMPT_STYLES:
        raise ValueError(f"unknown prompt style {style!r}; expected one of {PROMPT_STYLES}")
    brief = style in ("brief", "names")
    if style is not None:
        compact_tools = style == "compact"
    if mode == "direct":
        parts = [DIRECT_INSTRUCTIONS]
    elif mode == "cot":
        parts = [COT_INSTRUCTIONS]
    else:
        parts = [BRIEF_INSTRUCTIONS] if brief else [FORMAT_INSTRUCTIONS, CONVENTIONS]
        if tools is not None:
            block = tools if isinstance(tools, str) else tools_block(tools, tool_names, compact=compact_tools,
                                                                     brief=brief, names=style == "names")
            parts.append("# Tools\n" + block)
        if examples:
            parts.append(phase1_examples(pointer))
    if extra:
        parts.append(extra.strip())
    return "\n\n".join(parts)


def build_messages(question: str, images: Sequence[Any] = (), system_prompt: str | None = None) -> list[dict]:
    """A chat conversation (HF multimodal format): the system prompt, then one user turn with the images first.

    Images may be PIL images or paths. A ``<image>`` placeholder in the question (verl format) is removed:
    the images are separate content items.

    >>> messages = build_messages("<image>Is it red?", ["a.png"], "Be brief.")
    >>> [m["role"] for m in messages], messages[1]["content"][1]
    (['system', 'user'], {'type': 'text', 'text': 'Is it red?'})
    """
    content: list[dict] = [{"type": "image", "image": image} for image in images]
    content.append({"type": "text", "text": question.replace("<image>", "").strip()})
    messages = [{"role": "system", "content": system_prompt}] if system_prompt else []
    messages.append({"role": "user", "content": content})
    return messages


def profile_system_prompt(profile: Any, toolshed: Any, phase: str = "stage2_irl", mode: PromptMode = "tools",
                          examples: bool | None = None, extra: str | None = None) -> str:
    """The one system prompt of a profile's ``phase`` (teachers, training and evaluation all call this).

    ``phase`` names a profile section with a ``tools`` list (``phase1_irl``, ``stage2_irl``, ...): an empty or
    missing list means every served tool. ``examples`` defaults to the phase-1 examples for ``phase1_irl`` only;
    the schema style follows ``profile.tools.compact_schemas``. ``toolshed`` is a Toolshed or a list of
    ``MethodSpec`` (``None`` for tool-free modes).
    """
    section = getattr(profile, phase, None)
    tool_names = list(getattr(section, "tools", None) or []) or None
    if examples is None:
        examples = phase == "phase1_irl"
    pointer = "point1.detect_one"
    if tool_names and not any(name.split(".")[0] == "point1" for name in tool_names):
        pointer = next((f"{name.split('.')[0]}.detect_one" for name in tool_names if name.startswith("point")), pointer)
    if mode != "tools":
        return build_system_prompt(mode, extra=extra)
    style = getattr(getattr(profile, "tools", None), "prompt_style", "full")
    return build_system_prompt("tools", toolshed, examples=examples, pointer=pointer, tool_names=tool_names,
                               style=style, extra=extra)
