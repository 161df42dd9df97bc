"""The workflow's Toolshed host: jobs (separate processes) share one Toolshed; without a host each serves its own."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
import time

import pytest

from spacetools.toolshed.host import HOST_ENV, host_address, shared_name, start_host, stop_host

CONFIG = {"toolshed": {"name": "host-test"},
          "tools": {"echo": {"class": "spacetools.toolshed.testing:Echo"}}}

# One "workflow job": get the job's Toolshed, call it, report what it saw, leave (closing as jobs do).
JOB = textwrap.dedent("""
    import json, sys
    from spacetools.toolshed.host import job_toolshed
    shed = job_toolshed(json.loads(sys.argv[1]))
    output = shed.call_sync("echo.echo", text=sys.argv[2], repeat=2)
    status = shed.status()
    print(json.dumps({"name": shed.name, "shared": shed.shared, "text": output.text,
                      "calls_before": status["tools"]["echo"]["calls"], "embedded": shed.embedded}))
    shed.close()
""")


def _job(text: str, environment: dict) -> dict:
    done = subprocess.run([sys.executable, "-c", JOB, json.dumps(CONFIG), text], env=environment, check=False,
                          capture_output=True, text=True, timeout=180)
    assert done.returncode == 0, done.stderr[-2000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


def _environment(**extra) -> dict:
    environment = {k: v for k, v in os.environ.items() if k != HOST_ENV}
    environment.update(RAY_AUTH_MODE="disabled", **extra)
    return environment


def test_jobs_share_the_hosts_toolshed_and_the_host_stops(tmp_path):
    state = tmp_path / "host.json"
    address = start_host(state, log_path=tmp_path / "host.log")
    try:
        assert host_address(state) == address
        environment = _environment(**{HOST_ENV: str(state)})
        first = _job("ab", environment)
        second = _job("cd", environment)
        assert first["shared"] and second["shared"]
        assert first["name"] == second["name"] == shared_name(CONFIG)
        assert (first["text"], second["text"]) == ("abab", "cdcd")
        # The second job's router had served the first job's call: one Toolshed outlived the job that served it.
        assert first["calls_before"] == 1 and second["calls_before"] == 2
        pid = json.loads(state.read_text())["pid"]
    finally:
        assert stop_host(state)
    deadline = time.monotonic() + 30
    while state.exists() and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not state.exists()
    assert host_address(state) is None
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)


def test_without_a_live_host_a_job_serves_its_own(tmp_path):
    stale = tmp_path / "host.json"
    stale.write_text(json.dumps({"address": "127.0.0.1:1", "pid": 2 ** 22 + 12345}))  # no such process
    assert host_address(stale) is None
    report = _job("xy", _environment(**{HOST_ENV: str(stale)}))
    assert not report["shared"]
    assert report["name"] == "host-test" and report["text"] == "xyxy" and report["calls_before"] == 1


def test_shared_name_follows_the_model_files(tmp_path):
    model = tmp_path / "model"
    model.mkdir()
    (model / "weights.bin").write_bytes(b"0" * 8)
    config = {"tools": {"echo": {"class": "spacetools.toolshed.testing:Echo", "init": {"path": str(model)}}}}
    before = shared_name(config)
    assert shared_name(config) == before
    (model / "weights.bin").write_bytes(b"1" * 16)  # a retrained model
    assert shared_name(config) != before



@pytest.mark.parametrize("imports", ["import spacetools, ray", "import ray, spacetools"])
def test_a_local_cluster_starts_whichever_is_imported_first(imports):
    """Ray reads RAY_AUTH_MODE on import. The package sets its default before (``import spacetools`` first) or not
    at all: set between the import and the start, the client and the cluster read two modes and every start failed."""
    import tempfile

    temp_dir = tempfile.mkdtemp(prefix="ray_auth_", dir="/tmp")  # Ray's socket paths must stay short
    environment = {key: value for key, value in os.environ.items() if key != "RAY_AUTH_MODE"}
    script = (f"{imports}\n"
              "from spacetools.toolshed.client import ensure_ray\n"
              f"ensure_ray(num_cpus=1, log_to_driver=False, _temp_dir={temp_dir!r})\n"
              "print(ray.get(ray.remote(lambda: 41 + 1).remote()))\n")
    done = subprocess.run([sys.executable, "-c", script], env=environment, capture_output=True, text=True, timeout=180,
                          check=False)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip().splitlines()[-1] == "42"
