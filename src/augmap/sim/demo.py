"""``augmap demo``: the whole collaborative loop in a simulated world, measured against truth.

1. **Mapping** (:mod:`augmap.sim.mapping`): the robot explores with augmap's SLAM, the headset
   wearer's spatial mesh feeds the virtual 3D LiDAR, the wearer edits (outlines the glass and a
   table, draws a keep-out zone), the camera's detections are fused into objects; everything
   goes into one :class:`augmap.session.Session`.
2. **Merge**: the session's augmented map and costmap; the map variants of the ablation
   (robot only, + HMD, + edits, + objects) are scored against the ground truth.
3. **Patrol** (:mod:`augmap.sim.patrol`): trials (legs of the patrol loop) planned with A* on
   the costmap while pedestrians cross, with tracking, prediction, replanning and fuzzy
   avoidance; the patrol reports people and changed objects (``events.jsonl``).
4. **Outputs** in ``DIR``: ``metrics.json`` (fixed keys, see :data:`METRIC_KEYS`), ``report.html``,
   the maps as nav2 YAML + PGM, PNG pictures, ``objects.geojson``, ``events.jsonl`` and the
   session database ``session.sqlite`` (``augmap serve --db`` opens it).
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from augmap.errors import AugmapError, InputError
from augmap.eval.metrics import change_scores
from augmap.grid.resample import rehome_layer
from augmap.grid.spec import GridSpec
from augmap.sim.mapping import (
    MappingConfig,
    MappingResult,
    free_iou,
    make_session,
    merged,
    object_classes,
    objects_layer,
    run_mapping,
)
from augmap.sim.patrol import PatrolConfig, PatrolResult, run_patrol
from augmap.sim.report import write_outputs
from augmap.sim.world import World

#: The keys of metrics.json (fixed so they can be tracked over time).
METRIC_KEYS: dict[str, tuple[str, ...]] = {
    "map_iou": ("robot_only", "robot_hmd", "robot_hmd_edits", "all"),
    "object_iou": (),
    "semantic_completeness": ("single_view", "multi_view"),
    "object_position_error_m": ("pinhole", "angle"),
    "slam_ate_m": (),
    "navigation": (
        "trials",
        "reached_goal",
        "collisions",
        "collisions_by_kind",
        "pedestrian_encounters",
        "avoided",
        "replans",
        "replan_time_s",
        "gave_way",
    ),
    "timing": ("loop_hz", "loop_ms_p95", "realtime_factor"),
    "mapping_time_s": ("robot_only", "collaborative"),
    "events": (
        "by_kind",
        "scripted_changes",
        "scripted_reported",
        "change_reports",
        "false_reports",
        "precision",
        "recall",
    ),
    "null_reasons": (),  # "section.key" -> why that figure is null in this run
}

#: The papers' figures, printed beside ours.
PAPER_FIGURES: dict[str, tuple[str, float, str]] = {
    "map_iou.all": ("global map IoU", 0.97, "Chiang & Huang 2026"),
    "object_iou.chair": ("chair IoU", 0.973, "Chiang & Huang 2026"),
    "semantic_completeness.single_view": ("completeness, one view", 0.687, "Chiang & Huang 2026"),
    "semantic_completeness.multi_view": (
        "completeness, several views",
        0.941,
        "Chiang & Huang 2026",
    ),
    "object_position_error_m.mean": (
        "mean object position error (m)",
        0.031,
        "Chiang & Huang 2026",
    ),
    "navigation.reliability": ("navigation reliability", 0.98, "Chiang & Huang 2026"),
    "navigation.avoided_ratio": ("moving obstacles avoided", 0.90, "Chiang & Huang 2026"),
    "navigation.replan_mean_s": ("replanning time (s)", 0.42, "Chiang & Huang 2026"),
    "timing.loop_hz": ("whole loop rate (Hz)", 10.0, "Chiang & Huang 2026"),
    "mapping_time.claim": ("collaboration shortens mapping", math.nan, "Sidaoui et al. 2019"),
}


@dataclass(frozen=True)
class DemoConfig:
    """What ``augmap demo`` runs."""

    world: str = "classroom"
    seed: int = 0
    trials: int | None = None  # None: the world's run.trials, or 20
    out: Path = Path("demo-out")
    mapping: MappingConfig = field(default_factory=MappingConfig)
    patrol: PatrolConfig = field(default_factory=PatrolConfig)
    session_db: bool = True
    mcap: bool = True  # write run.mcap (the whole run for Foxglove)


@dataclass
class DemoResult:
    """What a demo run produced: the metrics, both phases' results, the files and the wall time."""

    metrics: dict[str, Any]
    mapping: MappingResult
    patrol: PatrolResult
    files: dict[str, Path]
    wall_time: float


class DemoFailedError(AugmapError):
    """The loop ran but did not complete (e.g. no trial reached its goal)."""


def route_length(points: list[tuple[float, float]]) -> float:
    """Length (m) of a polyline."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    return float(np.hypot(*np.diff(p, axis=0).T).sum()) if len(p) > 1 else 0.0


def run_configs(world: World, cfg: DemoConfig) -> tuple[MappingConfig, PatrolConfig]:
    """The mapping and patrol parameters for a world: the demo's, overridden by the world's
    ``run`` settings; the mapping time, unless the world fixes it, is long enough for the
    robot to drive its exploration route and the wearer to walk theirs (their lengths at their
    speeds, with a quarter more for the robot's turns), and at least ``cfg.mapping.max_time``.
    """
    from dataclasses import replace

    run = world.run
    m = cfg.mapping
    if run.explore_speed is not None:
        m = replace(m, explore_speed=run.explore_speed)
    if run.robot_height is not None:
        m = replace(m, band=(m.band[0], run.robot_height))
    if run.camera_mount is not None:
        m = replace(m, camera=replace(m.camera, mount=run.camera_mount))
    if run.camera_pitch_deg is not None:
        m = replace(m, camera=replace(m.camera, pitch_deg=run.camera_pitch_deg))
    if run.lidar_height is not None:
        m = replace(m, lidar=replace(m.lidar, height=run.lidar_height))
    if run.mapping_time is not None:
        m = replace(m, max_time=run.mapping_time)
    else:
        s = world.robot.start
        robot_s = 1.25 * route_length([(s.x, s.y), *world.robot.explore]) / m.explore_speed
        hmd = world.hmd
        wearer_s = hmd.start + route_length(list(hmd.path)) / hmd.speed if hmd.path else 0.0
        m = replace(m, max_time=max(m.max_time, robot_s + 20.0, wearer_s + 10.0))
    p = cfg.patrol
    trials = cfg.trials if cfg.trials is not None else (run.trials or p.trials)
    p = replace(p, trials=trials)
    if run.patrol_speed is not None:
        p = replace(p, speed=run.patrol_speed)
    if run.trial_timeout is not None:
        p = replace(p, trial_timeout=run.trial_timeout)
    return m, p


def truth_changes(world: World) -> list[Any]:
    """The world's scripted changes as the change metric's truth (class, places, time)."""
    from augmap.eval.metrics import TruthChange

    out = []
    for ch in world.changes:
        if ch.action == "add" and ch.obj is not None:
            o = ch.obj
            out.append(TruthChange("added", o.cls, ch.time, at=(o.pose.x, o.pose.y)))
            continue
        try:
            o = world.object(ch.object_id)
        except KeyError:
            continue
        if ch.action == "remove":
            out.append(TruthChange("removed", o.cls, ch.time, origin=(o.pose.x, o.pose.y)))
        elif ch.action == "move" and ch.pose is not None:
            out.append(
                TruthChange(
                    "moved", o.cls, ch.time, at=(ch.pose.x, ch.pose.y), origin=(o.pose.x, o.pose.y)
                )
            )
    return out


def _ate(mres: MappingResult) -> float:
    poses = mres.mapper.poses
    n = min(len(poses), len(mres.true_path))
    if n == 0:
        return math.nan
    est = np.array([[p.x, p.y] for p in poses[:n]])
    true = np.array([[x, y] for _, x, y in mres.true_path[:n]])
    return float(np.sqrt(np.mean(np.sum((est - true) ** 2, axis=1))))


def _truth_objects(world: World, mres: MappingResult) -> list[Any]:
    from augmap.eval.metrics import TruthObject

    classes = set(object_classes(world))
    out = []
    for oid, (cls, poly) in mres.truth.footprints.items():
        if cls in classes and not poly.is_empty and poly.area > 0:
            out.append(TruthObject(oid, cls, poly))
    return out


def _object_metrics(world: World, mres: MappingResult) -> dict[str, Any]:
    from augmap.eval.metrics import evaluate_objects

    truth = _truth_objects(world, mres)
    out: dict[str, Any] = {}
    reports = {}
    for model, fusion in (("pinhole", mres.fusion), ("angle", mres.fusion_angle)):
        fused = fusion.objects()
        masks = {c: fusion.class_mask(c) for c in {t.class_name for t in truth}}
        reports[model] = evaluate_objects(fused, truth, fusion.spec, masks)
    rep = reports["pinhole"]
    by_truth = {m.truth_id: m for m in rep.matches}
    out["object_iou"] = {
        t.id: round(by_truth[t.id].iou, 4) if t.id in by_truth else 0.0 for t in truth
    }
    comps = [by_truth[t.id].completeness if t.id in by_truth else 0.0 for t in truth]
    multi = float(np.mean([c or 0.0 for c in comps])) if comps else math.nan
    single_per = [
        float(np.mean(v)) for k, v in mres.single_view.items() if any(t.id == k for t in truth)
    ]
    single = float(np.mean(single_per)) if single_per else math.nan
    out["semantic_completeness"] = {"single_view": round(single, 4), "multi_view": round(multi, 4)}
    pos: dict[str, dict[str, float]] = {}
    for model, r in reports.items():
        errs = [m.position_error for m in r.matches]
        pos[model] = {
            "mean": round(float(np.mean(errs)), 4) if errs else math.nan,
            "max": round(float(np.max(errs)), 4) if errs else math.nan,
        }
    out["object_position_error_m"] = pos
    out["_reports"] = reports
    out["_truth"] = truth
    return out


def map_variants(mres: MappingResult) -> dict[str, npt.NDArray[np.int8]]:
    """The ablation's maps: each source alone and the cumulative merges."""
    obj = objects_layer(mres.fusion, mres.spec)
    # the RGB-D evidence (on the fusion's finer grid) on the map grid
    rgbd_map = rehome_layer(mres.fusion.obstacle_int8(), mres.fusion.spec, mres.spec, -1)
    return {
        "robot_only": merged(mres.robot, policy="robot_only"),
        "robot_hmd": merged(mres.robot, mres.hmd),
        "robot_hmd_edits": merged(mres.robot, mres.hmd, mres.edit_codes),
        "all": merged(mres.robot, mres.hmd, mres.edit_codes, obj),
        "hmd_only": merged(hmd=mres.hmd),
        "rgbd_only": merged(objects=rgbd_map),
    }


def compute_metrics(
    world: World, mres: MappingResult, pres: PatrolResult, cfg: DemoConfig
) -> tuple[dict[str, Any], dict[str, Any]]:
    """(metrics.json content, extra figures for the report)."""
    variants = map_variants(mres)
    ious = {k: round(free_iou(v, mres.truth), 4) for k, v in variants.items()}
    obj = _object_metrics(world, mres)
    lat = np.asarray(pres.replan_latencies, dtype=np.float64)
    tick = np.asarray(pres.tick_ms, dtype=np.float64)
    reached = sum(t.reached for t in pres.trials)
    sim = mres.sim_time + pres.sim_time
    wall = mres.wall_time + pres.wall_time
    steps = mres.steps + pres.steps
    scripted = pres.scripted
    scores = change_scores(truth_changes(world), pres.events)
    metrics: dict[str, Any] = {
        "map_iou": {k: ious[k] for k in METRIC_KEYS["map_iou"]},
        "object_iou": obj["object_iou"],
        "semantic_completeness": obj["semantic_completeness"],
        "object_position_error_m": obj["object_position_error_m"],
        "slam_ate_m": round(_ate(mres), 4),
        "navigation": {
            "trials": len(pres.trials),
            "reached_goal": int(reached),
            "collisions": int(pres.collisions),
            "collisions_by_kind": _by_kind(pres.collision_log),
            "pedestrian_encounters": int(pres.encounters),
            "avoided": int(pres.avoided),
            "replans": int(pres.replans),
            "replan_time_s": {
                "median": round(float(np.median(lat)), 5) if lat.size else math.nan,
                "p95": round(float(np.percentile(lat, 95)), 5) if lat.size else math.nan,
            },
            "gave_way": int(pres.decisions.get("give_way", 0)),
        },
        "timing": {
            # the robot's own loop (SLAM, detection, tracking, costmap, planning, control) per
            # patrol tick, measured in wall time on this machine; the simulator's rendering of
            # the sensors is not part of it
            "loop_hz": round(1000.0 / float(np.mean(tick)), 2) if tick.size else math.nan,
            "loop_ms_p95": round(float(np.percentile(tick, 95)), 2) if tick.size else math.nan,
            "realtime_factor": round(sim / wall, 3) if wall > 0 else math.nan,
        },
        "mapping_time_s": dict(mres.mapping_time_s),
        "events": {
            "by_kind": pres.event_counts,
            "scripted_changes": len(scripted),
            "scripted_reported": int(sum(s["reported"] for s in scripted)),
            "change_reports": scores.reports,
            "false_reports": scores.false_reports,
            "precision": round(scores.precision, 4),
            "recall": round(scores.recall, 4),
        },
    }
    metrics["null_reasons"] = null_reasons(metrics, mres, cfg)
    extra = {
        "ious": ious,
        "object_reports": obj["_reports"],
        "truth_objects": obj["_truth"],
        "replan_mean_s": float(lat.mean()) if lat.size else math.nan,
        "wall_loop_hz": steps / wall if wall > 0 else math.nan,
        "sim_time": sim,
        "wall_time": wall,
        "mapping_wall": mres.wall_time,
        "patrol_wall": pres.wall_time,
        "variants": variants,
    }
    return metrics, extra


def null_reasons(metrics: dict[str, Any], mres: MappingResult, cfg: DemoConfig) -> dict[str, str]:
    """Why each figure of ``metrics`` that is null (None or NaN) is null, by its dotted key."""

    def why(key: str) -> str:
        head, _, rest = key.partition(".")
        if head == "mapping_time_s":
            who = "robot-only" if rest == "robot_only" else "collaborative"
            return (
                f"the {who} map never reached the free-space IoU target "
                f"{cfg.mapping.iou_target} in the {mres.sim_time:.0f} s of mapping"
            )
        if head == "object_position_error_m":
            return "no object of the ground truth was fused from the camera's detections"
        if head == "object_iou":
            return "the object was never fused from the camera's detections"
        if key.startswith("navigation.replan_time_s"):
            return "the robot never replanned (no trial met an obstacle on its plan)"
        if head == "timing":
            return "no simulated time passed"
        return "not measured in this run"

    out: dict[str, str] = {}

    def walk(v: Any, key: str) -> None:
        if isinstance(v, dict):
            for k, x in v.items():
                walk(x, f"{key}.{k}" if key else str(k))
        elif v is None or (isinstance(v, float) and not math.isfinite(v)):
            out[key] = why(key)

    walk(metrics, "")
    return out


def _by_kind(log: list[dict[str, Any]]) -> dict[str, int]:
    out: dict[str, int] = {}
    for c in log:
        out[c["kind"]] = out.get(c["kind"], 0) + 1
    return out


def _json_default(o: Any) -> Any:
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return float(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def _clean(v: Any) -> Any:
    """NaN -> None (JSON null), recursively."""
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_clean(x) for x in v]
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def write_json(path: Path, doc: Any) -> Path:
    """Write ``doc`` as indented JSON (numpy values converted); returns the path."""
    path.write_text(
        json.dumps(_clean(doc), indent=2, default=_json_default) + "\n", encoding="utf-8"
    )
    return path


def _record_outcome(rec: Any, mres: MappingResult, pres: PatrolResult, metrics: Any) -> None:
    """The run's events (at their own times) and final figures into its recording."""
    t0 = mres.sim_time
    for ev in pres.events:
        what = " ".join(str(ev.get(k)) for k in ("kind", "class", "id") if ev.get(k) is not None)
        rec(
            "event",
            t0 + float(ev.get("t", 0.0)),
            (f"{what} at ({ev.get('x')}, {ev.get('y')})", "info"),
        )
    for c in pres.collision_log:
        text = f"collision with {c['with']} at ({c['x']}, {c['y']}), trial {c['trial']}"
        rec("event", t0 + float(c["t"]), (text, "error"))
    for t, robot_iou, all_iou in mres.iou_timeline:
        rec("metrics", float(t), {"map_iou.robot_only": robot_iou, "map_iou.all": all_iou})
    ious = metrics.get("map_iou", {})
    nav = metrics.get("navigation", {})
    figures = {f"map_iou.{k}": v for k, v in ious.items() if isinstance(v, int | float)}
    figures.update({f"navigation.{k}": nav[k] for k in ("reached_goal", "collisions") if k in nav})
    rec("metrics", t0 + pres.sim_time, figures)


def run_demo(
    world: World, cfg: DemoConfig, progress: Callable[[str, float, float, str], None] | None = None
) -> DemoResult:
    """Run the whole loop and write every output into ``cfg.out``.

    Args:
        world: the world to run in.
        cfg: what to run.
        progress: callback (phase, done, total, message) for a progress display.
    Raises:
        DemoFailedError: the loop ran but failed (no trial reached its goal).
    """

    where = world.source or world.name
    mcfg, pcfg = run_configs(world, cfg)
    if len(world.robot.patrol) < 2 and pcfg.trials > 0:
        raise InputError(
            f"{where}: robot.patrol: the demo needs at least 2 patrol way points, "
            f"got {len(world.robot.patrol)}"
        )

    wall0 = time.perf_counter()
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    db = out / "session.sqlite"
    for suffix in ("", "-wal", "-shm"):
        p = Path(str(db) + suffix)
        if p.exists():
            p.unlink()
    est_total = mcfg.max_time

    def map_prog(t: float, msg: str) -> None:
        if progress is not None:
            progress("mapping", min(t, est_total), est_total, msg)

    rec = None
    if cfg.mcap:
        from augmap.sim.runmcap import DemoRecording

        rec = DemoRecording(out / "run.mcap")

    def new_session(spec: GridSpec) -> Any:
        session = make_session(
            world, spec, db if cfg.session_db else None, cfg.patrol.inflation_radius
        )
        return rec.follow(session) if rec is not None else session

    try:
        mres = run_mapping(world, mcfg, cfg.seed, map_prog, new_session, observe=rec)
        if progress is not None:
            progress("mapping", est_total, est_total, f"mapped {mres.sim_time:.0f} s")
        patrol_total = pcfg.trials * 15.0

        def patrol_prog(t: float, msg: str) -> None:
            if progress is not None:
                progress("patrol", min(t, patrol_total), patrol_total, msg)

        pres = run_patrol(
            world,
            mres,
            mres.session,
            mcfg,
            pcfg,
            cfg.seed,
            patrol_prog,
            out_dir=out,
            observe=rec,
        )
        if progress is not None:
            progress("patrol", patrol_total, patrol_total, "patrol done")
        metrics, extra = compute_metrics(world, mres, pres, cfg)
        if rec is not None:
            _record_outcome(rec, mres, pres, metrics)
    finally:
        if rec is not None:
            rec.close()
    files = write_outputs(
        out, world, mres, pres, metrics, extra, seed=cfg.seed, iou_target=cfg.mapping.iou_target
    )
    files["metrics"] = write_json(out / "metrics.json", metrics)
    if rec is not None:
        files["mcap"] = rec.path
    mres.session.close()
    result = DemoResult(metrics, mres, pres, files, time.perf_counter() - wall0)
    nav = metrics["navigation"]
    if nav["trials"] > 0 and nav["reached_goal"] == 0:
        raise DemoFailedError(
            f"the patrol failed: no trial of {nav['trials']} reached its goal "
            f"(see {out / 'report.html'})"
        )
    return result
