"""Why a cell is what it is: the decision chain of one cell, from the layers to the costmap.

:func:`explain_cell` answers ``GET /api/cell`` and names the keep-out zone a refused plan ran
into. It reads the session (so it runs on the session thread) and replays the rules of the
layers it reports: human edits in log order (:class:`augmap.edits.log.EditRaster`: occupancy
actions set the decision, ``keepout`` marks the zone, ``clear`` forgets both), object footprints,
the merge's provenance (:class:`augmap.merge.policy.Source`) and the costmap's values. Only the
one cell is rasterised for each edit or footprint whose box holds it, so a query costs O(edits),
never O(cells).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from augmap.edits.log import EditRecord
from augmap.edits.ops import Action, EditBoundsError, fill_polygon
from augmap.grid.spec import GridSpec, Window
from augmap.merge.objects import ObjectFootprint
from augmap.merge.policy import SOURCE_NAMES, Source
from augmap.session import Session

#: nav2 cost values with a name
COST_NAMES = {0: "free", 253: "inscribed", 254: "lethal", 255: "unknown"}
_DECISION = {Action.OCCUPY: "occupied", Action.FREE: "free", Action.UNKNOWN: "unknown"}


def occupancy_word(v: int) -> str:
    """A ROS int8 cell value in words (map_server's thresholds: 65 occupied, 25 free)."""
    if v < 0:
        return "unknown"
    if v >= 65:
        return "occupied"
    if v <= 25:
        return "free"
    return "uncertain"


def cost_word(c: int) -> str:
    """A nav2 cost in words: free, graded, inscribed, lethal or unknown."""
    return COST_NAMES.get(c, "graded")


@dataclass(frozen=True)
class CellEdits:
    """The active edits covering one cell, and which of them decide it."""

    covering: list[EditRecord]
    decision: EditRecord | None  # the occupancy edit in force (none after a later clear)
    keepout: EditRecord | None  # the keep-out edit in force
    cleared: EditRecord | None  # a clear after which the sensors decide again


def _edit_json(rec: EditRecord) -> dict[str, Any]:
    return {
        "id": rec.id,
        "op": rec.edit.op,
        "action": rec.edit.action.value,
        "author": rec.author,
        "time": rec.time,
    }


def _covers(rec: EditRecord, spec: GridSpec, cell: Window) -> bool:
    w = spec.window(rec.edit.bbox())
    if not (w.ix0 <= cell.ix0 < w.ix1 and w.iy0 <= cell.iy0 < w.iy1):
        return False
    try:
        win, mask = rec.edit.rasterize(spec, cell)
    except EditBoundsError:
        return False
    return bool(not win.empty and mask.any())


def cell_edits(session: Session, ix: int, iy: int) -> CellEdits:
    """Replay the active edits over cell (ix, iy) (as painted: placed geometry included)."""
    spec = session.spec
    cell = Window(ix, iy, ix + 1, iy + 1)
    placed = session.placed_edits()
    covering: list[EditRecord] = []
    decision = keepout = cleared = None
    for rec in session.edit_records():
        if not rec.active:
            continue
        if rec.id in placed:
            rec = EditRecord(rec.id, rec.author, rec.time, placed[rec.id], rec.active)
        if not _covers(rec, spec, cell):
            continue
        covering.append(rec)
        a = rec.edit.action
        if a == Action.KEEPOUT:
            keepout = rec
        elif a == Action.CLEAR:
            decision = keepout = None
            cleared = rec
        else:
            decision = rec
    return CellEdits(covering, decision, keepout, cleared)


def cell_objects(session: Session, ix: int, iy: int) -> list[ObjectFootprint]:
    """The object footprints (not ``ignore``) whose cells include (ix, iy)."""
    spec = session.spec
    out = []
    for o in session.objects():
        if o.action == "ignore":
            continue
        win = spec.window(o.bbox())
        if not (win.ix0 <= ix < win.ix1 and win.iy0 <= iy < win.iy1):
            continue
        g = spec.world_to_grid(np.asarray(o.polygon)) - np.array([ix, iy])
        if fill_polygon(g, 1, 1)[0, 0]:
            out.append(o)
    return out


def _when(t: float) -> str:
    return time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(t))


def _edit_phrase(rec: EditRecord) -> str:
    return (
        f"edit #{rec.id} ({rec.edit.op} {rec.edit.action.value}, by {rec.author} at "
        f"{_when(rec.time)})"
    )


def _nearest_lethal(session: Session, ix: int, iy: int, reach: int) -> tuple[int, int] | None:
    """The nearest lethal cell (254) within ``reach`` cells of (ix, iy), if any."""
    spec = session.spec
    x0, y0 = max(0, ix - reach), max(0, iy - reach)
    w = Window(x0, y0, min(spec.width, ix + reach + 1), min(spec.height, iy + reach + 1))
    ys, xs = np.nonzero(session.costmap(w) == 254)
    if not len(xs):
        return None
    d = (xs + x0 - ix) ** 2 + (ys + y0 - iy) ** 2
    k = int(np.argmin(d))
    return int(xs[k] + x0), int(ys[k] + y0)


def explain_cell(session: Session, x: float, y: float) -> dict[str, Any]:
    """The decision chain of the cell under map-frame point (x, y) m (session thread).

    Returns a JSON object: ``cell`` [ix, iy], ``centre`` [x, y] m, ``inside``; for a cell of the
    map also the ``layers`` (robot, hmd, objects, dynamic, edits, augmented: int8; keepout:
    bool; costmap: uint8), ``source`` (which layer decided the augmented cell: id and name),
    ``edit`` (the human edit in force: id, op, action, author, time; or null), ``keepout_edit``,
    ``edits`` (every active edit covering the cell, oldest first), ``objects``, ``chain`` (the
    decision steps as sentences) and ``why`` (one sentence).
    """
    spec = session.spec
    ix, iy = (int(v) for v in spec.world_to_cell(np.array([[x, y]], dtype=np.float64))[0])
    inside = bool(0 <= ix < spec.width and 0 <= iy < spec.height)
    out: dict[str, Any] = {"x": x, "y": y, "cell": [ix, iy], "inside": inside}
    if not inside:
        out["why"] = (
            f"({x:.2f}, {y:.2f}) m is outside the map (cell ({ix}, {iy}) of "
            f"{spec.width} x {spec.height})"
        )
        return out
    cx, cy = (float(v) for v in spec.cell_to_world(np.array([[ix, iy]]))[0])
    out["centre"] = [round(cx, 6), round(cy, 6)]
    cell = Window(ix, iy, ix + 1, iy + 1)
    vals = {n: int(session.layer(n, cell)[0, 0]) for n in ("robot", "hmd", "objects", "dynamic")}
    vals["edits"] = int(session.layer("edits", cell)[0, 0])
    aug = int(session.layer("augmented", cell)[0, 0])
    keep = bool(session.layer("keepout", cell)[0, 0])
    cost = int(session.costmap(cell)[0, 0])
    src = Source(int(session.provenance(cell)[0, 0]))
    out["layers"] = {**vals, "augmented": aug, "keepout": keep, "costmap": cost}
    out["source"] = {"id": int(src), "name": SOURCE_NAMES[src]}
    ed = cell_edits(session, ix, iy)
    objs = cell_objects(session, ix, iy)
    out["edit"] = _edit_json(ed.decision) if ed.decision else None
    out["keepout_edit"] = _edit_json(ed.keepout) if ed.keepout else None
    out["edits"] = [_edit_json(r) for r in ed.covering]
    out["objects"] = [{"id": o.id, "class": o.class_name, "action": str(o.action)} for o in objs]
    chain: list[str] = []
    # 1. the human decision
    if ed.decision is not None:
        chain.append(
            f"human: {_edit_phrase(ed.decision)} decides {_DECISION[ed.decision.edit.action]}"
        )
    elif ed.cleared is not None:
        chain.append(f"human: {_edit_phrase(ed.cleared)} cleared earlier edits: sensors decide")
    else:
        chain.append("human: no edit decides this cell")
    # 2. the sensor layers
    names = {"robot": "robot (SLAM)", "hmd": "headset", "objects": "objects", "dynamic": "moving"}
    chain.append(
        "sensors: " + ", ".join(f"{names[n]} {vals[n]} ({occupancy_word(vals[n])})" for n in names)
    )
    for o in objs:
        chain.append(f"object {o.id} ({o.class_name}, {o.action}) covers it")
    # 3. the merge
    chain.append(
        f"merge ({session.settings().get('policy', 'default')}): {aug} "
        f"({occupancy_word(aug)}), decided by {SOURCE_NAMES[src]}"
    )
    # 4. the costmap
    settings = session.settings()
    if keep:
        zone = (
            _edit_phrase(ed.keepout)
            if ed.keepout
            else next(
                (f"object {o.id} ({o.class_name})" for o in objs if o.action == "keepout"),
                "a keep-out zone",
            )
        )
        chain.append(f"keep-out: inside {zone}: the robot must not enter")
    word = cost_word(cost)
    if cost == 254 and keep:
        ctext = "lethal: keep-out zone"
    elif cost == 254:
        ctext = "lethal: an obstacle" + (" (a moving one)" if vals["dynamic"] >= 65 else "")
    elif word in ("inscribed", "graded"):
        rr = float(settings.get("robot_radius", 0.0))
        reach_m = max(rr, float(settings.get("inflation_radius", 0.0)))
        near = _nearest_lethal(session, ix, iy, int(math.ceil(reach_m / spec.resolution)) + 1)
        dist = (
            f"{math.hypot(near[0] - ix, near[1] - iy) * spec.resolution:.2f} m from the obstacle "
            f"cell ({near[0]}, {near[1]})"
            if near
            else "near an obstacle"
        )
        ctext = (
            f"inscribed: within the robot radius ({rr:g} m), {dist}"
            if word == "inscribed"
            else f"graded (inflation): {dist}"
        )
    else:
        ctext = word
    chain.append(f"costmap: {cost} {ctext}")
    out["chain"] = chain
    decided = (
        _edit_phrase(ed.decision)
        if src == Source.HUMAN and ed.decision is not None
        else SOURCE_NAMES[src]
    )
    out["why"] = f"{occupancy_word(aug)} by {decided}; costmap {cost} ({ctext})"
    return out


def blocked_reason(session: Session, name: str, x: float, y: float) -> str | None:
    """Why a plan's ``name`` (start or goal) at (x, y) m cannot be used, in one sentence, when a
    keep-out zone is the reason (None otherwise: the planner's own words serve)."""
    e = explain_cell(session, x, y)
    if not e["inside"] or not e["layers"]["keepout"]:
        return None
    k = e["keepout_edit"]
    if k is not None:
        zone = f"keep-out zone edit #{k['id']} ({k['op']}, by {k['author']})"
    else:
        obj = next((o for o in e["objects"] if o["action"] == "keepout"), None)
        zone = f"keep-out object {obj['id']} ({obj['class']})" if obj else "a keep-out zone"
    return f"the {name} ({x:.2f}, {y:.2f}) m is inside {zone}: the robot must not enter it"
