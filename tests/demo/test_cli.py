"""``spacetools demo``: its options map onto DemoConfig, and the command serves the page on loopback (with and
without tools), stopping cleanly on Ctrl-C."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
import urllib.request
from pathlib import Path

from spacetools.cli import build_parser
from spacetools.demo.cli import _config_from_args


def test_options_map_onto_the_config(tmp_path):
    args = build_parser().parse_args(["demo", "--port", "0", "--no-tools", "--results", str(tmp_path),
                                      "--api-model", "openai:some-model", "--max-upload-mb", "3",
                                      "--checkpoint", "ckpt"])
    config = _config_from_args(args)
    assert (config.port, config.tools, config.results_dirs) == (0, False, [str(tmp_path)])
    assert config.api_models == ["openai:some-model"] and config.checkpoints == ["ckpt"]
    assert config.max_upload_mb == 3.0 and config.host == "127.0.0.1"
    assert config.resolved_runs_dir() == tmp_path / "demo" / "runs"


def _start(tmp_path, *options):
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "PYTHONUNBUFFERED": "1"}
    # stderr to a file: an unread pipe fills up with the server's logs and blocks it (a hang, not a failure)
    errors = tmp_path / "demo-stderr.log"
    # Ctrl-C as a terminal delivers it: a suite started in the background (as CI's may be) ignores SIGINT, the
    # child would inherit that, and Python installs no KeyboardInterrupt handler for an ignored SIGINT.
    previous = signal.signal(signal.SIGINT, signal.SIG_DFL)
    try:
        process = subprocess.Popen([sys.executable, "-m", "spacetools.cli", "demo", "--port", "0", "--results",
                                    str(tmp_path), *options], stdout=subprocess.PIPE, stderr=errors.open("w"),
                                   text=True, env=env)
    finally:
        signal.signal(signal.SIGINT, previous)
    line = process.stdout.readline()
    assert line.startswith("SpaceTools demo: http://127.0.0.1:"), (line, errors.read_text()[-3000:])
    threading.Thread(target=process.stdout.read, daemon=True).start()  # keep draining stdout too
    return process, line.split()[2]


def _get(url, timeout_s=60.0):
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return json.loads(urllib.request.urlopen(url, timeout=5).read())
        except OSError:
            assert time.monotonic() < deadline, f"{url} did not answer"
            time.sleep(0.2)


def _children(pid: int) -> set[str]:
    """Command names of the live (not zombie) processes whose parent is ``pid``."""
    names = set()
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            text = stat.read_text()
        except OSError:
            continue
        name, rest = text[text.index("(") + 1: text.rindex(")")], text[text.rindex(")") + 2:].split()
        if int(rest[1]) == pid and rest[0] not in "ZX":
            names.add(name)
    return names


def test_the_command_serves_the_page_and_stops_on_interrupt(tmp_path):
    process, url = _start(tmp_path, "--no-tools")
    try:
        health = _get(f"{url}/healthz")
        assert health == {"ok": True, "toolshed": "disabled"}
        page = urllib.request.urlopen(url, timeout=5).read().decode()
        assert "<title>SpaceTools · interactive demo</title>" in page
        config = json.loads(urllib.request.urlopen(f"{url}/api/config", timeout=5).read())
        assert config["splits"] == [] and config["modes"] == ["tools", "direct", "cot"]
    finally:
        process.send_signal(signal.SIGINT)
        code = process.wait(timeout=180)  # Ray and uvicorn shut down slowly on a loaded 2-core machine
    assert code == 0


def test_ray_outlives_the_thread_that_loads_the_tools(tmp_path):
    """Ray's GCS dies with the thread that spawned it: the demo must start Ray on its main thread."""
    import yaml

    config = tmp_path / "tools.yaml"
    config.write_text(yaml.safe_dump({"toolshed": {"name": "demo-cli-test"}, "tools": {
        "image_ops": {"class": "spacetools.tools.image_ops:ImageOps", "resources": {"num_cpus": 0}}}}))
    process, url = _start(tmp_path, "--tool-config", str(config))
    try:
        deadline = time.monotonic() + 180
        while (status := _get(f"{url}/api/status"))["state"] != "ready":
            assert status["state"] in ("idle", "starting") and time.monotonic() < deadline, status
            time.sleep(0.5)
        assert sorted(status["tools"]) == ["image_ops"]
        time.sleep(1.0)  # the loader thread has ended by now
        assert {"gcs_server", "raylet"} <= _children(process.pid)
        assert _get(f"{url}/api/status")["state"] == "ready"
    finally:
        process.send_signal(signal.SIGINT)
        code = process.wait(timeout=180)
    assert code == 0
