"""Method schemas from type hints and Google docstrings; exports to OpenAI, Anthropic and Hermes.

One `MethodSpec` per exposed method is the single source for every format and for argument
checking. Parameters typed as images or arrays are *references*: an image index in the conversation
or a ``"$variable"`` name, resolved next to the tool. Public names are ``tool.method``; providers
and TRL that forbid dots get ``tool__method`` (:func:`identifier_name` / :func:`public_name`).
"""

from __future__ import annotations

import dataclasses
import inspect
import json
import re
import types
import typing
from collections.abc import Callable, Sequence
from typing import Any

from spacetools.toolshed.decorator import MethodOptions, iter_tool_methods

__all__ = [
    "MethodSpec",
    "ParamSpec",
    "anthropic_schema",
    "bind_arguments",
    "describe_method",
    "describe_tool",
    "hermes_tools_block",
    "identifier_name",
    "openai_schema",
    "parse_google_docstring",
    "public_name",
    "select_specs",
]

IDENTIFIER_SEPARATOR = "__"
_NAME_PATTERN = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")

# Parameter kinds: how a value reaches the tool.
JSON, IMAGE, ARRAY, ANY = "json", "image", "array", "any"


@dataclasses.dataclass(frozen=True)
class ParamSpec:
    name: str
    kind: str
    json_schema: dict
    required: bool
    default: Any = None
    type_name: str = "any"


@dataclasses.dataclass(frozen=True)
class MethodSpec:
    """Everything Toolshed knows about one exposed method (picklable, no reference to the class)."""

    tool: str
    method: str
    description: str
    params: tuple[ParamSpec, ...]
    options: MethodOptions
    returns: str = ""

    @property
    def name(self) -> str:
        return f"{self.tool}.{self.method}"

    @property
    def identifier(self) -> str:
        return identifier_name(self.name)

    def signature(self) -> str:
        """A readable signature for error messages: ``depth.estimate(image: image, scale: number = 1.0)``."""
        rendered = []
        for param in self.params:
            text = f"{param.name}: {param.type_name}"
            if not param.required:
                text += f" = {param.default!r}"
            rendered.append(text)
        return f"{self.name}({', '.join(rendered)})"

    def parameters_schema(self) -> dict:
        properties = {p.name: p.json_schema for p in self.params}
        return {
            "type": "object",
            "properties": properties,
            "required": [p.name for p in self.params if p.required],
        }


def identifier_name(name: str) -> str:
    """Map ``tool.method`` to a Python-identifier-safe name (TRL, OpenAI, Anthropic).

    >>> identifier_name("depth_estimator.estimate_depth")
    'depth_estimator__estimate_depth'
    >>> public_name("depth_estimator__estimate_depth")
    'depth_estimator.estimate_depth'
    """
    return name.replace(".", IDENTIFIER_SEPARATOR, 1)


def public_name(name: str) -> str:
    """Inverse of :func:`identifier_name`; a name that already has a dot is returned unchanged."""
    if "." in name or IDENTIFIER_SEPARATOR not in name:
        return name
    return name.replace(IDENTIFIER_SEPARATOR, ".", 1)


def select_specs(specs: list, tools: Sequence[str] | None) -> list:
    """The ``specs`` of the named tools or ``tool.method`` names (public or identifier form); all for none.

    Raises ``KeyError`` when none of ``tools`` is among them.
    """
    if not tools:
        return list(specs)
    wanted = {public_name(t) for t in tools}
    chosen = [s for s in specs if s.name in wanted or s.tool in wanted]
    if not chosen:
        raise KeyError(f"none of {sorted(wanted)} among {[s.name for s in specs]}")
    return chosen


def parse_google_docstring(docstring: str | None) -> tuple[str, dict[str, str], str]:
    """Split a Google-style docstring into (description, {argument: text}, returns text).

    >>> parse_google_docstring('''Add numbers.
    ...
    ...     Args:
    ...         a (float): first
    ...             number.
    ...         b: second number.
    ...
    ...     Returns:
    ...         The sum.
    ...     ''')
    ('Add numbers.', {'a': 'first number.', 'b': 'second number.'}, 'The sum.')
    """
    if not docstring:
        return "", {}, ""
    lines = inspect.cleandoc(docstring).splitlines()
    description: list[str] = []
    arguments: dict[str, str] = {}
    returns: list[str] = []
    section = "description"
    current: str | None = None
    for line in lines:
        stripped = line.strip()
        header = stripped.rstrip(":").lower()
        if stripped.endswith(":") and header in {"args", "arguments", "parameters", "params"}:
            section, current = "args", None
            continue
        if stripped.endswith(":") and header in {"returns", "return", "yields"}:
            section = "returns"
            continue
        if stripped.endswith(":") and header in {"raises", "examples", "example", "note", "notes"}:
            section = "other"
            continue
        if section == "description":
            description.append(stripped)
        elif section == "args":
            match = re.match(r"^(\*{0,2}\w+)\s*(\([^)]*\))?\s*:\s*(.*)$", stripped)
            if match and not line.startswith("        "):
                current = match.group(1).lstrip("*")
                arguments[current] = match.group(3)
            elif current and stripped:
                arguments[current] = (arguments[current] + " " + stripped).strip()
        elif section == "returns" and stripped:
            returns.append(stripped)
    summary = " ".join(" ".join(description).split())
    return summary, arguments, " ".join(returns)


def _is_image_type(hint: Any) -> bool:
    module = getattr(hint, "__module__", "") or ""
    return module.startswith("PIL") and getattr(hint, "__name__", "") == "Image"


def _is_array_type(hint: Any) -> bool:
    module = getattr(hint, "__module__", "") or ""
    return module.startswith(("numpy", "torch"))


def _schema_for_hint(hint: Any) -> tuple[str, dict, str]:
    """(kind, JSON schema, readable type name) for a type hint."""
    if hint is inspect.Parameter.empty or hint is Any or hint is object:
        return ANY, {"type": "string"}, "any"
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if origin is typing.Annotated:
        return _schema_for_hint(args[0])
    if origin in (typing.Union, types.UnionType):
        members = [a for a in args if a is not type(None)]
        if len(members) == 1:
            return _schema_for_hint(members[0])
        kinds = [_schema_for_hint(m) for m in members]
        if any(k[0] == IMAGE for k in kinds):
            return IMAGE, {"type": "integer"}, "image"
        if any(k[0] == ARRAY for k in kinds):
            return ARRAY, {"type": "string"}, "array"
        return JSON, {"anyOf": [k[1] for k in kinds]}, " | ".join(k[2] for k in kinds)
    if origin is typing.Literal:
        values = list(args)
        base = {str: "string", int: "integer", float: "number", bool: "boolean"}.get(
            type(values[0]), "string"
        )
        return JSON, {"type": base, "enum": values}, "one of " + ", ".join(repr(v) for v in values)
    if hint is bool:
        return JSON, {"type": "boolean"}, "boolean"
    if hint is int:
        return JSON, {"type": "integer"}, "integer"
    if hint is float:
        return JSON, {"type": "number"}, "number"
    if hint is str:
        return JSON, {"type": "string"}, "string"
    if origin in (list, tuple, typing.Sequence) or hint in (list, tuple):
        schema: dict = {"type": "array"}
        if args and args[-1] is not Ellipsis:
            item_kind, item_schema, item_name = _schema_for_hint(args[0])
            if item_kind == JSON:
                schema["items"] = item_schema
            return JSON, schema, f"list of {item_name}"
        return JSON, schema, "list"
    if origin is dict or hint is dict:
        return JSON, {"type": "object"}, "object"
    if _is_image_type(hint):
        return IMAGE, {"type": "integer"}, "image"
    if _is_array_type(hint):
        return ARRAY, {"type": "string"}, "array"
    return ANY, {"type": "string"}, getattr(hint, "__name__", str(hint))


_REFERENCE_HELP = {
    IMAGE: (
        'Index of an image in the conversation (0 = the first), or a variable name such as "$cropped_image".'
    ),
    ARRAY: 'A variable name from an earlier tool call, such as "$depth_map".',
    ANY: 'A value or a variable name such as "$name".',
}


def describe_method(tool: str, method_name: str, function: Callable, options: MethodOptions) -> MethodSpec:
    """Build the :class:`MethodSpec` of one decorated function."""
    description, argument_docs, returns = parse_google_docstring(function.__doc__)
    try:
        hints = typing.get_type_hints(function, include_extras=True)
    except Exception:  # unresolvable forward references: fall back to raw annotations
        hints = dict(getattr(function, "__annotations__", {}))
    params = []
    for index, (pname, parameter) in enumerate(inspect.signature(function).parameters.items()):
        if index == 0 and pname in ("self", "cls"):
            continue
        if parameter.kind in (parameter.VAR_POSITIONAL, parameter.VAR_KEYWORD):
            continue
        kind, schema, type_name = _schema_for_hint(hints.get(pname, parameter.annotation))
        text = argument_docs.get(pname, "")
        if kind in _REFERENCE_HELP:
            text = (text + " " + _REFERENCE_HELP[kind]).strip()
        schema = dict(schema)
        if text:
            schema["description"] = text
        required = parameter.default is inspect.Parameter.empty
        params.append(
            ParamSpec(pname, kind, schema, required, None if required else parameter.default, type_name)
        )
    return MethodSpec(tool, method_name, description or method_name, tuple(params), options, returns)


def describe_tool(tool: str, tool_class: type) -> dict[str, MethodSpec]:
    """Specs of every ``@tool_method`` of a class, keyed by method name."""
    if not _NAME_PATTERN.match(tool) or IDENTIFIER_SEPARATOR in tool:
        raise ValueError(f"tool name {tool!r} must be an identifier without '__'")
    specs = {}
    for method_name, function, options in iter_tool_methods(tool_class):
        if not _NAME_PATTERN.match(method_name):
            raise ValueError(f"method name {method_name!r} of tool {tool!r} must be an identifier")
        specs[method_name] = describe_method(tool, method_name, function, options)
    if not specs:
        raise ValueError(f"{tool_class.__qualname__} has no @tool_method methods")
    return specs


def openai_schema(spec: MethodSpec, *, identifier: bool = True) -> dict:
    """OpenAI function-tool schema (``{"type": "function", "function": {...}}``)."""
    return {
        "type": "function",
        "function": {
            "name": spec.identifier if identifier else spec.name,
            "description": spec.description,
            "parameters": spec.parameters_schema(),
        },
    }


def anthropic_schema(spec: MethodSpec) -> dict:
    """Anthropic tool schema (``{"name", "description", "input_schema"}``); names use ``tool__method``."""
    return {
        "name": spec.identifier,
        "description": spec.description,
        "input_schema": spec.parameters_schema(),
    }


def hermes_tools_block(specs: list[MethodSpec], *, identifier: bool = False) -> str:
    """A Qwen/Hermes system-prompt ``<tools>`` block, one JSON function schema per line."""
    lines = [json.dumps(openai_schema(spec, identifier=identifier), ensure_ascii=False) for spec in specs]
    return "<tools>\n" + "\n".join(lines) + "\n</tools>"


_JSON_CHECKS: dict[str, Callable[[Any], bool]] = {
    "integer": lambda v: isinstance(v, int) and not isinstance(v, bool),
    "number": lambda v: isinstance(v, (int, float)) and not isinstance(v, bool),
    "string": lambda v: isinstance(v, str),
    "boolean": lambda v: isinstance(v, bool),
    "array": lambda v: isinstance(v, (list, tuple)),
    "object": lambda v: isinstance(v, dict),
}


def is_variable_reference(value: Any) -> bool:
    return (
        isinstance(value, str)
        and len(value) > 1
        and value[0] == "$"
        and _NAME_PATTERN.match(value[1:]) is not None
    )


def _check_json(value: Any, schema: dict) -> bool:
    if "anyOf" in schema:
        return any(_check_json(value, s) for s in schema["anyOf"])
    if "enum" in schema and value not in schema["enum"]:
        return False
    check = _JSON_CHECKS.get(schema.get("type", ""))
    if check is None:
        return True
    if not check(value):
        return False
    if schema.get("type") == "array" and "items" in schema:
        return all(_check_json(item, schema["items"]) for item in value)
    return True


def bad_arguments_text(spec: MethodSpec, problem: str) -> str:
    """The error text of a call whose arguments do not bind (Toolshed's and the rollout parser's, one wording).

    >>> from spacetools.toolshed.decorator import MethodOptions
    >>> spec = MethodSpec("point1", "detect_one", "", (ParamSpec("obj_name", JSON, {"type": "string"}, True, None,
    ...                   "string"),), MethodOptions())
    >>> bad_arguments_text(spec, bind_arguments(spec, {"item": "mug"})[1])
    "bad arguments for point1.detect_one: unexpected argument(s) 'item'; missing required argument 'obj_name'. \
Expected: point1.detect_one(obj_name: string)"
    """
    return f"bad arguments for {spec.name}: {problem}"


def bind_arguments(spec: MethodSpec, arguments: dict) -> tuple[dict, str | None]:
    """Check ``arguments`` against the spec; returns (arguments with defaults, error text or None).

    Integers are accepted for numbers; ``"$name"`` is accepted for any parameter (resolved later);
    image parameters take an image index. The error text names the problem and the signature.

    >>> from spacetools.toolshed.decorator import MethodOptions
    >>> spec = MethodSpec("m", "f", "", (ParamSpec("x", JSON, {"type": "number"}, True, None, "number"),),
    ...                   MethodOptions())
    >>> bind_arguments(spec, {"x": 1})
    ({'x': 1}, None)
    >>> bind_arguments(spec, {"x": "a"})[1]
    "argument 'x' must be number, got str 'a'. Expected: m.f(x: number)"
    """
    if not isinstance(arguments, dict):
        return (
            {},
            f"arguments must be an object, got {type(arguments).__name__}. Expected: {spec.signature()}",
        )
    known = {p.name: p for p in spec.params}
    problems = []
    unknown = [name for name in arguments if name not in known]
    if unknown:
        problems.append("unexpected argument(s) " + ", ".join(repr(n) for n in unknown))
    bound = {}
    for param in spec.params:
        if param.name not in arguments:
            if param.required:
                problems.append(f"missing required argument {param.name!r}")
            else:
                bound[param.name] = param.default
            continue
        value = arguments[param.name]
        bound[param.name] = value
        if is_variable_reference(value) or param.kind == ANY:
            continue
        if param.kind == IMAGE:
            if isinstance(value, bool) or not (
                isinstance(value, int) or not isinstance(value, (str, float, list, dict))
            ):
                problems.append(
                    f"argument {param.name!r} must be an image index (integer) or a "
                    f'"$variable", got {value!r}'
                )
            continue
        if param.kind == ARRAY:
            if isinstance(value, (str, int, float, bool)):
                problems.append(f'argument {param.name!r} must be a "$variable" name, got {value!r}')
            continue
        if not _check_json(value, param.json_schema):
            shown = repr(value) if len(repr(value)) < 60 else repr(value)[:57] + "..."
            problems.append(
                f"argument {param.name!r} must be {param.type_name}, got {type(value).__name__} {shown}"
            )
    if problems:
        return bound, "; ".join(problems) + f". Expected: {spec.signature()}"
    return bound, None
