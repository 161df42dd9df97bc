"""Resident memory of an IRL-teacher collection, with and without handing freed heap pages back after each
generation call (``spacetools.policy.memory.release_freed_memory``), in one run.

Each mode runs ``spacetools.teachers.runs.collect_irl`` (the rollout loop, the phase-1 tools, the turn cache, the
profile's decoding) on ``--target`` traces in a fresh folder, in its own process, while this script samples that
process's resident size every second. It prints, per mode, the peak and final resident size, the turn cache's
budget, the attempts and the wall time, then the ratio of the peaks.

Usage: python benchmarks/bench_generation_memory.py --profile configs/default.yaml
           --checkpoint results/teacher_irl/final [--records results/data/train/records.parquet] [--target 60]
           [--threads 2]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("RAY_AUTH_MODE", "disabled")

CHILD = """
import json, sys, time
import spacetools.policy.generation as generation
if sys.argv[1] == "off":
    generation.release_freed_memory = lambda: False
from spacetools.config import load_profile
from spacetools.teachers.runs import collect_irl
started = time.perf_counter()
stats = collect_irl(load_profile(sys.argv[2]), sys.argv[3], sys.argv[4], sys.argv[5], target=int(sys.argv[6]),
                    progress=False)
print("RESULT " + json.dumps({"attempts": stats["attempts"], "kept": stats["kept"],
                              "wall_s": round(time.perf_counter() - started, 1)}))
"""


def resident_gb(pid: int) -> float | None:
    try:
        with open(f"/proc/{pid}/status") as handle:
            for line in handle:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1e6
    except OSError:
        return None
    return None


def run_mode(mode: str, args: argparse.Namespace) -> dict:
    out = tempfile.mkdtemp(prefix=f"memory-{mode}-")
    env = {**os.environ, "OMP_NUM_THREADS": str(args.threads)}
    child = subprocess.Popen([sys.executable, "-c", CHILD, mode, args.profile, args.checkpoint, args.records, out,
                              str(args.target)], env=env, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    samples = []
    while child.poll() is None:
        value = resident_gb(child.pid)
        if value is not None:
            samples.append(value)
        time.sleep(1.0)
    output = child.stdout.read()
    result = next((json.loads(line[7:]) for line in output.splitlines() if line.startswith("RESULT ")), None)
    if result is None:
        raise SystemExit(f"the {mode} run failed (exit {child.returncode})")
    return {"mode": mode, "peak_gb": round(max(samples), 2), "final_gb": round(samples[-1], 2), **result}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--profile", default="configs/default.yaml")
    parser.add_argument("--checkpoint", default="results/teacher_irl/final")
    parser.add_argument("--records", default="results/data/train/records.parquet")
    parser.add_argument("--target", type=int, default=60, help="kept traces wanted (the attempts follow)")
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    from spacetools.policy.turn_cache import TurnCache

    print(f"turn cache budget: {TurnCache().max_bytes / 1e9:.2f} GB")
    results = [run_mode(mode, args) for mode in ("off", "on")]
    for row in results:
        print(f"release {row['mode']:>3}: peak {row['peak_gb']:.2f} GB, final {row['final_gb']:.2f} GB, "
              f"{row['attempts']} attempts, {row['kept']} kept, {row['wall_s']:.0f} s")
    print(f"peak resident size off / on: {results[0]['peak_gb'] / results[1]['peak_gb']:.2f}x")


if __name__ == "__main__":
    main()
