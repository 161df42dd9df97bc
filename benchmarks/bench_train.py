"""Time split of GRPO steps with live Toolshed tools: generation, tool wait, scoring, optimisation.

    python benchmarks/bench_train.py --profile configs/default.yaml --init results/base_model --steps 2
(same as ``spacetools bench grpo``).
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")

if __name__ == "__main__":
    from spacetools.train.bench import bench_grpo

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--profile", default="configs/default.yaml")
    parser.add_argument("--init", default=None)
    parser.add_argument("--records", default=None)
    parser.add_argument("--steps", type=int, default=2)
    parser.add_argument("--phase", default="stage2_irl")
    parser.add_argument("--out", default=None)
    args = parser.parse_args()
    bench_grpo(args.profile, init=args.init, records=args.records, steps=args.steps, phase=args.phase, out=args.out)
