"""Turn parsing: several calls per turn, and every malformed call as an error message (never an exception)."""

from __future__ import annotations

import pytest

from spacetools.agent.parsing import parse_turn
from spacetools.toolshed.schema import describe_tool
from spacetools.toolshed.testing import Echo, LatencyPointer


@pytest.fixture(scope="module")
def specs():
    described = {**describe_tool("point1", LatencyPointer), **describe_tool("echo", Echo)}
    return {spec.name: spec for spec in described.values()}


def test_several_calls_think_and_no_answer(specs):
    text = ('<think>Point at both.</think>\n<tool_call>\n{"name": "point1.detect_one", "arguments": '
            '{"image": 0, "obj_name": "red mug"}}\n</tool_call>\n<tool_call>{"name": "point1__detect_one", '
            '"arguments": {"image": 0, "obj_name": "bowl"}}</tool_call>')
    turn = parse_turn(text, specs)
    assert turn.think == ["Point at both."]
    assert [(c.name, c.arguments["obj_name"], c.ok) for c in turn.calls] == [
        ("point1.detect_one", "red mug", True), ("point1.detect_one", "bowl", True)]
    assert turn.answer is None and len(turn.valid_calls) == 2


@pytest.mark.parametrize("body, expected, kind", [
    ('{"name": "point1.detect_one", "arguments": {"image": 0, "obj_name": "mug"', "not valid JSON", "parse_error"),
    ("[1, 2]", "must be a JSON object", "parse_error"),
    ('{"arguments": {}}', 'has no "name"', "parse_error"),
    ('{"name": "point1.detect_one", "arguments": [0, "mug"]}', 'must be a JSON object, got list', "parse_error"),
    ('{"name": "point9.detect_one", "arguments": {}}', "unknown tool 'point9.detect_one'", "unknown_tool"),
    ('{"name": "point1.find", "arguments": {"image": 0}}', "available: point1.detect_one", "unknown_tool"),
    ('{"name": "point1.detect_one", "arguments": {"image": 0}}', "missing required argument 'obj_name'",
     "bad_arguments"),
    ('{"name": "echo.add", "arguments": {"a": "one", "b": 2}}', "argument 'a' must be number", "bad_arguments"),
    ('{"name": "echo.add", "arguments": {"a": 1, "b": 2, "c": 3}}', "unexpected argument", "bad_arguments"),
])
def test_malformed_calls_become_errors(specs, body, expected, kind):
    turn = parse_turn(f"<think>t</think><tool_call>{body}</tool_call>", specs)
    assert len(turn.calls) == 1
    assert not turn.calls[0].ok and expected in turn.calls[0].error
    assert turn.calls[0].error_kind == kind and turn.calls[0].to_dict()["error_kind"] == kind


def test_unclosed_call_and_call_before_next_call():
    turn = parse_turn('<tool_call>{"name": "a.b", "arguments": {}}<tool_call>{"name": "c.d", "arguments": {}}')
    assert [c.ok for c in turn.calls] == [False, False]
    assert "not closed" in turn.calls[0].error


def test_answer_and_fenced_json_and_string_arguments():
    turn = parse_turn('<tool_call>```json\n{"name": "echo.add", "arguments": "{\\"a\\": 1, \\"b\\": 2}"}\n```'
                      '</tool_call><think>x</think><answer>(0.1, 0.2)</answer>')
    assert turn.calls[0].ok and turn.calls[0].arguments == {"a": 1, "b": 2}
    assert turn.answer == "(0.1, 0.2)"


@pytest.mark.parametrize("text", ["", "<<<", "<tool_call>", "</tool_call></answer><answer>", "\x00" * 10,
                                  "<think>" * 50, '<tool_call>{"name": 3}</tool_call>'])
def test_never_raises(text, specs):
    turn = parse_turn(text, specs)
    assert all(not c.ok for c in turn.calls)
