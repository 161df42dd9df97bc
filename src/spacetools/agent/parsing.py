"""Parse one model turn into reasoning, tool calls (several allowed) and a final answer; never raises.

Every ``<tool_call>`` block becomes a :class:`ToolCall`; a block that is malformed (bad JSON, no name,
arguments that are not an object, an unknown tool, arguments that do not bind) carries an ``error`` that the
rollout loop shows the model as that call's tool response, so it can recover. Argument checks reuse Toolshed's
``bind_arguments`` when method specs are given; otherwise Toolshed itself reports them at call time.
"""

from __future__ import annotations

import dataclasses
import json
import re
from collections.abc import Mapping
from typing import Any

__all__ = ["TAG_PATTERNS", "ParsedTurn", "ToolCall", "extract_answer", "parse_turn"]

_THINK = re.compile(r"<think>(.*?)(?:</think>|$)", re.DOTALL)
_ANSWER = re.compile(r"<answer>(.*?)</answer>", re.DOTALL)
_CALL = re.compile(r"<tool_call>(.*?)(</tool_call>|(?=<tool_call>)|$)", re.DOTALL)
_FENCE = re.compile(r"^```(?:json)?\s*(.*?)\s*```$", re.DOTALL)
TAG_PATTERNS = {"think": _THINK, "answer": _ANSWER, "tool_call": _CALL}


@dataclasses.dataclass
class ToolCall:
    """One requested call. ``name`` is the public ``tool.method`` name; ``error`` is set when it cannot run.

    ``error_kind`` says why (Toolshed's :class:`~spacetools.toolshed.outputs.ErrorKind` names): ``parse_error`` (the
    block or its JSON), ``unknown_tool`` or ``bad_arguments`` (checked against the served schemas).
    """

    name: str
    arguments: dict
    raw: str = ""
    error: str | None = None
    id: str | None = None
    error_kind: str | None = None

    def __post_init__(self):
        if self.error is not None and self.error_kind is None:
            self.error_kind = "parse_error"

    @property
    def ok(self) -> bool:
        return self.error is None

    def to_dict(self) -> dict:
        return {"id": self.id, "name": self.name, "arguments": self.arguments, "raw": self.raw, "error": self.error,
                "error_kind": self.error_kind}


@dataclasses.dataclass
class ParsedTurn:
    """What one assistant turn contains."""

    text: str
    think: list[str]
    calls: list[ToolCall]
    answer: str | None

    @property
    def has_answer(self) -> bool:
        return self.answer is not None

    @property
    def valid_calls(self) -> list[ToolCall]:
        return [call for call in self.calls if call.ok]


def extract_answer(text: str) -> str | None:
    """The last ``<answer>…</answer>`` of ``text``, stripped; None when there is none.

    >>> extract_answer("<think>x</think><answer> (0.2, 0.3) </answer>")
    '(0.2, 0.3)'
    >>> extract_answer("no tags") is None
    True
    """
    found = _ANSWER.findall(text or "")
    return found[-1].strip() if found else None


def _loads(body: str) -> Any:
    body = body.strip()
    fenced = _FENCE.match(body)
    if fenced:
        body = fenced.group(1)
    return json.loads(body)


def _specs_by_name(specs: Any) -> dict | None:
    if specs is None:
        return None
    if isinstance(specs, Mapping):
        return dict(specs)
    if hasattr(specs, "specs"):  # a Toolshed client
        return specs.specs()
    return {spec.name: spec for spec in specs}


def _parse_call(block: str, closed: bool, specs: dict | None) -> ToolCall:
    from spacetools.toolshed.schema import bad_arguments_text, bind_arguments, identifier_name, public_name

    raw = block.strip()
    if not closed:
        return ToolCall("", {}, raw, "the <tool_call> block is not closed with </tool_call> (was the response "
                        "cut off?). Write each call as <tool_call>{\"name\": ..., \"arguments\": {...}}</tool_call>.")
    try:
        payload = _loads(raw)
    except json.JSONDecodeError as error:
        return ToolCall("", {}, raw, f"the tool call is not valid JSON ({error.msg} at character {error.pos}). "
                        "Write {\"name\": \"tool.method\", \"arguments\": {...}} with double quotes.")
    if not isinstance(payload, dict):
        return ToolCall("", {}, raw, f"the tool call must be a JSON object with \"name\" and \"arguments\", "
                        f"got a {type(payload).__name__}.")
    name = payload.get("name")
    if not isinstance(name, str) or not name.strip():
        return ToolCall("", {}, raw, "the tool call has no \"name\" (a string such as \"tool.method\").")
    name = public_name(name.strip())
    arguments = payload.get("arguments", payload.get("parameters", {}))
    if isinstance(arguments, str):  # some models double-encode the arguments
        try:
            arguments = json.loads(arguments)
        except json.JSONDecodeError:
            pass
    if arguments is None:
        arguments = {}
    if not isinstance(arguments, dict):
        return ToolCall(name, {}, raw, f"the \"arguments\" of {name} must be a JSON object, "
                        f"got {type(arguments).__name__}.")
    if specs is not None:
        spec = specs.get(name) or specs.get(identifier_name(name))
        if spec is None:
            tool = name.partition(".")[0]
            same_tool = sorted(n for n in specs if n.partition(".")[0] == tool)
            listed = same_tool or sorted(specs)
            return ToolCall(name, arguments, raw, f"unknown tool {name!r}; available: {', '.join(listed)}.",
                            error_kind="unknown_tool")
        _, problem = bind_arguments(spec, arguments)
        if problem:
            return ToolCall(name, arguments, raw, bad_arguments_text(spec, problem), error_kind="bad_arguments")
    return ToolCall(name, arguments, raw)


def parse_turn(text: str, specs: Any = None) -> ParsedTurn:
    """Split one model response into its parts; malformed calls carry an error message instead of raising.

    ``specs`` (``{"tool.method": MethodSpec}``, a list of specs, or a Toolshed) enables checks of tool
    names and arguments before anything is sent.

    >>> turn = parse_turn('<think>look</think><tool_call>{"name": "pointer__detect_one", '
    ...                   '"arguments": {"image": 0, "obj_name": "mug"}}</tool_call><tool_call>{oops}</tool_call>')
    >>> turn.think, [c.name for c in turn.calls], turn.calls[1].error[:31]
    (['look'], ['pointer.detect_one', ''], 'the tool call is not valid JSON')
    >>> parse_turn("<think>done</think><answer>Yes</answer>").answer
    'Yes'
    """
    text = text or ""
    spec_map = _specs_by_name(specs)
    think = [part.strip() for part in _THINK.findall(text)]
    calls = [_parse_call(body, bool(end), spec_map) for body, end in _CALL.findall(text)]
    return ParsedTurn(text=text, think=think, calls=calls, answer=extract_answer(text))
