"""Free table space: world polygons on the table plane, turned into image regions that are verified
against the render (visible table pixels, at least two pixels away from any object pixel).

World-side reasoning (footprints, directional bands in the camera's left/right/front/behind) keeps the
semantics metric; the image-side check makes every returned polygon exactly free in the picture.
"""

from __future__ import annotations

import cv2
import numpy as np
from shapely.geometry import MultiPolygon, Polygon
from shapely.geometry import box as shapely_box
from shapely.ops import unary_union

from .geometry import box_corners, project_points, transform_points
from .scene import Observation, Scene

RELATIONS = ("left", "right", "front", "behind")
TABLE_MARGIN = 0.01
FOOTPRINT_MARGIN = 0.01
OBJECT_CLEARANCE_PX = 2


def footprint(scene: Scene, index: int) -> Polygon:
    """The object's 3D box projected onto the table plane (a rotated rectangle, metres)."""
    spec = scene.objects[index]
    return Polygon(box_corners(spec.half_extents, spec.box_pose())[:, :2]).convex_hull


def free_space_world(scene: Scene) -> Polygon | MultiPolygon:
    """The table top minus every table-level object footprint (buffered by a 1 cm margin)."""
    hx, hy, _ = scene.table_half_extents
    table = shapely_box(-hx + TABLE_MARGIN, -hy + TABLE_MARGIN, hx - TABLE_MARGIN, hy - TABLE_MARGIN)
    footprints = [footprint(scene, i).buffer(FOOTPRINT_MARGIN) for i, o in enumerate(scene.objects)
                  if o.support < 0]
    return table.difference(unary_union(footprints)) if footprints else table


def camera_ground_axes(scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    """Unit vectors on the table plane: the camera's right, and away from the camera (forward)."""
    camera_to_world = scene.camera.camera_to_world
    right = camera_to_world[:3, 0].copy()
    forward = camera_to_world[:3, 2].copy()
    right[2] = forward[2] = 0.0
    return right / np.linalg.norm(right), forward / np.linalg.norm(forward)


def relation_band_world(scene: Scene, anchor: int, relation: str, reach: float = 0.15) -> Polygon:
    """Table-plane band beside object ``anchor`` in ``relation`` (camera's left/right/front/behind)."""
    if relation not in RELATIONS:
        raise ValueError(f"relation {relation!r}: expected one of {RELATIONS}")
    right, forward = camera_ground_axes(scene)
    points = np.asarray(footprint(scene, anchor).exterior.coords)[:, :2]
    r, f = points @ right[:2], points @ forward[:2]
    gap, slack = 0.01, 0.03
    if relation == "left":
        r_range, f_range = (r.min() - reach, r.min() - gap), (f.min() - slack, f.max() + slack)
    elif relation == "right":
        r_range, f_range = (r.max() + gap, r.max() + reach), (f.min() - slack, f.max() + slack)
    elif relation == "front":
        r_range, f_range = (r.min() - slack, r.max() + slack), (f.min() - reach, f.min() - gap)
    else:
        r_range, f_range = (r.min() - slack, r.max() + slack), (f.max() + gap, f.max() + reach)
    corners = [(a, b) for a, b in ((r_range[0], f_range[0]), (r_range[1], f_range[0]),
                                   (r_range[1], f_range[1]), (r_range[0], f_range[1]))]
    return Polygon([tuple(a * right[:2] + b * forward[:2]) for a, b in corners])


def between_band_world(scene: Scene, first: int, second: int) -> Polygon:
    """The table area between two objects' footprints (their convex hull minus the footprints)."""
    a, b = footprint(scene, first), footprint(scene, second)
    return unary_union([a, b]).convex_hull.difference(a.buffer(FOOTPRINT_MARGIN)).difference(
        b.buffer(FOOTPRINT_MARGIN))


def _rasterise(geometry, scene: Scene) -> np.ndarray:
    """Boolean image mask of a table-plane (z = 0) geometry seen by the scene camera."""
    camera = scene.camera
    mask = np.zeros((camera.height, camera.width), dtype=np.uint8)
    polygons = getattr(geometry, "geoms", [geometry])
    for polygon in polygons:
        if polygon.is_empty or polygon.area <= 0:
            continue
        rings = [np.asarray(polygon.exterior.coords)] + [np.asarray(r.coords) for r in polygon.interiors]
        pixel_rings = []
        for ring in rings:
            points = np.column_stack([ring[:, 0], ring[:, 1], np.zeros(len(ring))])
            camera_points = transform_points(camera.world_to_camera, points)
            if (camera_points[:, 2] <= camera.near).any():
                continue
            pixels = project_points(camera_points, camera.intrinsics) - 0.5  # to pixel-centre coordinates
            pixel_rings.append(np.round(pixels * 16).astype(np.int32))
        if pixel_rings:
            cv2.fillPoly(mask, [pixel_rings[0]], 1, lineType=cv2.LINE_8, shift=4)
            for hole in pixel_rings[1:]:
                cv2.fillPoly(mask, [hole], 0, lineType=cv2.LINE_8, shift=4)
    return mask.astype(bool)


def visible_table_top(scene: Scene, instance_mask: np.ndarray) -> np.ndarray:
    """Pixels of the table's top face that no object covers (a render's table mask less the table's edges), for
    a saved render whose table mask was not kept."""
    hx, hy, _ = scene.table_half_extents
    return _rasterise(shapely_box(-hx, -hy, hx, hy), scene) & (instance_mask < 0)


def region_mask(geometry, scene: Scene, observation: Observation) -> np.ndarray:
    """Pixels of a table-plane region that show table and lie >= 2 px from every object pixel."""
    objects = (observation.instance_mask >= 0).astype(np.uint8)
    kernel = np.ones((2 * OBJECT_CLEARANCE_PX + 1, 2 * OBJECT_CLEARANCE_PX + 1), np.uint8)
    near_objects = cv2.dilate(objects, kernel).astype(bool)
    return _rasterise(geometry, scene) & observation.table_mask & ~near_objects


def mask_to_polygons(mask: np.ndarray, min_pixels: int = 12) -> list[list[tuple[float, float]]]:
    """Hole-free connected components of ``mask`` as normalised polygons, largest first.

    Vertices are pixel centres of boundary pixels, so every pixel centre inside a polygon is a mask
    pixel. A component with holes is cut by one-pixel columns through its holes until none is left
    (a polygon answer cannot express holes); components that keep holes are dropped.
    """
    height, width = mask.shape
    mask = mask.astype(np.uint8).copy()
    for _ in range(16):  # cut every holed component with a one-pixel column through each hole
        contours, hierarchy = cv2.findContours(mask, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_SIMPLE)
        if hierarchy is None:
            return []
        holes = [c for c, h in zip(contours, hierarchy[0]) if h[3] != -1]
        if not holes:
            break
        for hole in holes:
            column = int(np.round(hole[:, 0, 0].mean()))
            mask[:, column] = 0
    mask = mask.astype(bool)
    found = []
    for i, contour in enumerate(contours):
        parent, first_child = hierarchy[0][i][3], hierarchy[0][i][2]
        if parent != -1 or first_child != -1 or len(contour) < 3:
            continue
        component = np.zeros_like(mask, dtype=np.uint8)
        cv2.drawContours(component, contours, i, 1, thickness=-1)
        pixels = int((component.astype(bool) & mask).sum())
        if pixels < min_pixels:
            continue
        points = contour[:, 0, :].astype(np.float64) + 0.5
        polygon = [(float(x / width), float(y / height)) for x, y in points]
        found.append((pixels, polygon))
    found.sort(key=lambda item: -item[0])
    return [polygon for _, polygon in found]


def polygon_interior_point(polygon: list[tuple[float, float]]) -> tuple[float, float]:
    """A point well inside a polygon (shapely's pole of inaccessibility)."""
    from shapely.ops import polylabel

    shape = Polygon(polygon)
    if not shape.is_valid:
        shape = shape.buffer(0)
        if isinstance(shape, MultiPolygon):
            shape = max(shape.geoms, key=lambda g: g.area)
    point = polylabel(shape, tolerance=1e-4) if isinstance(shape, Polygon) else shape.representative_point()
    return float(point.x), float(point.y)
