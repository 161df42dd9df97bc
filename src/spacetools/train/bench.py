"""One GRPO step's time split on live tools: generation, tool wait, scoring, optimisation (CPU seconds too)."""

from __future__ import annotations

import resource
import tempfile
import time
from pathlib import Path

__all__ = ["bench_grpo"]


def _cpu_seconds() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def bench_grpo(profile_path: str, init: str | None = None, records: str | None = None, steps: int = 2,
               phase: str = "stage2_irl", out: str | None = None) -> list[dict]:
    """Run ``steps`` GRPO steps of ``phase`` and print each step's split; returns the log rows."""
    from spacetools.config import load_profile
    from spacetools.train.metrics import read_log
    from spacetools.train.runner import base_checkpoint, run_stage
    from spacetools.train.variants import Stage

    profile = load_profile(profile_path)
    stage = Stage("grpo", phase, "records", prompt_phase=phase)
    directory = Path(out or tempfile.mkdtemp(prefix="bench-grpo-"))
    cpu, wall = _cpu_seconds(), time.perf_counter()
    run_stage(profile, stage, init or base_checkpoint(profile), directory, records, max_steps=steps, progress=False)
    cpu, wall = _cpu_seconds() - cpu, time.perf_counter() - wall
    rows = [row for row in read_log(directory / "log.csv") if "time_step_s" in row]  # not the probe rows
    print(f"GRPO {phase}: {steps} steps, {rows[-1].get('rollouts', 0):.0f} rollouts/step "
          f"(process CPU {cpu:.1f} s, wall {wall:.1f} s incl. start-up)")
    print(f"{'step':>4} {'total':>7} {'rollout':>8} {'generate':>9} {'tool wait*':>10} {'idle':>6} {'score':>6} "
          f"{'optimise':>9} {'calls':>6} {'reward':>7}")
    for row in rows:
        print(f"{row['step']:>4.0f} {row['time_step_s']:>7.2f} {row['time_rollout_s']:>8.2f} "
              f"{row['time_generation_s']:>9.2f} {row['time_tool_wait_s']:>10.2f} "
              f"{row['time_model_idle_on_tools_s']:>6.2f} {row['time_scoring_s']:>6.3f} "
              f"{row['time_optimisation_s']:>9.2f} {row['tool_calls']:>6.2f} {row['reward_mean']:>7.3f}")
    print("* tool wait sums every rollout's waits (they overlap); idle = the model waiting with nothing to generate")
    return rows
