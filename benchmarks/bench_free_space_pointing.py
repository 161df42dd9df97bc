"""Do the pointers find what the point questions ask for, asked in the questions' own words?

    python benchmarks/bench_free_space_pointing.py --model results/tools/models/point1 [--model OTHER ...]
        [--records results/data/test/records.parquet] [--n 300]

For each pointer model (a folder written by `spacetools tools train-pointer`) and each point task whose question
names its target in one phrase, this asks the pointer for that phrase on the question's image (one detect-one
point, as the tool answers) and scores the point with the task's own reward, as an answer would be scored:

- RoboSpatial vacant: "the vacant space situated to the left of the red box" (point in the region's polygon);
- RefSpatial placement: "a free area on the table between the mug and the ball" (point in the region's mask);
- RefSpatial location: "the box" or "the red can behind the bin" (point in the object's mask).

It prints per model the share scored 1 on each task. A policy that copies that phrase into its call and answers
with the returned point scores the same. Nothing is trained; needs the data stage's split on disk.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import time

os.environ.setdefault("HF_HUB_OFFLINE", "1")

#: the phrase of each task's question that names the target, as the benchmark's templates write it
PHRASES = {
    "robospatial_vacant": r"Pinpoint a point within the (vacant space situated .+?)\. Your answer",
    "refspatial_placement": r"Please point to (a free area on the table .+?)\. Your answer",
    "refspatial_location": r"Please point to (.+?)\. Your answer",
}


def hit_rates(model: str, records, root: str, n: int) -> dict[str, tuple[int, float]]:
    """Per task: (questions asked, share whose pointer point scores 1)."""
    import numpy as np
    from PIL import Image

    from spacetools.benchmarks.schema import decode_ground_truth
    from spacetools.rewards.dispatch import score
    from spacetools.tools.training.pointing import PointerPredictor, heatmap_peaks

    predictor = PointerPredictor.load(model)
    rates = {}
    for task, pattern in PHRASES.items():
        values = []
        for record in records[records.qa_type == task].head(n).itertuples():
            found = re.search(pattern, record.question, re.S)
            if not found:
                continue
            image = record.images[0]
            path = os.path.join(root, image["image"] if isinstance(image, dict) else image)
            rgb = np.asarray(Image.open(path).convert("RGB"))
            x, y, _ = heatmap_peaks(predictor.heatmaps(rgb, [found.group(1)])[0], max_points=1)[0]
            truth = record.ground_truth if isinstance(record.ground_truth, dict) else json.loads(record.ground_truth)
            values.append(score("point", f"<answer>[({x:.4f}, {y:.4f})]</answer>", decode_ground_truth(truth)).value)
        rates[task] = (len(values), float(np.mean(values)) if values else float("nan"))
    return rates


def main() -> None:
    import pandas as pd

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", action="append", required=True, help="a pointer model folder (repeatable)")
    parser.add_argument("--records", default="results/data/test/records.parquet")
    parser.add_argument("--n", type=int, default=300, help="questions per task")
    args = parser.parse_args()
    records = pd.read_parquet(args.records)
    root = os.path.dirname(args.records)
    print(f"{'model':<40} " + " ".join(f"{task:>22}" for task in PHRASES) + "  seconds")
    for model in args.model:
        started = time.perf_counter()
        rates = hit_rates(model, records, root, args.n)
        cells = " ".join(f"{rates[t][1]:>15.3f} (n={rates[t][0]:>3})" for t in PHRASES)
        print(f"{model:<40} {cells}  {time.perf_counter() - started:.1f}")


if __name__ == "__main__":
    main()
