"""The nav2 bundle: the files a session hands to nav2, with one set of names everywhere.

``augmap merge``, the server's export (``GET /api/export``) and the demo report all write it
with :func:`write_nav2_bundle`:

=============================  =================================================================
``augmented.yaml`` / ``.pgm``  the augmented map (map_server, trinary): nav2's ``map_server``
``costmap.yaml`` / ``.png``    the costmap as nav2 publishes it (raw mode: cost -> 0..100, -1)
``keepout.yaml`` / ``.pgm``    the keep-out filter mask (trinary: 100 inside the zones)
``keepout_filter_info.yaml``   ``costmap_filter_info_server`` + ``filter_mask_server`` params
``merged.png``                 the augmented map, occupied cells coloured by their source
``provenance.png``             which source decided each cell
``costmap_view.png``           the costmap's values in colour
``stats.json``                 grid, policy, cells per source, per value, keep-out cells
=============================  =================================================================

With ``layers``, the input layers go beside them as ``<layer>.yaml`` / ``.pgm`` (``robot.yaml``,
``hmd.yaml``, ...). Every picture has a title and a legend.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from augmap.session.core import Session

#: the files every bundle holds
BUNDLE_FILES = (
    "augmented.yaml",
    "augmented.pgm",
    "costmap.yaml",
    "costmap.png",
    "keepout.yaml",
    "keepout.pgm",
    "keepout_filter_info.yaml",
    "merged.png",
    "provenance.png",
    "costmap_view.png",
    "stats.json",
)


def bundle_stats(session: Session) -> dict[str, Any]:
    """What the bundle's ``stats.json`` reports about the session's maps."""
    from augmap.merge.policy import Source

    spec = session.spec
    aug = session.layer("augmented")
    prov = session.provenance()
    cost = session.costmap()
    keep = session.keepout_mask()
    counts = np.bincount(prov.ravel(), minlength=len(Source))
    return {
        "policy": session.settings()["policy"],
        "width": spec.width,
        "height": spec.height,
        "resolution": spec.resolution,
        "provenance": {s.name.lower(): int(counts[s]) for s in Source},
        "augmented": {
            "free": int((aug == 0).sum()),
            "occupied": int((aug == 100).sum()),
            "unknown": int((aug == -1).sum()),
        },
        "costmap": {
            "lethal": int((cost == 254).sum()),
            "inscribed": int((cost == 253).sum()),
            "graded": int(((cost >= 1) & (cost <= 252)).sum()),
            "unknown": int((cost == 255).sum()),
        },
        "keepout_cells": int((keep == 100).sum()),
    }


def write_nav2_bundle(
    session: Session,
    out: str | Path,
    layers: Sequence[str] = (),
    stats: Mapping[str, Any] | None = None,
) -> dict[str, Path]:
    """Write the bundle (the table above) for the session's current maps into ``out``.

    Args:
        session: the session.
        out: the folder (created).
        layers: input layers to write beside it (``robot``, ``hmd``, ``edits``, ``objects``).
        stats: more entries for ``stats.json`` (e.g. the command's inputs), written first.

    Returns:
        file name -> path of every file written.
    """
    from augmap.grid.mapio import write_map
    from augmap.grid.render import KEEPOUT_RGB, MapPicture
    from augmap.merge.costmap import costmap_to_occupancy_grid, write_keepout_mask
    from augmap.merge.policy import merged_legend, merged_rgb, provenance_rgb, source_legend

    d = Path(out)
    d.mkdir(parents=True, exist_ok=True)
    spec = session.spec
    aug = session.layer("augmented")
    prov = session.provenance()
    cost = session.costmap()
    keep = session.keepout_mask()
    files: dict[str, Path] = {}
    files["augmented.yaml"] = write_map(d / "augmented.yaml", aug, spec, mode="trinary")
    files["costmap.yaml"] = write_map(
        d / "costmap.yaml", costmap_to_occupancy_grid(cost), spec, mode="raw", image_format="png"
    )
    files["keepout.yaml"], files["keepout_filter_info.yaml"] = write_keepout_mask(
        d / "keepout.yaml", keep == 100, spec
    )
    pic = MapPicture(spec, merged_rgb(aug, prov), legend=merged_legend())
    pic.tint(keep == 100, KEEPOUT_RGB, 0.45, label="keep-out zone")
    pic.title("augmented map, occupied cells coloured by the source that decided them")
    files["merged.png"] = pic.save(d / "merged.png")
    pic = MapPicture(spec, provenance_rgb(prov), legend=source_legend())
    pic.title("provenance: the source that decided each cell")
    files["provenance.png"] = pic.save(d / "provenance.png")
    pic = MapPicture.of_costmap(spec, cost)
    pic.title("nav2 costmap (inflated; keep-out lethal)")
    files["costmap_view.png"] = pic.save(d / "costmap_view.png")
    for name in layers:
        files[f"{name}.yaml"] = write_map(d / f"{name}.yaml", session.layer(name), spec)
    doc = {**(stats or {}), **bundle_stats(session)}
    (d / "stats.json").write_text(json.dumps(doc, indent=2) + "\n")
    files["stats.json"] = d / "stats.json"
    for f in list(files.values()):
        img = f.with_suffix(".pgm") if f.suffix == ".yaml" else None
        if img is not None and img.exists():
            files[img.name] = img
    files["costmap.png"] = d / "costmap.png"
    return files
