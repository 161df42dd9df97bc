"""General synthetic corpus for the base-model stage, and a free-generation probe of what the base can do.

Skills the paper's instruct model brings and a from-scratch policy lacks: copying spans and numbers,
comparing and sorting numbers, reading key-value and JSON text, describing tabletop scenes in words, and
the chat/tool-call format on neutral toy tools (a calculator with ``$variables``, a dictionary), with tool
errors and recoveries. No benchmark questions: scenes are random and described in text.
Held-out probe items are a hash partition of the item space, so the stream of training items never holds them.

Given the profile's real system prompts, a share of the question-answer items is set in the layout every later
stage uses (:func:`in_prompt_layout`): a system prompt of several hundred tokens, an image, then the questions.
Measured on a base trained without it: exact name copies 0.90 on a bare question, 0.67 after an image and 0.00
under the tools system prompt. A skill learnt on short bare items does not survive the real context.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import random
import re
import time
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field

SYSTEM_PROMPT = "Think in <think></think>, call tools in <tool_call></tool_call>, answer in <answer></answer>."

OBJECTS = (
    "mug", "bowl", "box", "cup", "book", "bottle", "plate", "can", "ball", "apple", "banana", "block", "lamp",
    "vase", "phone", "spoon", "fork", "knife", "pen", "jar", "basket", "towel", "sponge", "tray", "glass",
    "pot", "pan", "kettle", "clock", "candle", "remote", "keyboard", "mouse", "cable", "brush", "toy", "duck",
    "lemon", "orange", "pear", "carrot", "plant", "shoe", "hat", "bag", "scissors", "tape", "marker", "drill",
)
COLOURS = ("red", "blue", "green", "yellow", "black", "white", "orange", "purple", "brown", "gray", "pink")
SIZES = ("small", "medium", "large")
WORDS = (
    "alpha", "delta", "river", "stone", "cloud", "maple", "north", "quiet", "rapid", "silver", "table", "window",
    "amber", "cedar", "ember", "frost", "grove", "harbor", "island", "jungle", "kernel", "lantern", "meadow",
    "nectar", "orbit", "pepper", "quartz", "ribbon", "saddle", "timber", "umbra", "velvet", "willow", "zephyr",
)
DICTIONARY = {
    "lantern": "a portable lamp", "meadow": "a field of grass", "harbor": "a sheltered port",
    "quartz": "a hard mineral", "saddle": "a seat for a rider", "timber": "wood for building",
    "willow": "a tree with thin branches", "ember": "a glowing piece of coal", "grove": "a small group of trees",
    "orbit": "a curved path around a body", "nectar": "a sweet liquid in flowers", "ribbon": "a narrow strip of cloth",
    "velvet": "a soft thick fabric", "zephyr": "a gentle breeze", "cedar": "a fragrant tree", "frost": "frozen dew",
    "kernel": "the inner part of a seed", "amber": "fossil tree resin", "island": "land surrounded by water",
    "pepper": "a hot spice", "cloud": "a mass of water drops in the sky", "stone": "a small piece of rock",
}
KEYS = ("colour", "size", "count", "label", "depth", "width", "height", "score", "name", "shape", "x", "y", "id")

CALCULATOR_TOOL = {
    "type": "function",
    "function": {
        "name": "calculator",
        "description": "Evaluate + - * / ( ) over numbers and $variables.",
        "parameters": {"type": "object", "properties": {"expression": {"type": "string", "description": "e.g. $r1 * 2"}},
                       "required": ["expression"]},
    },
}
DICTIONARY_TOOL = {
    "type": "function",
    "function": {
        "name": "define",
        "description": "Meaning of a word.",
        "parameters": {"type": "object", "properties": {"word": {"type": "string", "description": "a word"}},
                       "required": ["word"]},
    },
}
TOY_TOOLS = [CALCULATOR_TOOL, DICTIONARY_TOOL]
TOOL_REQUIRED_ARGS = {"calculator": ("expression",), "define": ("word",)}

#: How a toy-tool item shows its tools. ``"names"``: the layout of every later stage of the default profile (its
#: ``tools.prompt_style: names``): the brief instructions and a ``<tools>`` block of tool names in the system prompt,
#: a system turn of ~85 tokens; the policy learns each tool's arguments from the calls it sees. ``"schema"``: the chat
#: template's JSON-schema block, a system turn of ~190 tokens (a toy-tool item is a third longer, none of it targets).
TOOL_PROMPTS = ("names", "schema")


@functools.cache
def names_tools_prompt(names: tuple[str, ...] = ("calculator", "define")) -> str:
    """The system prompt of a toy-tool item in the ``"names"`` layout (:data:`TOOL_PROMPTS`).

    >>> print(names_tools_prompt(("calculator",)).split("# Tools")[1])
    <BLANKLINE>
    <tools>
    calculator
    </tools>
    """
    from spacetools.agent.prompts import build_system_prompt

    return build_system_prompt("tools", "<tools>\n" + "\n".join(names) + "\n</tools>", style="names")

#: Probe groups by task name.
COPY_TASKS = ("copy_span", "copy_number", "copy_names")
COMPARE_TASKS = ("compare", "compare_yes_no")
TOOL_TASKS = ("tool_calculator", "tool_chain", "tool_define", "tool_error_expression", "tool_error_missing_word",
              "tool_error_busy", "tool_example", "tool_error_argument")

#: Sampling weights of the training mix.
DEFAULT_TASK_WEIGHTS = {
    "copy_span": 3, "copy_long": 2, "copy_number": 2, "copy_names": 2, "read_coordinate": 1,
    "compare": 3, "compare_yes_no": 1.5, "compare_named": 1, "sort": 1, "extreme": 1,
    "key_value": 1.5, "json_read": 1.5,
    "scene_describe": 1, "scene_attribute": 1, "scene_relation": 1, "scene_position": 1,
    "tool_calculator": 1.5, "tool_chain": 1, "tool_define": 1, "tool_error_expression": 0.5,
    "tool_error_missing_word": 0.5, "tool_error_busy": 0.5, "tool_example": 0.5, "tool_error_argument": 0.25,
}


@dataclass
class CorpusItem:
    """One conversation: ``messages`` (chat format, assistant turns are the targets), optional ``tools``."""

    task: str
    messages: list[dict]
    tools: list[dict] | None = None
    answer: str | None = None
    expected_call: dict | None = None
    meta: dict = field(default_factory=dict)

    @property
    def uses_tools(self) -> bool:
        """A toy-tool conversation (its tools as a schema in ``tools`` or by name in its system prompt)."""
        return self.expected_call is not None

    @property
    def known_tools(self) -> list[dict]:
        """The schemas of the tools the item may call (what a probe validates calls against)."""
        return self.tools or self.meta.get("tools") or (TOY_TOOLS if self.uses_tools else [])

    def prompt_messages(self) -> list[dict]:
        """The messages up to (not including) the first assistant turn, or the turn ``meta["probe_at"]`` names (a
        recovery after an error): what a probe asks the model."""
        if "probe_at" in self.meta:
            return self.messages[:self.meta["probe_at"]]
        first_assistant = next(i for i, m in enumerate(self.messages) if m["role"] == "assistant")
        return self.messages[:first_assistant]

    def to_dict(self) -> dict:
        return asdict(self)


# ----------------------------------------------------------------------------------------------------- numbers
def _number(rng: random.Random, kind: str | None = None) -> str:
    kind = kind or rng.choice(("int", "int", "dec2", "dec3", "dec1", "real"))
    if kind == "int":
        return str(rng.randint(0, 999))
    if kind == "dec1":
        return f"{rng.randint(0, 99) / 10:.1f}"
    if kind == "dec2":
        return f"{rng.random():.2f}"
    if kind == "dec3":
        return f"{rng.random():.3f}"
    return f"{rng.uniform(0, 50):.2f}"


def _distinct_pair(rng: random.Random) -> tuple[str, str]:
    kind = rng.choice((None, "int", "dec2", "dec3"))
    while True:
        a, b = _number(rng, kind), _number(rng, kind)
        if float(a) != float(b):
            return a, b


def _point(rng: random.Random) -> tuple[str, str]:
    return f"{rng.random():.2f}", f"{rng.random():.2f}"


def _token(rng: random.Random) -> str:
    choice = rng.random()
    if choice < 0.4:
        return rng.choice(WORDS + OBJECTS + COLOURS)
    if choice < 0.7:
        return _number(rng)
    letters = "abcdefghijklmnopqrstuvwxyz0123456789"
    return "".join(rng.choice(letters) for _ in range(rng.randint(2, 6)))


def _answer_turn(think: str, answer: str) -> dict:
    return {"role": "assistant", "content": f"<think>{think}</think>\n<answer>{answer}</answer>"}


def _qa(task: str, question: str, think: str, answer: str, **meta) -> CorpusItem:
    return CorpusItem(task, [{"role": "user", "content": question}, _answer_turn(think, answer)], answer=answer, meta=meta)


# ------------------------------------------------------------------------------------------- text-only tasks
@functools.cache
def scene_vocabulary() -> tuple[tuple[str, ...], tuple[str, ...]]:
    """(object names, colour names) of the synthetic scenes' catalog, plus the bin: the words a pointing call
    copies out of a question (``"obj_name": "small purple ball"``)."""
    from spacetools.scenes.catalog import CATALOG
    from spacetools.scenes.catalog import COLOURS as SCENE_COLOURS

    return (*CATALOG, "bin"), tuple(SCENE_COLOURS)


def _name_phrase(rng) -> str:
    names, colours = scene_vocabulary()
    name = rng.choice(names) if rng.random() < 0.8 else rng.choice(OBJECTS)
    words = ([rng.choice(SIZES)] if rng.random() < 0.3 else []) + ([rng.choice(colours)] if rng.random() < 0.7 else [])
    return " ".join([*words, name])


def _copy_names(rng):
    """Copy object phrases (size, colour, name) out of a sentence, bare, quoted or as a JSON argument.

    Measured (copy-only pre-training, 300 CPU s): a random-word span is never copied exactly, yet with this task
    the scene phrases are (0.88 exact), like digits: a small vocabulary seen often. A phrase's first word after a
    quote is a different token (``red``) from the same word in the question (``Ġred``); the quoted forms teach that.
    """
    first, second = _name_phrase(rng), _name_phrase(rng)
    while second == first:
        second = _name_phrase(rng)
    form = rng.random()
    if form < 0.3:
        span = rng.choice((" and ", ", ")).join([first, second][:rng.randint(1, 2)])
        question = rng.choice(("Repeat exactly: {s}", "Echo: {s}", "Say back: {s}")).format(s=span)
        return _qa("copy_names", question, "copy the names", span)
    sentence = rng.choice(("Is the {a} to the left of the {b}?", "Can the {a} be placed behind the {b}?",
                           "Which is closer to the camera, the {a} or the {b}?", "Point to the {a} next to the {b}.",
                           "Where is the {a} with respect to the {b}?"))
    which = rng.choice(("first", "second"))
    target = first if which == "first" else second
    sentence = sentence.format(a=first, b=second)
    if form < 0.65:
        return _qa("copy_names", f"{sentence} Quote the {which} object.", f"the {which} object", f'"{target}"')
    return _qa("copy_names", f"{sentence} Give the {which} object as a JSON argument.", f"the {which} object",
               json.dumps({"obj_name": target}))


def _copy_span(rng):
    span = " ".join(_token(rng) for _ in range(rng.randint(2, 7)))
    template = rng.choice(("Repeat exactly: {s}", "Copy this text: {s}", "Say back the following: {s}",
                           "Echo: {s}", "Write the same text: {s}"))
    return _qa("copy_span", template.format(s=span), "copy the text", span)


def _copy_long(rng):
    """A long span (8-16 tokens): many copy targets per item, the drill that builds the induction (copy) heads."""
    span = " ".join(_token(rng) for _ in range(rng.randint(8, 16)))
    template = rng.choice(("Repeat exactly: {s}", "Copy this text: {s}", "Echo: {s}"))
    return _qa("copy_long", template.format(s=span), "copy the text", span)


def _copy_number(rng):
    if rng.random() < 0.4:
        x, y = _point(rng)
        value = f"({x}, {y})"
        template = rng.choice(("Copy the point {v}.", "Write down the point {v}.", "Repeat the coordinates {v}."))
    else:
        value = _number(rng)
        template = rng.choice(("Copy the number {v}.", "Write down {v}.", "Repeat the value {v}.",
                               "The value is {v}. Repeat it."))
    return _qa("copy_number", template.format(v=value), "copy the number", value)


def _read_coordinate(rng):
    name = f"{rng.choice(COLOURS)} {rng.choice(OBJECTS)}"
    x, y = _point(rng)
    axis = rng.choice(("x", "y"))
    question = f"The {name} is at ({x}, {y}). What is its {axis} coordinate?"
    return _qa("read_coordinate", question, f"{axis} of ({x}, {y})", x if axis == "x" else y)


def _relation(a: str, b: str) -> str:
    """The comparison scratchpad, in question order: copy ``a``, decide the sign, copy ``b``.

    The sign is decided with both numbers already written out, rather than naming the winner first.

    >>> _relation("0.41", "0.4"), _relation("7", "12")
    ('0.41 > 0.4', '7 < 12')
    """
    return f"{a} {'>' if float(a) > float(b) else '<'} {b}"


#: How the comparison tasks (:data:`COMPARE_SCRATCHPADS`) reason before they answer: ``sign`` writes ``a < b``
#: (the sign decided in one token); ``aligned`` first writes both numbers zero-padded to one width and compares them
#: column by column (:func:`_aligned_relation`); ``planned`` compares as ``aligned``, and a ``tool_example`` relation
#: also plans its comparison in the turn that calls the tool (:func:`_relation_plan`); ``axes`` compares as
#: ``aligned``, and a ``tool_example`` relation plans (:func:`_axes_plan`), then compares both axes after the
#: responses and picks the asked one by copying (:func:`_axes_relation`).
COMPARE_SCRATCHPADS = ("sign", "aligned", "planned", "axes")
#: integer and fraction digits of the aligned form (the corpus's numbers are below 1000, with at most 3 decimals)
ALIGNED_DIGITS = (3, 3)


def _aligned(number: str) -> str:
    """``number`` zero-padded to :data:`ALIGNED_DIGITS` (``0.4`` -> ``000.400``, ``12`` -> ``012.000``)."""
    whole, _, fraction = number.partition(".")
    width, decimals = ALIGNED_DIGITS
    if len(whole) > width or len(fraction) > decimals:
        raise ValueError(f"{number!r} does not fit the aligned form of {width}.{decimals} digits")
    return f"{whole.rjust(width, '0')}.{fraction.ljust(decimals, '0')}"


def _column_marks(left: str, right: str) -> list[str]:
    """One mark per column of two aligned numbers up to the first that differs: ``=``, then that column's sign
    (all ``=`` where they are equal).

    >>> _column_marks("000.410", "000.400")
    ['=', '=', '=', '=', '=', '>']
    """
    marks = []
    for x, y in zip(left, right):
        if x != y:
            marks.append("<" if x < y else ">")
            break
        marks.append("=")
    return marks


def _aligned_relation(a: str, b: str, asked: str, verdicts: tuple[str, str] = ("first", "second")) -> str:
    """The column-by-column comparison scratchpad, each step local.

    1. both numbers at one width (:func:`_aligned`), so a column's two digits lie at fixed distances behind the
       mark being written;
    2. one mark per column up to the first that differs: ``=``, then the sign of that pair of digits (one digit
       against one, never two whole numbers at once);
    3. the relation the question asks about, as a sign (``asked`` is ``<`` or ``>``), right after the found one;
    4. the verdict, from the two signs side by side: ``verdicts[0]`` (the first number wins, or "yes") where they
       agree, ``verdicts[1]`` where they differ. The answer then copies the winner or the word.

    Measured (comparison-heavy screen, 600 CPU s, ``benchmarks/bench_base_compare.py``): with steps 1-2 followed by
    ``so a < b`` the base padded all 96 held-out pairs right and found the sign in 92, yet answered only 50: the
    answer had to combine that sign with the question's word, far apart. Steps 3-4 bring the two together.

    >>> _aligned_relation("0.41", "0.4", "<")
    '000.410 vs 000.400: = = = = = >, asked <: second'
    >>> _aligned_relation("7", "12", "<", ("yes", "no"))
    '007.000 vs 012.000: = <, asked <: yes'
    """
    left, right = _aligned(a), _aligned(b)
    marks = _column_marks(left, right)
    verdict = verdicts[0] if marks[-1] == asked else verdicts[1]
    return f"{left} vs {right}: {' '.join(marks)}, asked {asked}: {verdict}"


def _comparison(a: str, b: str, scratchpad: str, asked: str, verdicts: tuple[str, str] = ("first", "second")) -> str:
    return _aligned_relation(a, b, asked, verdicts) if scratchpad in ("aligned", "planned", "axes") else _relation(a, b)


def _relation_plan(axis: str, asked: str, names: bool) -> str:
    """What a relation question asks, written in the turn that calls the tool (the ``planned`` scratchpad): the axis,
    the sign asked and the answer's form.

    After the tool's responses the question is hundreds of tokens back. Measured on a base without a plan
    (``benchmarks/bench_relation_steps.py``, 50 relations): it wrote both points back in 43, compared in 34, took the
    question's axis in 18 of those (chance) and both coordinates in 5. Mapping the question's words to an axis and a
    sign is done here, next to the question; after the responses the comparison copies them.

    >>> _relation_plan("x", "<", True)
    'Then compare x, asked <, answer a name.'
    """
    return f"Then compare {axis}, asked {asked}, answer {'a name' if names else 'yes or no'}."


def _axes_plan(question: str, axis: str, asked: str, names: bool) -> tuple[str, str]:
    """The ``axes`` scratchpad's plan, in the turn that calls the tool: the question copied whole, then what it asks
    (the axis and the sign) and the answer's form, right after the words that decide them; returns (the plan, its
    last sentence, which the comparison after the responses copies).

    Measured with the question's relation words alone in the plan (``Then compare nearer the top: asked y <``; two
    bases, ``benchmarks/bench_relation_steps.py``): the words were right in 9 of 50 at both seeds, one base wrote
    the same words for every question. Nothing before those words in the plan occurs in the question, so no copy
    starts there; a whole question is copied from its first word, as the corpus's spans are.

    >>> _axes_plan("Is the cup further left than the bowl?", "x", "<", False)[0]
    'Then compare: Is the cup further left than the bowl? Asked x <, answer yes or no.'
    """
    asks = f"Asked {axis} {asked}, answer {'a name' if names else 'yes or no'}."
    return f"Then compare: {question} {asks}", asks


def _axis_line(axis: str, a: str, b: str) -> tuple[str, str]:
    """One axis of two points compared column by column, ending in ``found <axis> <sign>`` (``=`` where the
    coordinates are equal); returns (the line, the sign).

    >>> _axis_line("x", "0.727", "0.205")
    ('x 000.727 vs 000.205: = = = = > found x >.', '>')
    """
    left, right = _aligned(a), _aligned(b)
    marks = _column_marks(left, right)
    return f"{axis} {left} vs {right}: {' '.join(marks)} found {axis} {marks[-1]}.", marks[-1]


def _axes_relation(first: tuple[str, str], second: tuple[str, str], plan: str, axis: str, asked: str,
                   verdicts: tuple[str, str]) -> str:
    """The ``axes`` scratchpad's comparison of two points after the tool's responses, with no step that must choose
    what to read from far back.

    1. both axes compared, always x then y (:func:`_axis_line`): which coordinate to take never depends on the
       question;
    2. the calling turn's plan's last sentence (:func:`_axes_plan`) copied, so the axis and the sign asked are near
       again;
    3. ``found <axis>`` copies the sign that followed the same two words in step 1, ``asked <axis>`` the plan's;
    4. the verdict from the two signs side by side, as :func:`_aligned_relation`'s.

    Measured before it (``benchmarks/bench_relation_steps.py``, 50 relations): with one comparison chosen after the
    responses (``aligned``, ``planned``), the bases copied both points back in 43-50, yet took the plan's or the
    question's axis at chance and both coordinates in 5-12.

    >>> _axes_relation(("0.7", "0.1"), ("0.2", "0.5"), "P.", "y", "<", ("A", "B")).split(". ")
    ['x 000.700 vs 000.200: = = = = > found x >', 'y 000.100 vs 000.500: = = = = < found y <', 'P', \
'found y <, asked y <: A']
    """
    lines = [_axis_line(name, a, b) for name, a, b in zip("xy", first, second)]
    found = lines["xy".index(axis)][1]
    verdict = verdicts[0] if found == asked else verdicts[1]
    return (" ".join(line for line, _ in lines)
            + f" {plan} found {axis} {found}, asked {axis} {asked}: {verdict}")


def _compare(rng, scratchpad: str = "sign"):
    a, b = _distinct_pair(rng)
    larger = rng.random() < 0.5
    word = rng.choice(("larger", "greater", "bigger")) if larger else rng.choice(("smaller", "less"))
    answer = (a if float(a) > float(b) else b) if larger else (a if float(a) < float(b) else b)
    question = rng.choice(("Which is {w}: {a} or {b}?", "Which number is {w}, {a} or {b}?",
                           "Of {a} and {b}, which is {w}?")).format(w=word, a=a, b=b)
    return _qa("compare", question, _comparison(a, b, scratchpad, ">" if larger else "<"), answer)


def _compare_yes_no(rng, scratchpad: str = "sign"):
    a, b = _distinct_pair(rng)
    relation = rng.choice(("greater than", "less than"))
    truth = float(a) > float(b) if relation == "greater than" else float(a) < float(b)
    asked = ">" if relation == "greater than" else "<"
    return _qa("compare_yes_no", f"Is {a} {relation} {b}? Answer yes or no.",
               _comparison(a, b, scratchpad, asked, ("yes", "no")),
               "yes" if truth else "no")


def _compare_named(rng, scratchpad: str = "sign"):
    first, second = rng.sample(OBJECTS, 2)
    a, b = _distinct_pair(rng)
    quantity, near_word, far_word = rng.choice((("depth", "closer to the camera", "farther from the camera"),
                                                ("height", "shorter", "taller"), ("width", "narrower", "wider")))
    want_small = rng.random() < 0.5
    question = (f"The {first} has {quantity} {a} and the {second} has {quantity} {b}. "
                f"Which is {near_word if want_small else far_word}?")
    small, large = (first, second) if float(a) < float(b) else (second, first)
    answer = small if want_small else large
    return _qa("compare_named", question, _comparison(a, b, scratchpad, "<" if want_small else ">"), answer)


def _sort(rng):
    kind = rng.choice((None, "int", "dec2"))
    values = list(dict.fromkeys(_number(rng, kind) for _ in range(rng.randint(3, 5))))
    descending = rng.random() < 0.4
    ordered = sorted(values, key=float, reverse=descending)
    order = "descending" if descending else "ascending"
    question = f"Sort in {order} order: {', '.join(values)}"
    return _qa("sort", question, f"{order} order", ", ".join(ordered))


def _extreme(rng):
    kind = rng.choice((None, "int", "dec2", "dec3"))
    values = list(dict.fromkeys(_number(rng, kind) for _ in range(rng.randint(3, 5))))
    largest = rng.random() < 0.5
    answer = max(values, key=float) if largest else min(values, key=float)
    word = "largest" if largest else "smallest"
    return _qa("extreme", f"What is the {word} of {', '.join(values)}?", f"the {word} value", answer)


def _random_value(rng, key):
    if key in ("colour",):
        return rng.choice(COLOURS)
    if key in ("size",):
        return rng.choice(SIZES)
    if key in ("label", "name", "shape"):
        return rng.choice(OBJECTS + WORDS)
    if key == "id":
        return _token(rng)
    return _number(rng)


def _key_value(rng):
    keys = rng.sample(KEYS, rng.randint(2, 5))
    pairs = {k: _random_value(rng, k) for k in keys}
    separator, joiner = rng.choice((("=", "; "), (": ", ", "), (" is ", ", ")))
    text = joiner.join(f"{k}{separator}{v}" for k, v in pairs.items())
    key = rng.choice(keys)
    return _qa("key_value", f"{text}. What is the {key}?", f"read {key}", pairs[key])


def _json_read(rng):
    keys = rng.sample(KEYS, rng.randint(2, 4))
    record = {}
    for k in keys:
        value = _random_value(rng, k)
        if k != "id" and re.fullmatch(r"[0-9]+", value):
            record[k] = int(value)
        elif k != "id" and re.fullmatch(r"[0-9]+\.[0-9]+", value):
            record[k] = float(value)
        else:
            record[k] = value
    if rng.random() < 0.3:
        record["point"] = [float(v) for v in _point(rng)]
        keys.append("point")
    key = rng.choice(keys)
    text = json.dumps(record)
    answer = json.dumps(record[key]) if not isinstance(record[key], str) else record[key]
    return _qa("json_read", f"{text}\nWhat is the value of \"{key}\"?", f"read {key}", answer)


# ---------------------------------------------------------------------------------------------------- scenes
def _scene(rng, count=None):
    count = count or rng.randint(2, 4)
    names = rng.sample(OBJECTS, count)
    return [{"name": name, "colour": rng.choice(COLOURS), "size": rng.choice(SIZES),
             "x": round(rng.uniform(0.05, 0.95), 2), "y": round(rng.uniform(0.05, 0.95), 2)} for name in names]


def _where(obj) -> str:
    vertical = "top" if obj["y"] < 1 / 3 else "bottom" if obj["y"] > 2 / 3 else "middle"
    horizontal = "left" if obj["x"] < 1 / 3 else "right" if obj["x"] > 2 / 3 else "center"
    return "center" if (vertical, horizontal) == ("middle", "center") else f"{vertical} {horizontal}"


def _scene_text(scene) -> str:
    parts = [f"a {o['size']} {o['colour']} {o['name']} at ({o['x']:.2f}, {o['y']:.2f})" for o in scene]
    return "Scene (x right, y down, in [0, 1]): " + "; ".join(parts) + "."


def _scene_describe(rng):
    scene = _scene(rng)
    answer = ", ".join(f"a {o['size']} {o['colour']} {o['name']} at the {_where(o)}" for o in scene)
    return _qa("scene_describe", _scene_text(scene) + "\nDescribe the scene in words.", "name, colour, place", answer)


def _scene_attribute(rng):
    scene = _scene(rng)
    target = rng.choice(scene)
    attribute = rng.choice(("colour", "size"))
    question = _scene_text(scene) + f"\nWhat {attribute} is the {target['name']}?"
    return _qa("scene_attribute", question, f"the {target['name']}", target[attribute])


def _scene_relation(rng):
    scene = _scene(rng, count=rng.randint(2, 3))
    first, second = rng.sample(scene, 2)
    axis, low_word, high_word = rng.choice((("x", "further left", "further right"),
                                            ("y", "nearer the top", "nearer the bottom")))
    if first[axis] == second[axis]:
        first[axis] = round(min(0.95, first[axis] + 0.05), 2)
    want_low = rng.random() < 0.5
    low, high = (first, second) if first[axis] < second[axis] else (second, first)
    answer = (low if want_low else high)["name"]
    question = _scene_text(scene) + (f"\nWhich is {low_word if want_low else high_word}: "
                                     f"the {first['name']} or the {second['name']}?")
    return _qa("scene_relation", question, f"{axis} {_relation(f'{first[axis]:.2f}', f'{second[axis]:.2f}')}", answer)


def _scene_position(rng):
    scene = _scene(rng)
    target = rng.choice(scene)
    if rng.random() < 0.5:
        question = _scene_text(scene) + f"\nWhere is the {target['name']}, in words?"
        return _qa("scene_position", question, f"the {target['name']}", _where(target))
    question = _scene_text(scene) + f"\nGive the point of the {target['colour']} {target['name']}."
    return _qa("scene_position", question, f"the {target['name']}", f"({target['x']:.2f}, {target['y']:.2f})")


# ------------------------------------------------------------------------------------------------ toy tools
def _format_number(value: float) -> str:
    """Calculator output: integers without a decimal point, otherwise at most 4 decimals.

    >>> _format_number(33.0), _format_number(2.5), _format_number(1 / 3)
    ('33', '2.5', '0.3333')
    """
    if abs(value - round(value)) < 1e-9:
        return str(round(value))
    return f"{value:.4f}".rstrip("0").rstrip(".")


def evaluate_expression(expression: str, variables: dict[str, float] | None = None) -> float:
    """The toy calculator: + - * / and parentheses over numbers and ``$rN`` variables; raises ``ValueError``.

    >>> evaluate_expression("2 * (3 + $r1)", {"r1": 4})
    14.0
    >>> evaluate_expression("12 x 3")
    Traceback (most recent call last):
    ...
    ValueError: invalid expression '12 x 3'; use numbers, $variables, + - * / and parentheses
    """
    variables = variables or {}

    def substitute(match: re.Match) -> str:
        name = match.group(1)
        if name not in variables:
            raise ValueError(f"unknown variable ${name}")
        return repr(float(variables[name]))

    text = re.sub(r"\$([A-Za-z_][A-Za-z0-9_]*)", substitute, expression)
    if not re.fullmatch(r"[0-9.+\-*/() ]+", text) or not text.strip():
        raise ValueError(f"invalid expression {expression!r}; use numbers, $variables, + - * / and parentheses")
    try:
        return float(eval(compile(text, "<calculator>", "eval"), {"__builtins__": {}}, {}))
    except (SyntaxError, ZeroDivisionError) as error:
        raise ValueError(f"invalid expression {expression!r}: {error.__class__.__name__}") from None


def _call(name: str, arguments: dict, think: str) -> dict:
    return {"role": "assistant", "content": f"<think>{think}</think>",
            "tool_calls": [{"type": "function", "function": {"name": name, "arguments": arguments}}]}


def _tool_message(name: str, content: str | list[dict]) -> dict:
    return {"role": "tool", "name": name, "content": content}


def _tool_item(task: str, question: str, turns: list[dict], answer: str, think: str) -> CorpusItem:
    messages = [{"role": "system", "content": SYSTEM_PROMPT}, {"role": "user", "content": question}]
    messages += turns + [_answer_turn(think, answer)]
    first_call = turns[0]["tool_calls"][0]["function"]
    return CorpusItem(task, messages, tools=TOY_TOOLS, answer=answer, expected_call=first_call)


def _arithmetic(rng) -> tuple[str, str]:
    a, b = _number(rng, rng.choice(("int", "dec1"))), _number(rng, rng.choice(("int", "dec1")))
    operator = rng.choice("+-*/")
    if operator == "/" and float(b) == 0:
        b = "4"
    return f"{a} {operator} {b}", operator


def _tool_calculator(rng):
    expression, _ = _arithmetic(rng)
    result = _format_number(evaluate_expression(expression))
    question = rng.choice(("What is {e}?", "Compute {e}.", "Use the calculator: {e}")).format(e=expression)
    turns = [_call("calculator", {"expression": expression}, "use the calculator"),
             _tool_message("calculator", f"$r1 = {result}")]
    return _tool_item("tool_calculator", question, turns, result, f"$r1 is {result}")


def _tool_chain(rng):
    first, _ = _arithmetic(rng)
    factor = _number(rng, "int")
    operator = rng.choice("+-*")
    r1 = evaluate_expression(first)
    r2 = evaluate_expression(f"$r1 {operator} {factor}", {"r1": r1})
    question = f"Compute ({first}) {operator} {factor}."
    turns = [_call("calculator", {"expression": first}, "first the parentheses"),
             _tool_message("calculator", f"$r1 = {_format_number(r1)}"),
             _call("calculator", {"expression": f"$r1 {operator} {factor}"}, "then use $r1"),
             _tool_message("calculator", f"$r2 = {_format_number(r2)}")]
    return _tool_item("tool_chain", question, turns, _format_number(r2), f"$r2 is {_format_number(r2)}")


def _tool_define(rng):
    word = rng.choice(sorted(DICTIONARY))
    question = rng.choice(("What does the word {w} mean?", "Define {w}.", "Look up the meaning of {w}.")).format(w=word)
    turns = [_call("define", {"word": word}, "look up the word"), _tool_message("define", f"{word}: {DICTIONARY[word]}")]
    return _tool_item("tool_define", question, turns, DICTIONARY[word], "found the entry")


def _tool_error_expression(rng):
    a, b = _number(rng, "int"), _number(rng, "int")
    bad = f"{a} x {b}"
    good = f"{a} * {b}"
    result = _format_number(evaluate_expression(good))
    error = f"Error: invalid expression '{bad}'; use numbers, $variables, + - * / and parentheses"
    turns = [_call("calculator", {"expression": bad}, "use the calculator"), _tool_message("calculator", error),
             _call("calculator", {"expression": good}, "x means *, retry"),
             _tool_message("calculator", f"$r1 = {result}")]
    return _tool_item("tool_error_expression", f"What is {bad}?", turns, result, f"$r1 is {result}")


def _tool_error_missing_word(rng):
    word = "".join(rng.choice("bcdfghklmnprstvz") + rng.choice("aeiou") for _ in range(rng.randint(2, 3)))
    turns = [_call("define", {"word": word}, "look up the word"),
             _tool_message("define", f"Error: no entry for '{word}'")]
    return _tool_item("tool_error_missing_word", f"What does the word {word} mean?", turns, "unknown",
                      "the dictionary has no entry")


def _tool_error_busy(rng):
    expression, _ = _arithmetic(rng)
    result = _format_number(evaluate_expression(expression))
    turns = [_call("calculator", {"expression": expression}, "use the calculator"),
             _tool_message("calculator", "Error: tool busy, try again"),
             _call("calculator", {"expression": expression}, "retry the same call"),
             _tool_message("calculator", f"$r1 = {result}")]
    return _tool_item("tool_error_busy", f"What is {expression}?", turns, result, f"$r1 is {result}")


#: Made-up tools that exist only in an item's in-prompt example, composed per item from these parts (e.g.
#: ``scout2.detect_one`` with argument ``target``): hundreds of names, so the policy cannot learn a set of them and
#: must copy the name and argument key out of the example, as phase-1 IRL's pointing tools are known only from its
#: two in-prompt examples.
EXAMPLE_TOOL_PREFIXES = ("finder", "atlas", "scout", "lens", "seek", "marker", "spotter", "locator", "eye", "probe",
                         "radar", "tracker", "sensor", "viewer", "pin", "beacon", "compass", "glance", "sight", "map")
EXAMPLE_TOOL_VERBS = ("locate", "find", "spot", "detect", "point", "detect_one", "place", "mark", "search", "look",
                      "find_one", "where")
EXAMPLE_TOOL_ARGUMENTS = ("obj_name", "target", "name", "query", "object", "item", "label", "thing")


#: tool_example's question forms (one object, two objects), drawn apart for the example and the question, so the
#: question often takes another form than the example, as phase 1's benchmark questions do. None is a benchmark task.
_EXAMPLE_WHERE = (("Where is the {0}?", "Find the {0}.", "Point to the {0}.", "Locate the {0} in the image."),
                  ("Where are the {0} and the {1}?", "Find the {0} and the {1}.", "Point to the {0} and the {1}."))
_EXAMPLE_WHETHER = (("Is there a {0} in the image? Answer yes or no.", "Can you see the {0}?", "Is the {0} here?"),
                    ("Are the {0} and the {1} both in the image? Answer yes or no.",
                     "Can you see both the {0} and the {1}?"))
#: two objects compared along an axis (``scene_relation``'s words, the scene read from the tool instead of the text)
_EXAMPLE_RELATION = ("Which is {word}: the {0} or the {1}?", "Is the {0} {word} than the {1}?")
_EXAMPLE_AXES = (("x", "further left", "further right"), ("y", "nearer the top", "nearer the bottom"))
#: How many worked examples tool_example's system prompt holds (drawn from this range; phase 1's has two). With the
#: served pointer's whole responses, one or two put the median item at ~670 tokens (5% over 896), one at ~570 (all
#: under 768; the default base's ``max_length`` is 896, for tool_error_argument's retries).
EXAMPLES_PER_ITEM = (1, 1)
#: the headings of tool_example's examples, by question form
_EXAMPLE_TITLES = {"where": "locating objects", "whether": "checking for objects", "relation": "a spatial relation"}


def _example_tool(rng, served: tuple[tuple[str, ...], tuple[str, ...]] = ((), ()),
                  served_rate: float = 0.0, served_keys: tuple[str, ...] = ()) -> tuple[str, str]:
    """A made-up tool name and its object argument, e.g. ``('lens2.detect_one', 'query')``.

    Prefixes come from :data:`EXAMPLE_TOOL_PREFIXES`, methods from :data:`EXAMPLE_TOOL_VERBS` and argument keys
    from :data:`EXAMPLE_TOOL_ARGUMENTS`; with probability ``served_rate`` each is drawn instead from ``served``
    (the served tools' prefixes and methods, :func:`tool_name_words`) or ``served_keys`` (the served pointers'
    object keys, :func:`served_argument_keys`). Drawn from the corpus's ~100 words, or from hundreds of words and
    random strings (so that no set could be learnt), prefixes made a worse base in the same budget that copied
    phase 1's tool name no better (docs/findings.md).
    """
    number = rng.choice(("", "", "1", "2", "3"))
    prefixes, verbs = served
    prefix = rng.choice(prefixes) if prefixes and rng.random() < served_rate else rng.choice(EXAMPLE_TOOL_PREFIXES)
    verb = rng.choice(verbs) if verbs and rng.random() < served_rate else rng.choice(EXAMPLE_TOOL_VERBS)
    key = rng.choice(served_keys) if served_keys and rng.random() < served_rate else rng.choice(EXAMPLE_TOOL_ARGUMENTS)
    return f"{prefix}{number}.{verb}", key


def served_argument_keys(specs) -> tuple[str, ...]:
    """The object keys of the served pointers: the required string arguments of methods that also take an image
    (``obj_name`` of ``point1.detect_one(image, obj_name)``), the shape of ``tool_example``'s made-up tools.

    ``specs`` are Toolshed ``MethodSpec`` (:func:`spacetools.toolshed.config.method_specs`).
    """
    keys = set()
    for spec in specs:
        if any(param.kind == "image" for param in spec.params):
            keys.update(param.name for param in spec.params
                        if param.kind == "json" and param.required and param.json_schema.get("type") == "string")
    return tuple(sorted(keys))


def tool_name_words(names) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """The prefixes (an instance name without its trailing number) and methods of served tool names.

    >>> tool_name_words(["point1.detect_one", "point2.detect_all", "sam2.segment_from_point", "code_executor.exec"])
    (('code_executor', 'point', 'sam'), ('detect_all', 'detect_one', 'exec', 'segment_from_point'))
    """
    prefixes, verbs = set(), set()
    for name in names:
        instance, _, method = str(name).rpartition(".")
        if instance.rstrip("0123456789") and method:
            prefixes.add(instance.rstrip("0123456789"))
            verbs.add(method)
    return tuple(sorted(prefixes)), tuple(sorted(verbs))


def _example_conversation(rng, tool: str, objects: list[str], scratchpad: str = "sign") -> dict:
    """One tool_example conversation about ``objects``, in a question form of its own: where they are (the answer
    is their points), whether they are there (yes or no; an object may be missing) or, for two objects, which is
    further along an axis (a name, or yes or no), compared as the comparison tasks compare (``scratchpad``,
    :data:`COMPARE_SCRATCHPADS`; the verdict names the winner or says yes or no).

    The tool answers as the served pointer does (:func:`spacetools.tools.pointing.detection_response`: three
    decimals in its text, four in its stored variable, the overlay's image index), so the base reads the text that
    phase 1's pointer returns.
    """
    from spacetools.tools.pointing import detection_response

    form = rng.choice(("where", "whether", "relation", "relation") if len(objects) == 2 else ("where", "whether"))
    exact = [(round(rng.random(), 4), round(rng.random(), 4)) for _ in objects]
    points: list = [(f"{x:.3f}", f"{y:.3f}") for x, y in exact]
    compare, plan = "", ""
    if form == "where":
        question = rng.choice(_EXAMPLE_WHERE[len(objects) - 1]).format(*objects)
        answer = ", ".join(f"({x}, {y})" for x, y in points)
    elif form == "whether":
        question = rng.choice(_EXAMPLE_WHETHER[len(objects) - 1]).format(*objects)
        points = [p if rng.random() < 0.7 else None for p in points]
        answer = "yes" if all(points) else "no"
    else:
        axis, low_word, high_word = rng.choice(_EXAMPLE_AXES)
        index = 0 if axis == "x" else 1
        while points[0][index] == points[1][index]:
            exact[1] = (round(rng.random(), 4), round(rng.random(), 4))
            points[1] = (f"{exact[1][0]:.3f}", f"{exact[1][1]:.3f}")
        want_low, template = rng.random() < 0.5, rng.choice(_EXAMPLE_RELATION)
        question = template.format(*objects, word=low_word if want_low else high_word)
        first_low = float(points[0][index]) < float(points[1][index])
        verdicts = (objects[0], objects[1]) if template.startswith("Which") else ("yes", "no")
        answer = verdicts[0] if first_low == want_low else verdicts[1]
        asked = "<" if want_low else ">"
        if scratchpad == "axes":
            plan, asks = _axes_plan(question, axis, asked, template.startswith("Which"))
            compare = " " + _axes_relation(points[0], points[1], asks, axis, asked, verdicts)
            plan = " " + plan
        else:
            compare = f" {axis} " + _comparison(points[0][index], points[1][index], scratchpad, asked, verdicts)
        if scratchpad == "planned":
            plan = " " + _relation_plan(axis, asked, template.startswith("Which"))
    responses = [detection_response(o, e if p else None, round(rng.uniform(0.2, 0.95), 2), index)
                 for index, (o, p, e) in enumerate(zip(objects, points, exact), 1)]
    final = " ".join(f"The {o} is at ({p[0]}, {p[1]})." if p else f"There is no {o}." for o, p in zip(objects, points))
    return {"form": form, "question": question,
            "think": f"I will call {tool} on the " + " and the ".join(objects) + "." + plan,
            "responses": responses, "final": final + compare, "answer": answer}


def _argument_error(tool: str, key: str, with_image: bool, arguments: dict) -> str:
    """What the rollout shows for a call of the made-up pointer ``tool`` (``image``, ``key``) with ``arguments``
    that do not bind: the served tools' wording (:func:`spacetools.toolshed.schema.bad_arguments_text`)."""
    from spacetools.toolshed.decorator import MethodOptions
    from spacetools.toolshed.schema import (
        IMAGE,
        JSON,
        MethodSpec,
        ParamSpec,
        bad_arguments_text,
        bind_arguments,
    )

    params = ((ParamSpec("image", IMAGE, {"type": "integer"}, True, None, "image"),) if with_image else ()) + (
        ParamSpec(key, JSON, {"type": "string"}, True, None, "string"),)
    instance, _, method = tool.rpartition(".")
    spec = MethodSpec(instance, method, "", params, MethodOptions())
    return "Error: " + bad_arguments_text(spec, bind_arguments(spec, arguments)[1])


def _tool_error_argument(rng, served: tuple[tuple[str, ...], tuple[str, ...]] = ((), ()), served_rate: float = 0.0,
                         served_keys: tuple[str, ...] = (), scratchpad: str = "sign",
                         example_prompts: tuple[str, ...] = (), example_prompt_rate: float = 0.0,
                         frames: float = 0.0):
    """A ``tool_example`` whose first calls write a wrong argument key: the error names the key the tool takes, and
    the retry copies it from there (phase 1's base wrote its own key, ``item``, for ``obj_name``, and answered after
    the error instead of retrying). The wrong turn is context, not a target; the probe asks for the retry."""
    return _tool_example(rng, served, served_rate, served_keys, scratchpad, recover=True,
                         example_prompts=example_prompts, example_prompt_rate=example_prompt_rate, frames=frames)


def example_prompt_call(prompt: str) -> tuple[list[str], str, str, bool]:
    """What a system prompt with in-prompt examples (phase 1's) shows: its listed tool names, the tool its first
    example calls, that call's object key and whether it passes an ``image``.

    >>> from spacetools.agent.prompts import build_system_prompt
    >>> example_prompt_call(build_system_prompt("tools", "<tools>\\npoint1.detect_one\\n</tools>", examples=True))
    (['point1.detect_one'], 'point1.detect_one', 'obj_name', True)
    """
    listed = prompt.split("<tools>\n", 1)[1].split("\n</tools>", 1)[0].split("\n") if "<tools>\n" in prompt else []
    from spacetools.agent.prompts import EXAMPLES_HEADING

    examples = prompt.split(f"\n{EXAMPLES_HEADING}\n", 1)[-1]
    call = json.loads(re.search(r"<tool_call>\n(\{.*\})\n</tool_call>", examples).group(1))
    key = next(k for k in call["arguments"] if k != "image")
    return [name.strip() for name in listed if name.strip()], call["name"], key, "image" in call["arguments"]


#: what a framed question (:func:`_framed_question`) may say before it (``{objects}``: its objects, named as the
#: question names them) and, by the answer's form, after it
_FRAME_BEFORE = ("Look at the image.", "Use the image to answer.", "Here is a scene from a table-top camera.",
                 "Consider {objects} in the image.", "The image shows {objects}, among other things.")
_FRAME_AFTER = {"points": ("Give each point as (x, y).", "Answer with normalised coordinates.",
                           # long instructions on the answer's form, as the point tasks end (RoboSpatial vacant,
                           # RefSpatial): a base framed with the short ones alone named no part of the object
                           # (mostly `tape`, or ` p` from "point") on 38 of 40 RefSpatial questions, and part of it
                           # on 35 of 40 with the instruction cut off (docs/findings.md)
                           "Write the answer as a list of points, such as [(x1, y1)], one tuple for each point. Each "
                           "value is a number from 0 to 1: where the point lies across and down the image, counted "
                           "from its top-left corner.",
                           "Reply with a list of (x, y) tuples, e.g. [(x1, y1)], for the points that fit the "
                           "question. The coordinates must lie between 0 and 1, normalised by the width and the "
                           "height of the image."),
                "yes or no": ("Answer yes or no.", "Reply with yes or no only.", "Answer with a single word."),
                "a name": ("Answer with the object's name.", "Name one of them.")}


def _framed_question(rng, question: str, objects: list[str], answer: str, form: str) -> str:
    """``question`` inside longer, multi-line text, as benchmark questions come: a sentence before it (sometimes
    naming its objects first), an instruction on the answer's form after it, on one line or on several.

    Measured before it (``benchmarks/bench_phase1_readiness.py``): bases that called the served pointer on 96 of 96
    of the corpus's short questions under phase 1's prompt called it on 9-26 of 48 benchmark questions, which are
    longer and multi-line, naming their objects in referring phrases mid-sentence.

    >>> import random
    >>> _framed_question(random.Random(3), "Is the cup further left than the bowl?", ["cup", "bowl"], "no",
    ...                  "relation").splitlines()
    ['Use the image to answer.', 'Is the cup further left than the bowl?', 'Answer with a single word.']
    """
    kind = "points" if form == "where" else "yes or no" if answer in ("yes", "no") else "a name"
    # a question whether the objects are there never follows a sentence saying that they are
    openings = _FRAME_BEFORE if form != "whether" else [f for f in _FRAME_BEFORE if "{objects}" not in f]
    before = rng.choice(openings).format(objects=" and ".join(f"the {o}" for o in objects))
    after = rng.choice(_FRAME_AFTER[kind])
    parts = [before] if rng.random() < 0.7 else []
    parts.append(question.removesuffix(" Answer yes or no.") if kind == "yes or no" else question)
    if rng.random() < 0.7:
        parts.append(after)
    return rng.choice((" ", "\n")).join(parts)


def _tool_example(rng, served: tuple[tuple[str, ...], tuple[str, ...]] = ((), ()), served_rate: float = 0.0,
                  served_keys: tuple[str, ...] = (), scratchpad: str = "sign", recover: bool = False,
                  example_prompts: tuple[str, ...] = (), example_prompt_rate: float = 0.0, frames: float = 0.0):
    """Follow in-prompt examples: call the made-up tool they show, with the arguments they show, on new objects.

    The system prompt lists two to four made-up tools by name (the brief tools prompt) and holds
    :data:`EXAMPLES_PER_ITEM` worked examples in the layout of phase-1 IRL's (``# Examples``, ``## Example 1: ...``,
    then ``User: ... Assistant: <think>..</think><tool_call>..`` and the tool's answer), all with one of the tools,
    sometimes with an ``image``
    argument as phase 1's pointers take. The question asks about one or two other objects (two calls in one turn):
    where they are, whether they are there or which is further along an axis, in a form drawn apart from the
    examples'. Each call copies the tool name and argument key out of the examples and the object out of the
    question; the answer reads the tool's responses, written as the served pointer writes them, each with its
    overlay. The question comes after a picture, as phase 1's do (a stand-in, :func:`random_image`, which also
    stands in for the overlays: the tool's answers are made up). The profile prompts with examples (phase 1's) never
    frame a direct answer in the corpus (:func:`spacetools.policy.pretrain.layout_system_prompts`): there, examples mean
    tool calls. With probability ``example_prompt_rate`` the system prompt is instead one of ``example_prompts``
    (the profile's own prompts with examples, phase 1's) and the question is asked of the tool its examples call
    (:func:`example_prompt_call`): the corpus's questions, under the served pointer's prompt. With probability
    ``frames`` the asked question is framed (:func:`_framed_question`).
    """
    from spacetools.agent.prompts import EXAMPLES_HEADING, format_tool_call

    if example_prompts and rng.random() < example_prompt_rate:
        return _served_example(rng, rng.choice(example_prompts), scratchpad, recover, frames)
    names: dict[str, str] = {}
    listed = rng.randint(2, 4)
    while len(names) < listed:
        tool, argument = _example_tool(rng, served, served_rate, served_keys)
        names.setdefault(tool, argument)
    tool = rng.choice(sorted(names))
    argument, with_image = names[tool], rng.random() < 0.5
    # objects per call turn: the examples', then the question's
    counts = [2 if rng.random() < 0.5 else 1 for _ in range(rng.randint(*EXAMPLES_PER_ITEM) + 1)]
    phrases: list[str] = []
    while len(phrases) < sum(counts):
        phrase = _name_phrase(rng)
        if phrase not in phrases:
            phrases.append(phrase)
    groups = [phrases[sum(counts[:k]):sum(counts[:k + 1])] for k in range(len(counts))]

    def arguments(phrase):
        return {"image": 0, argument: phrase} if with_image else {argument: phrase}

    sections = []
    for number, objects in enumerate(groups[:-1], 1):
        shown = _example_conversation(rng, tool, objects, scratchpad)
        sections.append("\n".join([
            f"## Example {number}: {_EXAMPLE_TITLES[shown['form']]}", f"User: {shown['question']}",
            f"Assistant: <think>{shown['think']}</think>", *(format_tool_call(tool, arguments(o)) for o in objects),
            "User: " + "\n".join(f"<tool_response>\n{r}\n</tool_response>" for r in shown["responses"]),
            f"Assistant: <think>{shown['final']}</think>", f"<answer>{shown['answer']}</answer>"]))
    example = EXAMPLES_HEADING + "\n\n" + "\n\n".join(sections)
    schemas = [{"type": "function", "function": {"name": name, "description": "Find an object.", "parameters": {
        "type": "object", "properties": {"image": {"type": "integer"}, key: {"type": "string"}}, "required": [key]}}}
        for name, key in sorted(names.items())]
    system = names_tools_prompt(tuple(sorted(names))) + "\n\n" + example
    return _asked_item(rng, system, schemas, tool, argument, with_image, groups[-1], scratchpad, recover,
                       frames=frames)


def _asked_item(rng, system: str, schemas: list[dict], tool: str, argument: str, with_image: bool,
                objects: list[str], scratchpad: str, recover: bool, frames: float = 0.0, **meta) -> CorpusItem:
    """The asked part of a ``tool_example`` under ``system``: a question about ``objects`` after a picture, the calls
    of ``tool`` with ``argument`` (and ``image``), the responses and the answer; with ``recover``, first a call
    with a wrong key and its errors (context, not a target); with probability ``frames`` the question is framed
    (:func:`_framed_question`)."""
    asked = _example_conversation(rng, tool, objects, scratchpad)
    if frames and rng.random() < frames:
        asked["question"] = _framed_question(rng, asked["question"], objects, asked["answer"], asked["form"])
        meta["framed"] = True

    def arguments(phrase, key=argument):
        return {"image": 0, key: phrase} if with_image else {key: phrase}

    calls = [{"type": "function", "function": {"name": tool, "arguments": arguments(o)}} for o in objects]
    picture = random_image(rng)
    # each response comes with the tool's overlay, as served calls do (a stand-in: the question's picture)
    turns = [{"role": "assistant", "content": f"<think>{asked['think']}</think>", "tool_calls": calls},
             *(_tool_message(tool, [{"type": "text", "text": r}, {"type": "image", "image": picture}])
               for r in asked["responses"])]
    meta = {"tools": schemas, "form": asked["form"], **meta}
    if recover:
        wrong = rng.choice([key for key in EXAMPLE_TOOL_ARGUMENTS if key != argument])
        mistaken = [arguments(o, wrong) for o in objects]
        first = {"role": "assistant", "content": f"<think>{asked['think']}</think>", "train": False,
                 "tool_calls": [{"type": "function", "function": {"name": tool, "arguments": a}} for a in mistaken]}
        errors = [_tool_message(tool, _argument_error(tool, argument, with_image, a)) for a in mistaken]
        turns[0] = {**turns[0], "content": f"<think>The tool takes {argument}, not {wrong}.</think>"}
        turns = [first, *errors, *turns]
        meta["probe_at"] = 2 + 1 + len(errors)  # the system prompt, the question, the wrong turn, its errors
    question = [{"type": "image", "image": picture}, {"type": "text", "text": asked["question"]}]
    messages = [{"role": "system", "content": system}, {"role": "user", "content": question}, *turns,
                _answer_turn(asked["final"], asked["answer"])]
    return CorpusItem("tool_error_argument" if recover else "tool_example", messages, answer=asked["answer"],
                      expected_call=calls[0]["function"], meta=meta)


def _served_example(rng, prompt: str, scratchpad: str, recover: bool, frames: float = 0.0) -> CorpusItem:
    """A ``tool_example`` under ``prompt``, a profile prompt with examples: one or two objects asked of the tool its
    examples call, with that call's key (see :func:`_tool_example`)."""
    listed, tool, argument, with_image = example_prompt_call(prompt)
    objects = [_name_phrase(rng)]
    while rng.random() < 0.5 and len(objects) < 2:
        phrase = _name_phrase(rng)
        if phrase not in objects:
            objects.append(phrase)
    schemas = [{"type": "function", "function": {"name": name, "description": "Find an object.", "parameters": {
        "type": "object", "properties": {"image": {"type": "integer"}, argument: {"type": "string"}},
        "required": [argument]}}} for name in listed or [tool]]
    return _asked_item(rng, prompt, schemas, tool, argument, with_image, objects, scratchpad, recover, frames,
                       served_prompt=True)


TASKS = {
    "copy_span": _copy_span, "copy_long": _copy_long, "copy_number": _copy_number, "copy_names": _copy_names,
    "read_coordinate": _read_coordinate,
    "compare": _compare, "compare_yes_no": _compare_yes_no, "compare_named": _compare_named, "sort": _sort,
    "extreme": _extreme, "key_value": _key_value, "json_read": _json_read, "scene_describe": _scene_describe,
    "scene_attribute": _scene_attribute, "scene_relation": _scene_relation, "scene_position": _scene_position,
    "tool_calculator": _tool_calculator, "tool_chain": _tool_chain, "tool_define": _tool_define,
    "tool_error_expression": _tool_error_expression, "tool_error_missing_word": _tool_error_missing_word,
    "tool_error_busy": _tool_error_busy, "tool_example": _tool_example, "tool_error_argument": _tool_error_argument,
}


def is_held_out(item: CorpusItem, fraction: float = 0.05) -> bool:
    """Whether an item belongs to the probe partition (a stable hash of its user prompt).

    Dictionary questions are few, so they are split by word instead (each word in one partition only).
    """
    user = next(m["content"] for m in item.messages if m["role"] == "user")
    if not isinstance(user, str):  # a picture, then the question
        user = " ".join(part["text"] for part in user if part.get("type") == "text")
    key = user.split()[-1].strip(".?") if item.task == "tool_define" else user
    digest = int(hashlib.sha256(key.encode()).hexdigest()[:8], 16)
    return digest / 0xFFFFFFFF < fraction


class BaseCorpus:
    """Deterministic stream of corpus items: same ``seed`` and ``split`` give the same items.

    >>> a = [i.messages for i in BaseCorpus(seed=3).items(5)]
    >>> a == [i.messages for i in BaseCorpus(seed=3).items(5)]
    True
    >>> all(not is_held_out(i) for i in BaseCorpus(seed=3).items(50))
    True
    >>> all(is_held_out(i) for i in BaseCorpus(seed=3, split="probe").items(5))
    True
    """

    def __init__(self, seed: int = 0, split: str = "train", task_weights: dict[str, float] | None = None,
                 held_out_fraction: float = 0.05, system_prompts: tuple[str, ...] | list[str] = (),
                 context_rate: float = 0.0, context_turns: int = 3, image_size: int = 128,
                 tool_prompt: str = "names", tool_names: tuple[str, ...] | list[str] = (),
                 served_tool_words: float = 0.0, compare_scratchpad: str = "sign",
                 tool_arguments: tuple[str, ...] | list[str] = (), example_prompts: tuple[str, ...] | list[str] = (),
                 example_prompt_rate: float = 0.0, question_frames: float = 0.0):
        if split not in ("train", "probe"):
            raise ValueError(f"corpus split must be 'train' or 'probe', got {split!r}")
        if tool_prompt not in TOOL_PROMPTS:
            raise ValueError(f"tool_prompt must be one of {TOOL_PROMPTS}, got {tool_prompt!r}")
        #: how toy-tool items show their tools (:data:`TOOL_PROMPTS`)
        self.tool_prompt = tool_prompt
        weights = dict(task_weights or DEFAULT_TASK_WEIGHTS)
        unknown = sorted(set(weights) - set(TASKS))
        if unknown:
            raise ValueError(f"unknown corpus task(s) {unknown}; expected some of {sorted(TASKS)}")
        self.seed, self.split, self.held_out_fraction = seed, split, held_out_fraction
        self.task_names = [name for name, w in weights.items() if w > 0]
        self.task_weights = [weights[name] for name in self.task_names]
        if not 0.0 <= context_rate <= 1.0:
            raise ValueError(f"context_rate must lie in [0, 1], got {context_rate!r}")
        if context_rate and not system_prompts:
            raise ValueError("context_rate > 0 needs the profile's system prompts (system_prompts=...)")
        #: With ``system_prompts``, each question-answer item starts, with probability ``context_rate``, a
        #: conversation in the real prompt layout of up to ``context_turns`` questions (:func:`in_prompt_layout`).
        self.system_prompts, self.context_rate = tuple(system_prompts), context_rate
        self.context_turns, self.image_size = max(1, context_turns), image_size
        #: ``tool_example`` draws the parts of a share ``served_tool_words`` of its made-up names from the served
        #: tools' ``tool_names`` (:func:`tool_name_words`), and as often its argument key from ``tool_arguments``
        #: (the served pointers' object keys, :func:`served_argument_keys`)
        self.tool_names, self.served_tool_words = tuple(tool_names), served_tool_words
        self.tool_arguments = tuple(tool_arguments)
        if compare_scratchpad not in COMPARE_SCRATCHPADS:
            raise ValueError(f"compare_scratchpad must be one of {COMPARE_SCRATCHPADS}, got {compare_scratchpad!r}")
        #: the comparison tasks' reasoning before the answer (:data:`COMPARE_SCRATCHPADS`), also that of
        #: ``tool_example``'s relations
        self.compare_scratchpad = compare_scratchpad
        examples: dict = {"served": tool_name_words(self.tool_names), "served_keys": self.tool_arguments,
                          "served_rate": served_tool_words} if tool_names or tool_arguments else {}
        self._task_options = {}
        if compare_scratchpad != "sign":
            examples["scratchpad"] = compare_scratchpad
            self._task_options.update({task: {"scratchpad": compare_scratchpad}
                                       for task in ("compare", "compare_yes_no", "compare_named")})
        #: a share ``example_prompt_rate`` of tool_example's items is asked under one of ``example_prompts`` (the
        #: profile's prompts with examples: phase 1's), of the served tool they call
        self.example_prompts, self.example_prompt_rate = tuple(example_prompts), example_prompt_rate
        if example_prompt_rate and example_prompts:
            examples.update(example_prompts=self.example_prompts, example_prompt_rate=example_prompt_rate)
        if not 0.0 <= question_frames <= 1.0:
            raise ValueError(f"question_frames must lie in [0, 1], got {question_frames!r}")
        #: a share ``question_frames`` of tool_example's asked questions is framed (:func:`_framed_question`)
        self.question_frames = question_frames
        if question_frames:
            examples["frames"] = question_frames
        if examples:
            self._task_options.update({"tool_example": examples, "tool_error_argument": examples})

    def items(self, count: int | None = None) -> Iterator[CorpusItem]:
        """``count`` items (endless when ``None``) of this split."""
        rng = random.Random(f"{self.seed}:{self.split}")
        produced = 0
        want_held_out = self.split == "probe"
        while count is None or produced < count:
            item = self._draw(rng, want_held_out)
            if self.context_rate and not item.uses_tools and rng.random() < self.context_rate:
                turns = [item]
                for _ in range(rng.randint(1, self.context_turns) - 1):
                    more = self._draw(rng, want_held_out)
                    if not more.uses_tools:
                        turns.append(more)
                item = in_prompt_layout(turns, rng.choice(self.system_prompts), random_image(rng, self.image_size))
            produced += 1
            yield item

    def _draw(self, rng: random.Random, want_held_out: bool) -> CorpusItem:
        while True:
            task = rng.choices(self.task_names, self.task_weights)[0]
            item = TASKS[task](rng, **self._task_options.get(task, {}))
            if is_held_out(item, self.held_out_fraction) == want_held_out:
                return _with_tool_prompt(item, self.tool_prompt)

    def items_of(self, tasks: tuple[str, ...], count: int) -> list[CorpusItem]:
        """``count`` items spread evenly over ``tasks`` (for probes)."""
        corpus = BaseCorpus(self.seed, self.split, {t: 1.0 for t in tasks}, self.held_out_fraction,
                            tool_prompt=self.tool_prompt, tool_names=self.tool_names,
                            served_tool_words=self.served_tool_words, compare_scratchpad=self.compare_scratchpad,
                            tool_arguments=self.tool_arguments, question_frames=self.question_frames)
        return list(corpus.items(count))


def _with_tool_prompt(item: CorpusItem, tool_prompt: str) -> CorpusItem:
    """``item`` with its tools shown as ``tool_prompt`` says (the generators write the ``"schema"`` form)."""
    if tool_prompt == "schema" or not item.tools:
        return item
    names = tuple(tool["function"]["name"] for tool in item.tools)
    messages = [{"role": "system", "content": names_tools_prompt(names)}] + [
        m for m in item.messages if m["role"] != "system"]
    return dataclasses.replace(item, messages=messages, tools=None)


# ---------------------------------------------------------------------------------------- the real prompt layout
def random_image(rng: random.Random, size: int = 128):
    """A cheap stand-in picture (a plain background and a few coloured shapes), never a benchmark image."""
    from PIL import Image, ImageDraw

    def colour():
        return tuple(rng.randint(0, 255) for _ in range(3))

    image = Image.new("RGB", (size, size), colour())
    draw = ImageDraw.Draw(image)
    for _ in range(rng.randint(1, 5)):
        x0, y0 = rng.randint(0, size - 8), rng.randint(0, size - 8)
        box = (x0, y0, rng.randint(x0 + 4, size), rng.randint(y0 + 4, size))
        (draw.ellipse if rng.random() < 0.5 else draw.rectangle)(box, fill=colour())
    return image


def in_prompt_layout(items: list[CorpusItem], system_prompt: str, image=None) -> CorpusItem:
    """Question-answer ``items`` as one conversation: ``system_prompt``, the first question after ``image``,
    then the other questions as later user turns (every answer is a target).

    The layout of the teaching traces and rollouts (system prompt, image, question); several questions share one
    prompt, so its tokens are paid once.

    >>> first, second = BaseCorpus(seed=0, task_weights={"copy_names": 1}).items(2)
    >>> item = in_prompt_layout([first, second], "You can call tools.")
    >>> [m["role"] for m in item.messages]
    ['system', 'user', 'assistant', 'user', 'assistant']
    >>> item.task, item.answer == first.answer, item.meta["tasks"]
    ('in_prompt', True, ['copy_names', 'copy_names'])
    """
    if not items or any(i.uses_tools for i in items):
        raise ValueError("in_prompt_layout takes question-answer items without tools")
    messages: list[dict] = [{"role": "system", "content": system_prompt}]
    for index, item in enumerate(items):
        for message in item.messages:
            if index == 0 and message["role"] == "user" and image is not None:
                message = {"role": "user", "content": [{"type": "image", "image": image},
                                                       {"type": "text", "text": message["content"]}]}
            messages.append(message)
    return CorpusItem("in_prompt", messages, answer=items[0].answer,
                      meta={"tasks": [i.task for i in items], "answers": [i.answer for i in items]})


# ------------------------------------------------------------------------------------------------------ probe
_ANSWER = re.compile(r"<answer>(.*?)</answer>", re.DOTALL)
_FORMAT = re.compile(r"^\s*<think>.*?</think>\s*(?:<answer>.*?</answer>|(?:<tool_call>(.*?)</tool_call>\s*)+)\s*$", re.DOTALL)


def extract_answer(text: str) -> str | None:
    """Text of the first ``<answer>`` block, stripped.

    >>> extract_answer("<think>x</think>\\n<answer> 0.41 </answer>")
    '0.41'
    """
    match = _ANSWER.search(text)
    return match.group(1).strip() if match else None


def format_is_valid(text: str, tools: list[dict] | None = None) -> bool:
    """``<think>…</think>`` then one ``<answer>`` or tool calls whose JSON names a known tool with its required args.

    >>> format_is_valid('<think>a</think>\\n<tool_call>\\n{"name": "define", "arguments": {"word": "orbit"}}\\n</tool_call>', TOY_TOOLS)
    True
    >>> format_is_valid('<answer>3</answer>')
    False
    """
    match = _FORMAT.match(text)
    if not match:
        return False
    if "<tool_call>" not in text:
        return text.count("<answer>") == 1
    known = {t["function"]["name"]: t["function"]["parameters"].get("required", []) for t in tools or []}
    for body in re.findall(r"<tool_call>(.*?)</tool_call>", text, re.DOTALL):
        try:
            call = json.loads(body)
        except json.JSONDecodeError:
            return False
        if not isinstance(call, dict) or call.get("name") not in known or not isinstance(call.get("arguments"), dict):
            return False
        if any(arg not in call["arguments"] for arg in known[call["name"]]):
            return False
    return True


@dataclass
class ProbeReport:
    """What the base model can do, by free generation on held-out items."""

    copy_accuracy: float
    comparison_accuracy: float
    format_validity: float
    tool_call_accuracy: float
    num_items: int
    seconds: float
    examples: list[dict] = field(default_factory=list)
    #: Accuracy per corpus task (answer exact match; first-call match on tool tasks): where a group's misses are.
    task_accuracy: dict[str, float] = field(default_factory=dict)
    #: Exact name copies (``copy_names``) with the question set in the real layout (a profile system prompt and an
    #: image before it), as the policy meets questions in every later stage; ``None`` without system prompts.
    in_prompt_copy_accuracy: float | None = None
    #: ``tool_example``'s answers after its tool responses (exact match), by question form (``tool_answer:<form>``
    #: in ``task_accuracy``): whether the base reads the points it is given into the answer the question asks for, as
    #: phase 1's teacher must. ``None`` when not probed.
    tool_answer_accuracy: float | None = None

    def to_dict(self) -> dict:
        return asdict(self)


def first_thinks(model, processor, items: list[CorpusItem], batch_size: int = 16,
                 max_new_tokens: int = 64) -> list[str | None]:
    """The model's own ``<think>`` of each ``tool_example`` item's calling turn (greedy, from the question; None where
    it wrote none)."""
    from .generation import generate

    outputs = generate(model, processor, [i.messages[:2] for i in items], tools=[i.tools for i in items],
                       max_new_tokens=max_new_tokens, batch_size=batch_size)
    thinks = []
    for output in outputs:
        found = re.search(r"<think>(.*?)</think>", output.text, re.DOTALL)
        thinks.append(found.group(1) if found else None)
    return thinks


def own_first_think(item: CorpusItem, think: str | None) -> CorpusItem:
    """``item`` with its calling turn's ``<think>`` replaced by the model's own (``think``; kept when None): its tool
    calls and responses stay the reference's, so a continuation after them reads what the model itself planned.

    >>> item = next(i for i in BaseCorpus(seed=0).items(40) if i.task == "tool_example")
    >>> own_first_think(item, "mine").messages[2]["content"], item.messages[2]["content"] != "<think>mine</think>"
    ('<think>mine</think>', True)
    """
    if think is None:
        return item
    messages = [dict(m) for m in item.messages]
    messages[2]["content"] = f"<think>{think}</think>"
    return dataclasses.replace(item, messages=messages)


def probe(model, processor, n: int = 64, seed: int = 1234, batch_size: int = 16, max_new_tokens: int = 72,
          num_examples: int = 6, system_prompts: tuple[str, ...] | list[str] = (),
          tool_prompt: str = "names", tool_answers: bool = True, compare_scratchpad: str = "sign",
          tool_answer_tokens: int = 176) -> ProbeReport:
    """Generate freely (greedy) on ``n`` held-out items of each group: copy, comparison and tool calls.

    copy/comparison accuracy: exact match of the ``<answer>``; format validity: over all outputs;
    tool_call_accuracy: the first call on tool items equals the expected call (name and arguments).
    ``tool_prompt`` is the layout of the tool items (:data:`TOOL_PROMPTS`: the one the base was trained in).
    With ``system_prompts`` (the profile's), ``n`` held-out ``copy_names`` items are also asked in the real layout
    (each prompt in turn, a random image before the question): ``in_prompt_copy_accuracy``. With ``tool_answers``,
    ``n`` held-out ``tool_example`` conversations are continued after their tool responses: ``tool_answer_accuracy``;
    their relations reason as ``compare_scratchpad`` (the base's). The calling turn's ``<think>`` there is the model's
    own (:func:`own_first_think`: what a ``planned`` base plans, it must plan itself), its calls the reference's.
    Those continuations may write ``tool_answer_tokens`` (an ``aligned`` relation's final turn is ~75 tokens, an
    ``axes`` one's ~135: ``max_new_tokens`` would cut them before the answer).
    The made-up tools never take the served tools' words here: the probe measures copying from the examples, not a
    prior for the served names.
    """
    from .generation import generate

    start = time.perf_counter()
    corpus = BaseCorpus(seed=seed, split="probe", tool_prompt=tool_prompt, compare_scratchpad=compare_scratchpad)
    groups = {"copy": corpus.items_of(COPY_TASKS, n), "compare": corpus.items_of(COMPARE_TASKS, n),
              "tool": corpus.items_of(TOOL_TASKS, n)}
    if system_prompts:
        rng = random.Random(seed)
        groups["in_prompt"] = [in_prompt_layout([item], system_prompts[k % len(system_prompts)], random_image(rng))
                               for k, item in enumerate(corpus.items_of(("copy_names",), n))]
    scores: dict[str, list[float]] = {"copy": [], "compare": [], "format": [], "tool": [], "in_prompt": []}
    examples = []
    per_task: dict[str, list[float]] = {}
    for group, items in groups.items():
        outputs = generate(model, processor, [i.prompt_messages() for i in items], tools=[i.tools for i in items],
                           max_new_tokens=max_new_tokens, batch_size=batch_size)
        for item, output in zip(items, outputs):
            text = output.text
            scores["format"].append(float(format_is_valid(text, item.known_tools)))
            if group == "tool":
                calls = re.findall(r"<tool_call>(.*?)</tool_call>", text, re.DOTALL)
                try:
                    call = json.loads(calls[0]) if calls else None
                except json.JSONDecodeError:
                    call = None
                expected = item.expected_call
                scores["tool"].append(float(isinstance(call, dict) and call.get("name") == expected["name"]
                                            and call.get("arguments") == expected["arguments"]))
            else:
                scores[group].append(float(extract_answer(text) == item.answer))
            per_task.setdefault(item.task if group != "in_prompt" else "copy_names_in_prompt", []).append(scores[group][-1])
            if len([e for e in examples if e["group"] == group]) < num_examples // 3:
                question = item.prompt_messages()[-1]["content"]
                examples.append({"group": group, "task": item.task,
                                 "prompt": question if isinstance(question, str) else question[-1]["text"], "output": text,
                                 "expected": item.answer if group != "tool" else json.dumps(item.expected_call)})

    answer_scores: list[float] = []
    if tool_answers:
        items = corpus.items_of(("tool_example",), n)
        items = [own_first_think(i, t) for i, t in zip(items, first_thinks(model, processor, items, batch_size))]
        outputs = generate(model, processor, [i.messages[:-1] for i in items], tools=[i.tools for i in items],
                           max_new_tokens=max(max_new_tokens, tool_answer_tokens), batch_size=batch_size)
        for item, output in zip(items, outputs):
            answer_scores.append(float(extract_answer(output.text) == item.answer))
            per_task.setdefault(f"tool_answer:{item.meta['form']}", []).append(answer_scores[-1])

    def mean(values):
        return sum(values) / len(values) if values else 0.0

    return ProbeReport(copy_accuracy=mean(scores["copy"]), comparison_accuracy=mean(scores["compare"]),
                       format_validity=mean(scores["format"]), tool_call_accuracy=mean(scores["tool"]),
                       num_items=sum(len(v) for v in groups.values()) + len(answer_scores),
                       seconds=time.perf_counter() - start,
                       examples=examples, task_accuracy={t: mean(v) for t, v in sorted(per_task.items())},
                       in_prompt_copy_accuracy=mean(scores["in_prompt"]) if system_prompts else None,
                       tool_answer_accuracy=mean(answer_scores) if tool_answers else None)
