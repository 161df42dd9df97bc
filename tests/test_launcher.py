"""The warm launcher: spacetools commands forked from one pre-imported process, exactly as if run alone."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from spacetools.launcher import LAUNCHER_ENV, socket_path_for, stop_launcher

ROOT = Path(__file__).resolve().parents[1]
SPACETOOLS = [sys.executable, "-m", "spacetools.cli"]


@pytest.fixture()
def launcher(tmp_path):
    """A launcher preloading only numpy (the mechanism, not the speed, is under test)."""
    sock = socket_path_for(tmp_path / "launcher")
    Path(sock).parent.mkdir(parents=True, exist_ok=True)
    usage = tmp_path / "usage.jsonl"
    log = open(tmp_path / "launcher.log", "wb")  # noqa: SIM115 (the daemon writes it until the fixture ends)
    env = {k: v for k, v in os.environ.items() if k != LAUNCHER_ENV}
    process = subprocess.Popen([*SPACETOOLS, "launcher", "serve", "--socket", sock, "--usage", str(usage),
                                "--preload", "numpy,spacetools.config"], stdout=log, stderr=subprocess.STDOUT,
                               env=env, start_new_session=True)
    Path(sock).with_suffix(".pid").write_text(str(process.pid))
    deadline = time.time() + 60
    while not Path(sock).exists() and time.time() < deadline:
        assert process.poll() is None, (tmp_path / "launcher.log").read_text()
        time.sleep(0.1)
    yield {"socket": sock, "usage": usage, "log": tmp_path / "launcher.log", "process": process}
    stop_launcher(sock)
    process.wait(timeout=30)
    log.close()


def _records(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()] if path.exists() else []


def _run(args, launcher, cwd, extra_env=None, **kwargs):
    env = dict(os.environ, **{LAUNCHER_ENV: launcher["socket"]}, **(extra_env or {}))
    return subprocess.run([*SPACETOOLS, *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=120,
                          check=False, **kwargs)


def test_a_forwarded_command_runs_in_a_fork_with_the_callers_cwd_streams_and_status(launcher, tmp_path):
    shutil.copy(ROOT / "configs" / "smoke.yaml", tmp_path / "p.yaml")
    ok = _run(["config", "check", "p.yaml"], launcher, cwd=tmp_path)  # a relative path: the child is in our cwd
    assert ok.returncode == 0 and "p.yaml: ok (profile 'smoke')" in ok.stdout, ok.stderr
    bad = _run(["config", "check", "missing.yaml"], launcher, cwd=tmp_path)
    assert bad.returncode == 1 and "missing.yaml" in bad.stderr
    records = _records(launcher["usage"])
    assert [r["argv"] for r in records] == [["config", "check", "p.yaml"], ["config", "check", "missing.yaml"]]
    assert [r["exit"] for r in records] == [0, 1] and all(r["cwd"] == str(tmp_path) for r in records)
    assert all(r["pid"] != launcher["process"].pid and r["cpu_s"] >= 0 for r in records)


def test_an_import_time_variable_that_differs_runs_the_command_cold(launcher, tmp_path):
    shutil.copy(ROOT / "configs" / "smoke.yaml", tmp_path / "p.yaml")
    result = _run(["config", "check", "p.yaml"], launcher, cwd=tmp_path, extra_env={"HF_HUB_OFFLINE": "0"
                  if os.environ.get("HF_HUB_OFFLINE") == "1" else "1"})
    assert result.returncode == 0 and "ok" in result.stdout
    assert _records(launcher["usage"]) == []  # not forked
    assert "runs cold (import-time variables differ: HF_HUB_OFFLINE)" in launcher["log"].read_text()


def test_killing_the_client_terminates_its_forked_job(launcher, tmp_path):
    env = dict(os.environ, **{LAUNCHER_ENV: launcher["socket"]})
    client = subprocess.Popen([*SPACETOOLS, "scenes", "generate", "--profile", str(ROOT / "configs/default.yaml"),
                               "--split", "train", "--num-scenes", "100000", "--out", str(tmp_path / "scenes"),
                               "--quiet"], cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 60
    while "runs scenes generate" not in launcher["log"].read_text() and time.time() < deadline:
        time.sleep(0.2)
    time.sleep(1.0)
    client.send_signal(signal.SIGTERM)
    assert client.wait(timeout=30) == 128 + signal.SIGTERM
    deadline = time.time() + 30
    while not _records(launcher["usage"]) and time.time() < deadline:
        time.sleep(0.2)
    (record,) = _records(launcher["usage"])
    assert record["exit"] == 128 + signal.SIGTERM and record["argv"][:2] == ["scenes", "generate"]
    with pytest.raises(ProcessLookupError):
        os.kill(record["pid"], 0)


def test_messages_that_arrive_in_one_read_are_read_one_by_one():
    import socket as sockets

    from spacetools.launcher import _receive, _send

    left, right = sockets.socketpair()
    with left, right:
        _send(left, {"pid": 7})
        _send(left, {"exit": 3})  # a quick command: both replies are in the socket before the client reads
        left.shutdown(sockets.SHUT_WR)
        pending = bytearray()
        assert _receive(right, pending=pending)[0] == {"pid": 7}
        assert _receive(right, pending=pending)[0] == {"exit": 3}
        assert _receive(right, pending=pending)[0] is None
