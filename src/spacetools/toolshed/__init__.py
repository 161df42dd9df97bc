"""Toolshed: serve Python tool classes on Ray for many concurrent conversations.

Define a tool with ``@tool_method``; serve it with :func:`serve` (or ``spacetools toolshed serve``);
call it with ``await toolshed.call("tool.method", session=..., **arguments)``. Importing this package
does not import Ray: the serving names load on first use.
"""

from __future__ import annotations


from spacetools._lazy import lazy_exports
from spacetools.toolshed.decorator import MethodOptions, tool_method
from spacetools.toolshed.outputs import ErrorKind, ToolOutput, error_output
from spacetools.toolshed.schema import (
    MethodSpec,
    anthropic_schema,
    hermes_tools_block,
    identifier_name,
    openai_schema,
    public_name,
)

__all__ = [
    "ErrorKind",
    "MethodOptions",
    "MethodSpec",
    "ToolOutput",
    "Toolshed",
    "ToolshedConfig",
    "ToolshedNoReply",
    "anthropic_schema",
    "connect",
    "error_output",
    "hermes_tools_block",
    "identifier_name",
    "job_toolshed",
    "load_config",
    "openai_schema",
    "public_name",
    "serve",
    "stop",
    "tool_method",
]

_LAZY = {
    "Toolshed": "spacetools.toolshed.client",
    "ToolshedNoReply": "spacetools.toolshed.client",
    "serve": "spacetools.toolshed.client",
    "connect": "spacetools.toolshed.client",
    "stop": "spacetools.toolshed.client",
    "job_toolshed": "spacetools.toolshed.host",
    "load_config": "spacetools.toolshed.config",
    "ToolshedConfig": "spacetools.toolshed.config",
}


__getattr__ = lazy_exports(__name__, _LAZY)
