"""Export of fused objects: GeoJSON next to the map YAML, and a semantic map picture.

The GeoJSON is a FeatureCollection in the map frame (metres, not WGS84: ``crs`` names the
frame), one Polygon feature per object with properties ``id, class, colour`` (the class
palette's, distinct within the file), ``action, confidence, area_m2, centroid, views,
first_seen, last_seen, times_seen, class_probabilities``; the collection carries the grid's ``spec``
so a reader can place it on the map YAML it sits beside. :func:`read_geojson` reads it back
(also hand-written files), checking each field.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from augmap.errors import InputError
from augmap.grid.render import OCCUPANCY_LEGEND, MapPicture, layer_rgb
from augmap.grid.spec import GridSpec
from augmap.merge.objects import ObjectAction, ObjectFootprint, action_for
from augmap.semantic.objects import SemanticObject
from augmap.semantic.palette import class_colour, class_colours

__all__ = [
    "FORMAT",
    "ObjectRecord",
    "class_colour",
    "class_colours",
    "footprints_to_geojson",
    "geojson_records",
    "objects_to_geojson",
    "read_geojson",
    "read_objects",
    "save_semantic_png",
    "semantic_picture",
    "write_geojson",
]

FORMAT = "augmap.objects/1"


def _hex_colours(names: Iterable[str]) -> dict[str, str]:
    """Class -> "#rrggbb" from the class palette, distinct among ``names``."""
    return {k: "#{:02x}{:02x}{:02x}".format(*c) for k, c in class_colours(names).items()}


def _ring(coords: Any) -> list[list[float]]:
    return [[round(float(x), 6), round(float(y), 6)] for x, y in coords]


def objects_to_geojson(
    objects: Sequence[SemanticObject], spec: GridSpec | None = None, **properties: Any
) -> dict[str, Any]:
    """A GeoJSON FeatureCollection of object footprints (map-frame metres)."""
    cols = _hex_colours(o.class_name for o in objects)
    feats = []
    for o in objects:
        poly = o.polygon
        rings = [_ring(poly.exterior.coords)] + [_ring(i.coords) for i in poly.interiors]
        feats.append(
            {
                "type": "Feature",
                "id": o.id,
                "geometry": {"type": "Polygon", "coordinates": rings},
                "properties": {
                    "id": o.id,
                    "class": o.class_name,
                    "colour": cols[o.class_name],
                    "action": o.action.value,
                    "confidence": round(o.confidence, 4),
                    "area_m2": round(o.area, 6),
                    "centroid": [round(o.centroid[0], 6), round(o.centroid[1], 6)],
                    "views": o.views,
                    "first_seen": round(float(o.first_seen), 3),
                    "last_seen": round(float(o.last_seen), 3),
                    "cells": o.cells,
                    "times_seen": o.views,
                    "class_probabilities": {
                        k: round(float(v), 4) for k, v in o.class_probabilities.items()
                    },
                },
            }
        )
    doc: dict[str, Any] = {
        "type": "FeatureCollection",
        "format": FORMAT,
        "crs": {"type": "name", "properties": {"name": spec.frame_id if spec else "map"}},
        "features": feats,
    }
    if spec is not None:
        doc["spec"] = spec.to_dict()
    doc.update(properties)
    return doc


def write_geojson(
    path: str | Path,
    objects: Sequence[SemanticObject],
    spec: GridSpec | None = None,
    **properties: Any,
) -> Path:
    """Write :func:`objects_to_geojson` to ``path`` (e.g. ``map.objects.geojson``)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(
        json.dumps(objects_to_geojson(objects, spec, **properties), indent=1) + "\n",
        encoding="utf-8",
    )
    return p


@dataclass(frozen=True)
class ObjectRecord:
    """An object read from GeoJSON: what the merge and the metrics need."""

    id: int | str
    class_name: str
    polygon: Any
    action: ObjectAction
    confidence: float = 1.0
    properties: dict[str, Any] | None = None

    def footprint_points(self) -> list[tuple[float, float]]:
        """The exterior ring (x, y) in metres, without the repeated closing point."""
        return [(float(x), float(y)) for x, y in list(self.polygon.exterior.coords)[:-1]]

    def footprint(self) -> ObjectFootprint | None:
        """The object as a merge input (None for "dynamic" objects)."""
        if self.action == ObjectAction.DYNAMIC:
            return None
        return ObjectFootprint(
            str(self.id), self.class_name, tuple(self.footprint_points()), self.action
        )


def _load_json(path: str | Path, what: str) -> Any:
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: {what} file does not exist")
    try:
        raw = p.read_bytes()
    except OSError as e:
        raise InputError(f"{p}: cannot read {what} file ({e.strerror})") from e
    from augmap.streams import decode_text

    text = decode_text(
        p, raw, f"an {what} file (JSON)" if what[0] in "aeiou" else f"a {what} file (JSON)"
    )
    from augmap.jsonio import loads_bounded

    # bounded: size, nesting depth (a deep document would exhaust the recursion), long integers
    return loads_bounded(text, str(p), allow_overflow=True, allow_constants=True)


def read_geojson(path: str | Path) -> list[ObjectRecord]:
    """Read object footprints from a GeoJSON FeatureCollection (Polygon features).

    Each feature needs a Polygon geometry with at least 3 distinct points and a ``class``
    property; ``id`` (feature or property), ``action`` (default from the class table) and
    ``confidence`` are optional. Errors name the file, the feature index and the field.
    """
    p = Path(path)
    return geojson_records(_load_json(p, "objects"), str(p))


def geojson_records(doc: Any, where_file: str = "objects") -> list[ObjectRecord]:
    """The objects of a parsed GeoJSON FeatureCollection (see :func:`read_geojson`)."""
    from shapely.geometry import Polygon

    p = where_file
    if not isinstance(doc, dict) or doc.get("type") != "FeatureCollection":
        raise InputError(
            f"{p}: field type must be 'FeatureCollection', got "
            f"{doc.get('type') if isinstance(doc, dict) else type(doc).__name__!r}"
        )
    feats = doc.get("features")
    if not isinstance(feats, list):
        raise InputError(f"{p}: field features must be a list")
    out = []
    for i, f in enumerate(feats):
        where = f"{p}: features[{i}]"
        if not isinstance(f, dict):
            raise InputError(f"{where}: must be an object")
        geom = f.get("geometry")
        if not isinstance(geom, dict) or geom.get("type") != "Polygon":
            raise InputError(
                f"{where}.geometry.type must be 'Polygon', got "
                f"{geom.get('type') if isinstance(geom, dict) else geom!r}"
            )
        coords = geom.get("coordinates")
        try:
            rings = [[(float(x), float(y)) for x, y, *_ in ring] for ring in coords]  # type: ignore[union-attr]
        except (TypeError, ValueError) as e:
            raise InputError(
                f"{where}.geometry.coordinates: not a list of [x, y] rings ({e})"
            ) from e
        if not rings or len({pt for pt in rings[0]}) < 3:
            raise InputError(
                f"{where}.geometry.coordinates: the outer ring needs >= 3 distinct points"
            )
        poly = Polygon(rings[0], rings[1:])
        if not np.isfinite(np.asarray(rings[0])).all():
            raise InputError(f"{where}.geometry.coordinates: non-finite coordinate")
        props = f.get("properties") or {}
        if not isinstance(props, dict):
            raise InputError(f"{where}.properties must be an object")
        cls = props.get("class", props.get("class_name"))
        if not isinstance(cls, str) or not cls:
            raise InputError(f"{where}.properties.class must be a non-empty string, got {cls!r}")
        raw_id: Any = props.get("id", f.get("id", i + 1))
        rid: int | str
        if isinstance(raw_id, bool) or not isinstance(raw_id, int | str) or raw_id == "":
            raise InputError(
                f"{where}.properties.id must be an integer or a non-empty string, got {raw_id!r}"
            )
        try:
            rid = int(raw_id)
        except ValueError:
            rid = str(raw_id)
        action = (
            ObjectAction.parse(props["action"], f"{where}.properties.action")
            if "action" in props
            else action_for(cls)
        )
        conf = props.get("confidence", 1.0)
        try:
            conf = float(conf)
        except (TypeError, ValueError) as e:
            raise InputError(f"{where}.properties.confidence must be a number, got {conf!r}") from e
        out.append(ObjectRecord(rid, cls, poly, action, conf, props))
    return out


def read_objects(path: str | Path) -> list[ObjectFootprint]:
    """Object footprints for the merge from either file format augmap writes or reads:

    - a GeoJSON FeatureCollection (``objects.geojson`` from ``augmap semantic project`` and
      ``augmap demo``; see :func:`read_geojson`), or
    - ``{"objects": [{"id", "class_name", "polygon": [[x, y], ...], "action"}, ...]}``.

    "dynamic" objects (people) are not footprints and are left out. Errors name the file and
    the entry.
    """
    p = Path(path)
    doc = _load_json(p, "objects")
    if isinstance(doc, dict) and doc.get("type") == "FeatureCollection":
        return [fp for r in geojson_records(doc, str(p)) if (fp := r.footprint()) is not None]
    items = doc.get("objects") if isinstance(doc, dict) else None
    if not isinstance(items, list):
        raise InputError(
            f'{p}: expected a GeoJSON FeatureCollection or {{"objects": [...]}}, got '
            f"{type(doc).__name__}"
            + (f" with keys {', '.join(sorted(map(str, doc)))}" if isinstance(doc, dict) else "")
        )
    out: list[ObjectFootprint] = []
    for i, o in enumerate(items):
        if not isinstance(o, dict):
            raise InputError(f"{p}: objects[{i}]: expected an object, got {type(o).__name__}")
        for key in ("id", "class_name", "polygon"):
            if key not in o:
                raise InputError(f"{p}: objects[{i}]: missing field '{key}'")
        if ObjectAction.parse(o.get("action", "occupy"), f"{p}: objects[{i}].action") == (
            ObjectAction.DYNAMIC
        ):
            continue
        try:
            out.append(ObjectFootprint.from_json(o))
        except InputError as e:
            raise InputError(f"{p}: objects[{i}]: {e}") from None
    return out


def footprints_to_geojson(
    footprints: Sequence[ObjectFootprint], spec: GridSpec | None = None, **properties: Any
) -> dict[str, Any]:
    """Merge inputs (e.g. ``Session.objects()``) as a GeoJSON FeatureCollection in the same
    layout as :func:`objects_to_geojson` (closed rings; ``id, class, action, centroid``)."""
    from shapely.geometry import Polygon

    cols = _hex_colours(o.class_name for o in footprints)
    feats = []
    for o in footprints:
        poly = Polygon(o.polygon)
        c = poly.centroid if poly.is_valid and poly.area > 0 else poly.envelope.centroid
        feats.append(
            {
                "type": "Feature",
                "id": o.id,
                "geometry": {"type": "Polygon", "coordinates": [_ring(poly.exterior.coords)]},
                "properties": {
                    "id": o.id,
                    "class": o.class_name,
                    "colour": cols[o.class_name],
                    "action": o.action.value,
                    "centroid": [round(float(c.x), 6), round(float(c.y), 6)],
                },
            }
        )
    doc: dict[str, Any] = {
        "type": "FeatureCollection",
        "format": FORMAT,
        "crs": {"type": "name", "properties": {"name": spec.frame_id if spec else "map"}},
        "features": feats,
    }
    if spec is not None:
        doc["spec"] = spec.to_dict()
    doc.update(properties)
    return doc


def semantic_picture(
    spec: GridSpec,
    objects: Sequence[SemanticObject],
    base: npt.ArrayLike | None = None,
    labels: npt.ArrayLike | None = None,
    class_names: Sequence[str] = (),
    title: str | None = None,
    scale: int | None = None,
) -> MapPicture:
    """A map picture: the base layer (int8), fused class cells tinted, footprints outlined with
    ``class #id`` labels and a legend."""
    data = np.full(spec.shape, -1, dtype=np.int8) if base is None else np.asarray(base)
    pic = MapPicture(spec, layer_rgb(data), scale, legend=OCCUPANCY_LEGEND)
    names = sorted({o.class_name for o in objects} | set(class_names))
    cols = class_colours(names)
    if labels is not None:
        lab = np.asarray(labels)
        for k, name in enumerate(class_names):
            m = lab == k
            if m.any():
                pic.tint(m, cols[name], alpha=0.45)
    for o in objects:
        col = cols[o.class_name]
        pic.polygon(np.asarray(o.polygon.exterior.coords), outline=col, width=2)
        pic.text(o.centroid, f"{o.class_name} #{o.id}", colour=col)
    for name in names:
        pic.add_legend(name, cols[name])
    if title:
        pic.title(title)
    return pic


def save_semantic_png(
    path: str | Path,
    spec: GridSpec,
    objects: Sequence[SemanticObject],
    base: npt.ArrayLike | None = None,
    labels: npt.ArrayLike | None = None,
    class_names: Sequence[str] = (),
    title: str | None = None,
) -> Path:
    """Write :func:`semantic_picture` as PNG."""
    return semantic_picture(spec, objects, base, labels, class_names, title).save(path)
