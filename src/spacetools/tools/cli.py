"""``spacetools tools train-depth|train-pointer|accuracy``: train the learned tool models, gather accuracy.

``add_subparsers(subparsers)`` registers the ``tools`` command on the main CLI's subparsers. Training
knobs default to the embedded profile's sizes (``DepthTrainConfig`` / ``PointerTrainConfig``); a profile's
``tools.training`` (``--profile``) overrides them, and ``--set key=value`` overrides both.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

# Each pointer is served under the paper's tool name; the two differ in network, text encoder and seed.
POINTERS = {"point1": {"architecture": "film", "seed": 0}, "point2": {"architecture": "xattn", "seed": 1}}


def _overrides(pairs: list[str]) -> dict:
    """``["steps=10", "max_train_scenes=4"]`` to a dict of YAML-parsed values.

    >>> _overrides(["steps=10", "architecture=film", "max_test_scenes=null"])
    {'steps': 10, 'architecture': 'film', 'max_test_scenes': None}
    """
    import yaml

    parsed = {}
    for pair in pairs:
        if "=" not in pair:
            raise SystemExit(f"--set expects key=value, got {pair!r}")
        key, value = pair.split("=", 1)
        parsed[key.strip()] = yaml.safe_load(value)
    return parsed


def _training(args: argparse.Namespace, kind: str) -> dict:
    """The knobs for trainer ``kind``: the profile's ``tools.training.<kind>``, then ``--set`` on top."""
    section = {}
    if args.profile:
        from spacetools.config import load_profile

        section = load_profile(args.profile).tools.training.get(kind, {})
    return {**section, **_overrides(args.set)}


def _train_depth(args: argparse.Namespace) -> int:
    from .training.depth import train_depth_model

    metrics = train_depth_model(args.train, args.out, _training(args, "depth"), test_dir=args.test,
                                metrics_path=args.metrics, progress=not args.quiet)
    print(json.dumps({k: v for k, v in metrics.items() if k != "config"}, indent=2))
    return 0


def _train_pointer(args: argparse.Namespace) -> int:
    from .training.pointing import train_pointer

    config = {**POINTERS[args.name], **_training(args, "pointer")}
    out = args.out or f"results/tools/models/{args.name}"
    metrics_path = args.metrics or f"results/tools/{args.name}.json"
    metrics = train_pointer(args.train, out, config, test_dir=args.test, metrics_path=metrics_path,
                            name=args.name, progress=not args.quiet)
    print(json.dumps({k: v for k, v in metrics.items() if k != "config"}, indent=2))
    return 0


def learned_rows(metrics: dict) -> list[dict]:
    """Summary rows ``{tool, backend, metric, n, value}`` of one learned tool's accuracy JSON.

    >>> rows = learned_rows({"tool": "depth_estimator", "backend": "learned", "test": {"abs_rel": 0.1,
    ...                      "delta_1.25": 0.9, "pixels": 10, "scenes": 2}})
    >>> [(r["metric"], r["value"], r["n"]) for r in rows][:2]
    [('abs_rel', 0.1, 2), ('delta_1.25', 0.9, 2)]
    """
    test = metrics.get("test", {})
    counts = {"point_in_mask_rate": "expression_queries", "mean_distance_to_mask": "expression_queries",
              "mean_distance_to_centroid": "expression_queries", "detect_all_recall": "phrase_queries",
              "detect_all_precision": "phrase_queries"}
    skip = {"pixels", "scenes", "expression_queries", "phrase_queries"}
    rows = [{"tool": metrics["tool"], "backend": metrics["backend"], "metric": key,
             "n": int(test.get(counts.get(key, "scenes"), 0)), "value": float(value)}
            for key, value in test.items() if key not in skip]
    rows.append({"tool": metrics["tool"], "backend": metrics["backend"], "metric": "train seconds",
                 "n": int(metrics.get("steps", 0)), "value": float(metrics.get("train_seconds", float("nan")))})
    return rows


def _accuracy(args: argparse.Namespace) -> int:
    from .accuracy import measure_accuracy, summarise, write_csv

    rows = []
    for path in args.metrics:
        rows += learned_rows(json.loads(Path(path).read_text()))
    if args.classical_scenes > 0:
        rows += summarise(measure_accuracy(args.classical_scenes, args.image_size))
    write_csv(rows, args.out)
    if args.overlays:
        overlay_panel(args.models, args.test, args.overlays)
    for row in rows:
        print(f"{row['tool']:16s} {row['backend']:14s} {row['metric']:32s} n={row['n']:5d} {row['value']:.4f}")
    return 0


def overlay_panel(models_dir: str | Path, test_dir: str | Path, out: str | Path) -> Path:
    """One PNG of the learned tools on the first test scene: depth map, then point1 and point2 pointing
    at the largest object's referring expression (its true mask outlined in white)."""
    import cv2
    import numpy as np
    from PIL import Image

    from .depth_estimator import DepthEstimator
    from .pointing import Pointer
    from .training.data import load_split

    models_dir = Path(models_dir)
    scene = load_split(test_dir, max_scenes=1)
    rgb, instance = scene.rgb[0], scene.instance[0]
    target = max(scene.objects[0], key=lambda o: int((instance == o["index"]).sum()))
    outline = cv2.morphologyEx((instance == target["index"]).astype(np.uint8), cv2.MORPH_GRADIENT,
                               np.ones((3, 3), np.uint8)).astype(bool)
    depth = np.asarray(DepthEstimator(backend_options={"model": str(models_dir / "depth")}).estimate_depth(rgb).images[0])
    height = depth.shape[0]
    panels = [cv2.resize(rgb, (height, height), interpolation=cv2.INTER_NEAREST), depth]
    for name in POINTERS:
        pointed = Pointer(backend_options={"model": str(models_dir / name)}).detect_one(rgb, target["referring_expression"])
        marked = np.asarray(pointed.images[0]).copy()
        marked[outline] = 255
        panels.append(cv2.resize(marked, (height, height), interpolation=cv2.INTER_NEAREST))
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(np.concatenate(panels, axis=1)).save(out)
    return out


def add_subparsers(subparsers) -> argparse.ArgumentParser:
    """Register ``tools`` (with ``train-depth``, ``train-pointer``, ``accuracy``) on an argparse subparsers object."""
    tools = subparsers.add_parser("tools", help="the learned tool models: train, measure accuracy")
    commands = tools.add_subparsers(dest="tools_command", required=True)

    def common(parser: argparse.ArgumentParser, out: str, metrics: str) -> None:
        parser.add_argument("--train", required=True, help="train split folder or its records.parquet")
        parser.add_argument("--test", default=None, help="test split folder or its records.parquet")
        parser.add_argument("--out", default=out, help="model directory (weights, checkpoint, log)")
        parser.add_argument("--metrics", default=metrics, help="accuracy JSON to write")
        parser.add_argument("--profile", default=None, help="a profile whose tools.training overrides the defaults")
        parser.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="training config overrides")
        parser.add_argument("--quiet", action="store_true", help="no progress bar")

    depth = commands.add_parser("train-depth", help="train the default monocular depth model")
    common(depth, "results/tools/models/depth", "results/tools/depth.json")
    depth.set_defaults(handler=_train_depth)

    pointer = commands.add_parser("train-pointer", help="train one default pointer (point1 or point2)")
    pointer.add_argument("--name", required=True, choices=sorted(POINTERS))
    common(pointer, "", "")
    pointer.set_defaults(handler=_train_pointer)

    accuracy = commands.add_parser("accuracy", help="one CSV of every default backend's accuracy")
    accuracy.add_argument("--metrics", nargs="*", default=[], help="accuracy JSONs of the learned tools")
    accuracy.add_argument("--classical-scenes", type=int, default=20, help="scenes for the classical tools (0: skip)")
    accuracy.add_argument("--image-size", type=int, default=128)
    accuracy.add_argument("--out", default="results/tools/accuracy.csv")
    accuracy.add_argument("--overlays", default=None, help="also write a PNG of the learned tools' overlays")
    accuracy.add_argument("--models", default="results/tools/models", help="learned models (for --overlays)")
    accuracy.add_argument("--test", default="results/data/test", help="test split (for --overlays)")
    accuracy.set_defaults(handler=_accuracy)
    return tools
