"""The tool-config YAML: which tools to serve, how many actors, with what resources.

Validated against a JSON schema when loaded, so a typo fails before any actor starts. A profile is
``configs/tools/<profile>.yaml``; every field but ``class`` has a default.
"""

from __future__ import annotations

import dataclasses
import os
import pathlib
import re
from collections.abc import Sequence
from typing import Any

import yaml

__all__ = ["CONFIG_SCHEMA", "DEFAULT_NAME", "NAMESPACE", "ToolConfig", "ToolshedConfig", "load_config", "method_specs"]

DEFAULT_NAME = "toolshed"
NAMESPACE = "spacetools"

_RESOURCES = {
    "type": "object",
    "additionalProperties": False,
    "properties": {
        "num_cpus": {"type": "number", "minimum": 0},
        "num_gpus": {"type": "number", "minimum": 0},
        "memory": {"type": ["integer", "null"], "minimum": 0},
        "custom": {"type": "object", "additionalProperties": {"type": "number"}},
    },
}

_TOOL = {
    "type": "object",
    "additionalProperties": False,
    "required": ["class"],
    "properties": {
        "class": {"type": "string", "pattern": r"^[\w.]+(:[\w.]+)?$"},
        "init": {"type": "object"},
        "num_actors": {"type": "integer", "minimum": 1},
        "max_concurrency": {"type": "integer", "minimum": 1},
        "resources": _RESOURCES,
        "placement_group": {
            "type": ["object", "null"],
            "additionalProperties": False,
            "properties": {"strategy": {"enum": ["PACK", "SPREAD", "STRICT_PACK", "STRICT_SPREAD"]}},
        },
        "runtime_env": {"type": ["object", "null"]},
        "autoscale": {
            "type": ["object", "null"],
            "additionalProperties": False,
            "required": ["min_actors", "max_actors"],
            "properties": {
                "min_actors": {"type": "integer", "minimum": 0},
                "max_actors": {"type": "integer", "minimum": 1},
                "queue_per_actor": {"type": "number", "exclusiveMinimum": 0},
                "idle_s": {"type": "number", "minimum": 0},
                "interval_s": {"type": "number", "exclusiveMinimum": 0},
            },
        },
        "timeout_s": {"type": ["number", "null"], "exclusiveMinimum": 0},
        "cache": {"type": "boolean"},
        "crash_retries": {"type": "integer", "minimum": 0},
        "restart_on_timeout": {"type": "boolean"},
    },
}

CONFIG_SCHEMA = {
    "type": "object",
    "additionalProperties": False,
    "required": ["tools"],
    "properties": {
        "toolshed": {
            "type": "object",
            "additionalProperties": False,
            "properties": {
                "name": {"type": "string", "minLength": 1},
                "cache_max_bytes": {"type": "integer", "minimum": 0},
                "large_value_bytes": {"type": "integer", "minimum": 0},
                "default_timeout_s": {"type": "number", "exclusiveMinimum": 0},
                "session_ttl_s": {"type": "number", "exclusiveMinimum": 0},
                "client_lease_s": {"type": "number", "exclusiveMinimum": 0},
                "reply_grace_s": {"type": "number", "exclusiveMinimum": 0},
                "local_lane": {"type": "boolean"},
            },
        },
        "tools": {
            "type": "object",
            "minProperties": 1,
            "propertyNames": {"pattern": r"^[A-Za-z][A-Za-z0-9_]*$"},
            "additionalProperties": _TOOL,
        },
    },
}


@dataclasses.dataclass
class ToolConfig:
    """One tool pool. ``autoscale`` (min/max actors) overrides ``num_actors`` as the starting size."""

    name: str
    class_path: str
    init: dict = dataclasses.field(default_factory=dict)
    num_actors: int = 1
    max_concurrency: int = 1
    num_cpus: float = 0.0
    num_gpus: float = 0.0
    memory: int | None = None
    custom_resources: dict = dataclasses.field(default_factory=dict)
    placement_group: dict | None = None
    runtime_env: dict | None = None
    min_actors: int | None = None
    max_actors: int | None = None
    queue_per_actor: float = 1.0
    idle_s: float = 30.0
    autoscale_interval_s: float = 0.2
    timeout_s: float | None = None
    cache: bool = True
    crash_retries: int = 0
    restart_on_timeout: bool = False

    @property
    def autoscaled(self) -> bool:
        return self.max_actors is not None and self.max_actors != self.min_actors

    @property
    def initial_actors(self) -> int:
        if self.min_actors is None:
            return self.num_actors
        return max(self.min_actors, min(self.num_actors, self.max_actors or self.num_actors))

    def actor_options(self) -> dict:
        options: dict[str, Any] = {"num_cpus": self.num_cpus, "num_gpus": self.num_gpus}
        if self.memory:
            options["memory"] = self.memory
        if self.custom_resources:
            options["resources"] = dict(self.custom_resources)
        if self.runtime_env:
            options["runtime_env"] = dict(self.runtime_env)
        options["max_concurrency"] = self.max_concurrency
        return options


@dataclasses.dataclass
class ToolshedConfig:
    tools: dict[str, ToolConfig]
    name: str = DEFAULT_NAME
    cache_max_bytes: int = 1 << 30
    large_value_bytes: int = 64 * 1024
    default_timeout_s: float = 300.0
    session_ttl_s: float = 3600.0
    client_lease_s: float = 10.0  # a Ray-path caller silent this long is gone: its queued calls drop
    reply_grace_s: float = 60.0  # a client waits this long past a call's time limit for its reply, then calls it lost
    local_lane: bool = True  # same-node clients call over a Unix socket (one Ray hop instead of two)

    @classmethod
    def from_dict(cls, raw: dict) -> ToolshedConfig:
        """Validate and build a config.

        >>> cfg = ToolshedConfig.from_dict({"tools": {"calc": {"class": "m:C", "num_actors": 2}}})
        >>> cfg.tools["calc"].num_actors, cfg.name
        (2, 'toolshed')
        >>> ToolshedConfig.from_dict({"tools": {"calc": {"clas": "m:C"}}})  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        ValueError: invalid tool config at tools/calc: Additional properties are not allowed ('clas' ...)
        """
        import jsonschema

        validator = jsonschema.Draft202012Validator(CONFIG_SCHEMA)
        errors = sorted(validator.iter_errors(raw), key=lambda e: list(e.path))
        if errors:
            where = "/".join(str(p) for p in errors[0].path) or "top level"
            raise ValueError(f"invalid tool config at {where}: {errors[0].message}")
        tools = {}
        for name, entry in raw["tools"].items():
            resources = entry.get("resources", {})
            autoscale = entry.get("autoscale") or {}
            tool = ToolConfig(
                name=name,
                class_path=entry["class"],
                init=dict(entry.get("init", {})),
                num_actors=entry.get("num_actors", 1),
                max_concurrency=entry.get("max_concurrency", 1),
                num_cpus=float(resources.get("num_cpus", 0.0)),
                num_gpus=float(resources.get("num_gpus", 0.0)),
                memory=resources.get("memory"),
                custom_resources=dict(resources.get("custom", {})),
                placement_group=entry.get("placement_group"),
                runtime_env=entry.get("runtime_env"),
                min_actors=autoscale.get("min_actors"),
                max_actors=autoscale.get("max_actors"),
                queue_per_actor=float(autoscale.get("queue_per_actor", 1.0)),
                idle_s=float(autoscale.get("idle_s", 30.0)),
                autoscale_interval_s=float(autoscale.get("interval_s", 0.2)),
                timeout_s=entry.get("timeout_s"),
                cache=entry.get("cache", True),
                crash_retries=entry.get("crash_retries", 0),
                restart_on_timeout=entry.get("restart_on_timeout", False),
            )
            if (
                tool.max_actors is not None
                and tool.min_actors is not None
                and tool.min_actors > tool.max_actors
            ):
                raise ValueError(f"invalid tool config at tools/{name}/autoscale: min_actors > max_actors")
            tools[name] = tool
        top = raw.get("toolshed", {})
        return cls(
            tools=tools,
            name=top.get("name", DEFAULT_NAME),
            cache_max_bytes=top.get("cache_max_bytes", 1 << 30),
            large_value_bytes=top.get("large_value_bytes", 64 * 1024),
            default_timeout_s=float(top.get("default_timeout_s", 300.0)),
            session_ttl_s=float(top.get("session_ttl_s", 3600.0)),
            client_lease_s=float(top.get("client_lease_s", 10.0)),
            reply_grace_s=float(top.get("reply_grace_s", 60.0)),
            local_lane=bool(top.get("local_lane", True)),
        )

    def only(self, names: Sequence[str]) -> ToolshedConfig:
        """This config with only the tools ``names`` (in the config's order); an unknown name is an error.

        >>> cfg = ToolshedConfig.from_dict({"tools": {"a": {"class": "m:A"}, "b": {"class": "m:B"}}})
        >>> list(cfg.only(["b"]).tools)
        ['b']
        >>> cfg.only(["c"])
        Traceback (most recent call last):
        ...
        ValueError: tool config has no tool 'c' (it has: a, b)
        """
        names = [str(name).split(".")[0] for name in names]  # "point1.point" names a tool's method
        for name in names:
            if name not in self.tools:
                raise ValueError(f"tool config has no tool {name!r} (it has: {', '.join(self.tools)})")
        return dataclasses.replace(self, tools={k: v for k, v in self.tools.items() if k in set(names)})


_VARIABLE = re.compile(r"\$\{([A-Za-z_][A-Za-z0-9_]*)(?::-([^}]*))?\}")


def expand_variables(text: str, environment: dict[str, str] | None = None) -> str:
    """Expand ``${NAME}`` and ``${NAME:-default}`` from the environment (one profile file then serves
    several output folders, e.g. ``${SPACETOOLS_RESULTS:-results}/tools/models/depth``).

    >>> expand_variables("${ROOT:-results}/m", {}), expand_variables("${ROOT:-results}/m", {"ROOT": "r/smoke"})
    ('results/m', 'r/smoke/m')
    >>> expand_variables("${MISSING}/m", {})
    Traceback (most recent call last):
    ...
    ValueError: tool config uses ${MISSING}, which is not set and has no default
    """
    environment = os.environ if environment is None else environment

    def substitute(match: re.Match) -> str:
        name, default = match.group(1), match.group(2)
        if name in environment:
            return environment[name]
        if default is None:
            raise ValueError(f"tool config uses ${{{name}}}, which is not set and has no default")
        return default

    return _VARIABLE.sub(substitute, text)


def load_config(source: str | pathlib.Path | dict | ToolshedConfig) -> ToolshedConfig:
    """Load a tool config from a YAML path (``${VAR:-default}`` expanded), a dict, or a ToolshedConfig."""
    if isinstance(source, ToolshedConfig):
        return source
    if isinstance(source, dict):
        return ToolshedConfig.from_dict(source)
    path = pathlib.Path(source)
    if not path.exists():
        raise FileNotFoundError(f"tool config {path} does not exist")
    raw = yaml.safe_load(expand_variables(path.read_text()))
    if not isinstance(raw, dict):
        raise ValueError(f"tool config {path} must be a YAML mapping, got {type(raw).__name__}")
    return ToolshedConfig.from_dict(raw)


def method_specs(source: str | pathlib.Path | dict | ToolshedConfig, tools: Sequence[str] | None = None) -> list:
    """The ``MethodSpec`` of every method a config serves, or of ``tools`` only (tool or ``tool.method`` names).

    Imports each tool class to read its signatures and docstrings; starts nothing (no Ray, no model loads).
    """
    from .payload import import_object
    from .schema import describe_tool, select_specs

    config = load_config(source)
    specs = [spec for name, tool in config.tools.items()
             for spec in describe_tool(name, import_object(tool.class_path)).values()]
    return select_specs(specs, tools)
