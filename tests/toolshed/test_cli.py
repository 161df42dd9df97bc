"""The CLI functions: export without Ray, and serve/status/stop from other processes."""

from __future__ import annotations

import json
import os
import pathlib
import subprocess
import sys

import yaml

ROOT = pathlib.Path(__file__).resolve().parents[2]
BENCH = str(ROOT / "configs" / "tools" / "bench.yaml")


def _cli(*arguments: str, timeout: int = 180) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "spacetools.cli", *arguments],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=ROOT,
        env={**os.environ, "RAY_AUTH_MODE": "disabled"},
    )


def test_method_specs_read_a_config_without_serving_and_select_by_tool_or_method():
    import pytest

    from spacetools.toolshed.config import method_specs

    every = method_specs(BENCH)
    pointer = method_specs(BENCH, ["pointer"])
    assert pointer and {s.tool for s in pointer} == {"pointer"} and len(pointer) < len(every)
    assert [s.name for s in method_specs(BENCH, ["pointer__detect_one"])] == ["pointer.detect_one"]  # identifier form
    with pytest.raises(KeyError, match="none of"):
        method_specs(BENCH, ["no_such_tool"])


def test_export_formats_from_config(tmp_path):
    from spacetools.toolshed.cli import _specs_from_config, export_schemas

    specs, name = _specs_from_config(BENCH)
    assert name == "bench" and any(s.name == "pointer.detect_one" for s in specs)
    verl = yaml.safe_load(export_schemas(specs, "verl", toolshed_name=name))
    assert all(entry["config"]["type"] == "native" for entry in verl["tools"])
    assert json.loads(export_schemas(specs, "anthropic", toolshed_name=name))[0]["name"].count("__") == 1
    assert export_schemas(specs, "hermes", toolshed_name=name).startswith("<tools>")
    output = tmp_path / "toolshed_config.yaml"
    result = _cli(
        "toolshed",
        "export",
        "--format",
        "verl",
        "--config",
        BENCH,
        "--tools",
        "depth",
        "--output",
        str(output),
    )
    assert result.returncode == 0, result.stderr[-2000:]
    from verl.tools.tool_registry import initialize_tools_from_config

    names = sorted(tool.name for tool in initialize_tools_from_config(str(output)))
    assert names == ["depth.estimate_depth", "depth.estimate_depth_batched"]


def test_serve_status_stop_from_other_processes(ray_cluster, tmp_path):
    address = ray_cluster.get_runtime_context().gcs_address
    config = tmp_path / "tools.yaml"
    config.write_text(
        "toolshed: {name: test-cli}\ntools:\n  echo: {class: spacetools.toolshed.testing:Echo}\n"
    )
    served = _cli("toolshed", "serve", "--config", str(config), "--address", address, "--no-block")
    assert served.returncode == 0, served.stderr[-2000:]
    assert "Toolshed 'test-cli' serving" in served.stdout
    from spacetools.toolshed import connect

    assert connect("test-cli").call_sync("echo.echo", text="hi").value == "hi"
    status = _cli("toolshed", "status", "--name", "test-cli", "--address", address, "--json")
    assert status.returncode == 0, status.stderr[-2000:]
    assert json.loads(status.stdout)["tools"]["echo"]["calls"] == 1
    stopped = _cli("toolshed", "stop", "--name", "test-cli", "--address", address)
    assert stopped.returncode == 0 and "stopped" in stopped.stdout
    missing = _cli("toolshed", "status", "--name", "test-cli", "--address", address)
    assert missing.returncode == 1 and "no Toolshed named 'test-cli'" in missing.stderr
