"""A generated split as arrays for the tool models: RGB, metric depth, instance masks, pointing queries.

Reads the files that ``spacetools scenes generate`` writes beside ``records.parquet`` (``images/``,
``depth/`` in mm, ``masks/`` as index + 1, ``scenes/*.json``); the whole split fits in memory at our
sizes (2000 scenes at 128 px ≈ 230 MB). Pointing queries come from the scenes' own referring
expressions (one target) and attribute phrases such as "red box" (every matching object), and from free
table space beside or between objects ("vacant space to the left of the red box"), which RoboRefer points
at in the paper (RoboSpatial vacant, RefSpatial placement).
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace

import numpy as np
from PIL import Image

__all__ = ["FREE_SPACE_PHRASES", "PointingQuery", "SplitArrays", "free_space_queries", "load_split", "normalise_text",
           "pointing_queries", "split_directory"]


@dataclass
class PointingQuery:
    """One text query about one scene: ``targets`` are the object indices it refers to."""

    scene: int
    text: str
    targets: tuple[int, ...]
    expression: bool  # a referring expression (one object); otherwise an attribute phrase
    region: np.ndarray | None = None  # free table space (a boolean mask of the render): the target, in place of targets
    anchors: tuple[int, ...] = ()  # a free-space query's objects, the ones its words name


@dataclass
class SplitArrays:
    """A split in memory. ``instance`` holds the object index per pixel (-1: none)."""

    scene_ids: list[str]
    rgb: np.ndarray  # (N, H, W, 3) uint8
    depth: np.ndarray  # (N, H, W) float32 metres (far-plane pixels hold the far distance)
    instance: np.ndarray  # (N, H, W) int16
    focal_length_px: np.ndarray  # (N,)
    far_m: np.ndarray  # (N,) the renderer's far plane: pixels at it saw no geometry
    objects: list[list[dict]] = field(default_factory=list)  # per scene: scene-spec dict + annotation dict
    scenes: list[dict] = field(default_factory=list)  # per scene: the Scene's dict (camera, table, object poses)

    def __len__(self) -> int:
        return len(self.scene_ids)


def split_directory(path: str | Path) -> Path:
    """The split folder of ``path`` (the folder itself or its ``records.parquet``), checked."""
    path = Path(path)
    if path.suffix == ".parquet":
        path = path.parent
    if not (path / "scenes").is_dir():
        raise FileNotFoundError(
            f"{path} has no scenes/ folder; expected a split written by `spacetools scenes generate` "
            "(with save_scene_files on)"
        )
    return path


def load_split(path: str | Path, max_scenes: int | None = None) -> SplitArrays:
    """Load a generated split (folder or its records.parquet), at most ``max_scenes`` scenes."""
    root = split_directory(path)
    files = sorted((root / "scenes").glob("*.json"))
    if max_scenes is not None:
        files = files[:max_scenes]
    if not files:
        raise FileNotFoundError(f"{root}/scenes holds no scene files")
    ids, rgbs, depths, instances, focals, fars, objects, scenes = [], [], [], [], [], [], [], []
    for file in files:
        labels = json.loads(file.read_text())
        paths = labels["files"]
        ids.append(file.stem)
        rgbs.append(np.asarray(Image.open(root / paths["rgb"]).convert("RGB")))
        depths.append(np.asarray(Image.open(root / paths["depth_mm_uint16"]), dtype=np.float32) / 1000.0)
        instances.append(np.asarray(Image.open(root / paths["instance_mask_plus_one"])).astype(np.int16) - 1)
        focals.append(float(labels["intrinsics"][0][0]))
        fars.append(float(labels["scene"]["camera"].get("far", 4.0)))
        specs = labels["scene"]["objects"]
        scenes.append(labels["scene"])
        objects.append([{**spec, **annotation} for spec, annotation in zip(specs, labels["objects"], strict=False)])
    return SplitArrays(
        scene_ids=ids,
        rgb=np.stack(rgbs),
        depth=np.stack(depths),
        instance=np.stack(instances),
        focal_length_px=np.asarray(focals),
        far_m=np.asarray(fars),
        objects=objects,
        scenes=scenes,
    )


def normalise_text(text: str) -> str:
    """Lower-case, single spaces, no surrounding punctuation: the form every text encoder sees.

    >>> normalise_text("  The RED box. ")
    'the red box'
    """
    text = re.sub(r"\s+", " ", str(text).lower()).strip()
    return text.strip(" .,;:!?\"'")


def pointing_queries(split: SplitArrays, min_pixels: int = 12) -> list[PointingQuery]:
    """Every query of a split: unambiguous referring expressions and attribute phrases of visible objects.

    An attribute phrase ("box", "red box", "small red box") targets every visible object it matches,
    so detect-all learns to spread its heat over all of them.
    """
    queries: list[PointingQuery] = []
    for scene, objects in enumerate(split.objects):
        pixels = np.bincount(split.instance[scene].reshape(-1) + 1, minlength=len(objects) + 1)[1:]
        visible = {i for i in range(len(objects)) if pixels[i] >= min_pixels}
        phrases: dict[str, set[int]] = {}
        for index, spec in enumerate(objects):
            if index in visible and spec.get("expression_unambiguous", True) and spec.get("referring_expression"):
                text = normalise_text(spec["referring_expression"])
                queries.append(PointingQuery(scene, text, (index,), True))
            attributes = [spec["category"], f"{spec['colour']} {spec['category']}"]
            if spec.get("size_label"):
                attributes.append(f"{spec['size_label']} {spec['colour']} {spec['category']}")
            for phrase in attributes:
                phrases.setdefault(phrase, set()).add(index)
        for phrase, members in phrases.items():
            shown = tuple(sorted(members & visible))
            # A phrase with a hidden member would teach the model to ignore an object it cannot see.
            if shown and len(shown) == len(members):
                queries.append(PointingQuery(scene, phrase, shown, False))
    return queries


#: How a free-space query words its region (``{where}``: "to the left of the red box", "between A and B"), in the
#: words RoboSpatial vacant and RefSpatial placement use, and shorter.
FREE_SPACE_PHRASES = ("vacant space {where}", "the vacant space situated {where}", "free space {where}",
                      "a free area on the table {where}", "free area {where}", "empty table {where}")


def free_space_queries(split: SplitArrays, per_scene: int = 3, seed: int = 0, min_pixels: int = 25,
                       min_object_pixels: int = 12) -> list[PointingQuery]:
    """Up to ``per_scene`` queries a scene for free table space beside a table-level object or between two.

    A region is the band beside the anchor (or between the two) on the table top, less every footprint, seen
    in the render and kept 2 px from object pixels (:func:`spacetools.scenes.free_space.region_mask`, the mask
    RefSpatial placement scores); regions under ``min_pixels`` are skipped. Anchors are named by their
    unambiguous referring expressions; a pair is named only when neither phrase ends with the other.
    """
    from spacetools.scenes.free_space import (
        RELATIONS,
        between_band_world,
        free_space_world,
        region_mask,
        relation_band_world,
        visible_table_top,
    )
    from spacetools.scenes.language import RELATION_PHRASES
    from spacetools.scenes.scene import Scene

    if per_scene <= 0:
        return []
    if len(split.scenes) != len(split):
        raise ValueError("free-space queries need the scenes' geometry: load the split with load_split()")
    rng = np.random.default_rng(seed)
    queries: list[PointingQuery] = []
    for index, data in enumerate(split.scenes):
        scene = Scene.from_dict(data)
        instance = split.instance[index]
        objects = split.objects[index]
        pixels = np.bincount(instance.reshape(-1) + 1, minlength=len(objects) + 1)[1:]
        names = {i: normalise_text(spec["referring_expression"]) for i, spec in enumerate(objects)
                 if spec.get("support", -1) < 0 and pixels[i] >= min_object_pixels
                 and spec.get("expression_unambiguous", True) and spec.get("referring_expression")}
        options = [(relation, a, -1) for a in names for relation in RELATIONS]
        options += [("between", a, b) for a in names for b in names
                    if a < b and not (names[a].endswith(" " + names[b]) or names[b].endswith(" " + names[a]))]
        if not options:
            continue
        view = SimpleNamespace(instance_mask=instance, table_mask=visible_table_top(scene, instance))
        free = free_space_world(scene)
        found = 0
        for k in rng.permutation(len(options)):
            relation, a, b = options[k]
            if relation == "between":
                band, where = between_band_world(scene, a, b), f"between {names[a]} and {names[b]}"
            else:
                band, where = relation_band_world(scene, a, relation, reach=float(rng.choice((0.1, 0.15)))), \
                    f"{RELATION_PHRASES[relation]} {names[a]}"
            mask = region_mask(band.intersection(free), scene, view)
            if mask.shape != instance.shape or mask.sum() < min_pixels:
                continue
            text = normalise_text(FREE_SPACE_PHRASES[int(rng.integers(len(FREE_SPACE_PHRASES)))].format(where=where))
            queries.append(PointingQuery(index, text, (), False, region=mask, anchors=(a,) if b < 0 else (a, b)))
            found += 1
            if found >= per_scene:
                break
    return queries
