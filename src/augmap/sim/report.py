"""The demo's outputs: nav2 maps, PNG pictures, GeoJSON, events.jsonl and report.html.

``report.html`` is one self-contained file (pictures inline as PNG data URIs): the metrics with
the papers' figures beside ours, the ablation, the maps, the trials, the patrol's event log.
"""

from __future__ import annotations

import base64
import html
import json
import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from augmap.grid.render import OCCUPANCY_LEGEND, MapPicture, layer_rgb
from augmap.grid.spec import GridSpec

if TYPE_CHECKING:
    from augmap.sim.mapping import MappingResult
    from augmap.sim.patrol import PatrolResult
    from augmap.sim.world import World

VARIANT_TITLES = {
    "robot_only": "LiDAR SLAM only",
    "hmd_only": "headset only",
    "rgbd_only": "RGB-D only",
    "robot_hmd": "LiDAR + headset",
    "robot_hmd_edits": "+ human edits",
    "all": "+ semantic objects (all)",
}


def _fmt(v: Any, digits: int = 3) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        if not math.isfinite(v):
            return "-"
        return f"{v:.{digits}f}"
    return html.escape(str(v))


def _picture(spec: GridSpec, data: npt.NDArray[np.int8], title: str) -> MapPicture:
    pic = MapPicture(spec, layer_rgb(data), scale=4, legend=OCCUPANCY_LEGEND)
    pic.title(title)
    return pic


def _world_outline(pic: MapPicture, world: World, t: float | None = None) -> None:
    for o in world.objects_at(t):
        fp = o.footprint()
        if fp.is_empty:
            continue
        geoms = list(fp.geoms) if hasattr(fp, "geoms") else [fp]
        for g in geoms:
            glass = o.material == "glass"
            colour = (0, 160, 255) if glass else (255, 140, 0)
            label = "glass (ground truth)" if glass else "object (ground truth)"
            pic.polygon(np.asarray(g.exterior.coords), outline=colour, width=1, label=label)


def _ablation_png(
    path: Path,
    spec: GridSpec,
    variants: dict[str, npt.NDArray[np.int8]],
    ious: dict[str, float],
    truth: npt.NDArray[np.int8],
) -> Path:
    """The map variants side by side at the size of the room, with metre axes, a scale bar, the
    colour legend and their IoU as bars."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    from augmap.grid.occupancy import int8_to_trinary
    from augmap.grid.render import nice_length

    names = ["robot_only", "rgbd_only", "hmd_only", "robot_hmd", "robot_hmd_edits", "all"]
    x0, y0, x1, y1 = spec.bbox()
    aspect = (y1 - y0) / max(x1 - x0, 1e-9)
    panel_w = 4.0
    panel_h = panel_w * aspect + 0.55  # the map and its two-line title
    fig = plt.figure(figsize=(4 * panel_w, 2 * panel_h + 0.7), layout="constrained")
    grid = fig.add_gridspec(2, 4)
    first = None
    panels: list[tuple[str, npt.NDArray[np.int8], float | None]] = [
        (VARIANT_TITLES[n], int8_to_trinary(variants[n]), ious[n]) for n in names
    ]
    panels.append(("ground truth (0.05-1.3 m)", truth, None))
    for k, (title, data, iou) in enumerate(panels):
        ax = fig.add_subplot(grid[k // 4, k % 4], sharex=first, sharey=first)
        first = first or ax
        ax.imshow(layer_rgb(data), origin="lower", extent=(x0, x1, y0, y1), interpolation="nearest")
        ax.set_title(
            title + (f"\nfree-space IoU {iou:.3f}" if iou is not None else "\n"), fontsize=10
        )
        ax.tick_params(labelsize=7)
        if k % 4 == 0:
            ax.set_ylabel("y (m)", fontsize=8)
        if k // 4 == 1 or k == 3:
            ax.set_xlabel("x (m)", fontsize=8)
        ax.plot([0.0], [0.0], marker="+", color="red", ms=8, mew=1.5)  # the map origin
    assert first is not None
    bar = nice_length(x1 - x0)
    bx, by = x1 - 0.06 * (x1 - x0) - bar, y0 + 0.2 * (y1 - y0)
    first.plot([bx, bx + bar], [by, by], color="black", lw=3, solid_capstyle="butt")
    first.text(bx + bar / 2, by + 0.03 * (y1 - y0), f"{bar:g} m", ha="center", fontsize=8)
    legend: list[Any] = [
        Patch(facecolor="#{:02x}{:02x}{:02x}".format(*it.colour), edgecolor="0.4", label=it.label)
        for it in OCCUPANCY_LEGEND
    ]
    legend.append(plt.Line2D([], [], marker="+", color="red", ls="", label="map origin"))
    fig.legend(handles=legend, loc="outside lower center", ncol=len(legend), fontsize=9)
    ax = fig.add_subplot(grid[1, 3])
    vals = [ious[n] for n in names]
    ax.barh(range(len(names)), vals, color=["#666", "#2a8", "#38f", "#36c", "#e80", "#a3c"])
    ax.set_yticks(range(len(names)))
    ax.set_yticklabels([VARIANT_TITLES[n] for n in names], fontsize=8)
    ax.axvline(0.97, color="k", ls="--", lw=1)
    ax.text(0.97, len(names) - 0.5, " paper 97%", fontsize=8)
    for i, v in enumerate(vals):
        ax.text(v, i, f" {v:.3f}", va="center", fontsize=7)
    ax.set_xlim(min(0.5, min(vals) - 0.05), 1.0)
    ax.invert_yaxis()
    ax.set_xlabel("free-space IoU", fontsize=8)
    ax.set_title("map IoU against the ground truth", fontsize=10)
    fig.suptitle("What each source adds: map variants against the ground truth", fontsize=12)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def _timeline_png(path: Path, timeline: list[tuple[float, float, float]], target: float) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 3.2))
    if timeline:
        t, r, c = zip(*timeline, strict=True)
        ax.plot(t, r, label="robot only", color="#444")
        ax.plot(t, c, label="collaborative (session)", color="#a3c")
    ax.axhline(target, color="k", ls="--", lw=1, label=f"target {target}")
    ax.set_xlabel("simulated time (s)")
    ax.set_ylabel("free-space IoU")
    ax.set_ylim(0.0, 1.0)
    ax.legend(loc="lower right", fontsize=8)
    ax.set_title("mapping progress against the ground truth", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


def _frame_png(path: Path, frame: Any, labels: Any) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(12, 3.3))
    axes[0].imshow(frame.rgb)
    axes[0].set_title("colour (class-shaded)", fontsize=9)
    im = axes[1].imshow(frame.depth, cmap="viridis")
    axes[1].set_title("depth (m), glass invisible", fontsize=9)
    fig.colorbar(im, ax=axes[1], fraction=0.035)
    axes[2].imshow(frame.instance % 20, cmap="tab20", interpolation="nearest")
    axes[2].set_title("instances", fontsize=9)
    for a in axes:
        a.set_xticks([])
        a.set_yticks([])
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


def _mesh_png(path: Path, mesh: Any, world: World) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import PolyCollection

    fig, ax = plt.subplots(figsize=(8, 5))
    tri = np.asarray(mesh.triangles)
    if len(tri):
        z = tri[:, :, 2].mean(axis=1)
        keep = (z > 0.02) & (z < world.height - 0.05)
        order = np.argsort(z[keep])
        polys = tri[keep][order][:, :, :2]
        pc = PolyCollection(polys, array=z[keep][order], cmap="viridis", edgecolors="none")
        ax.add_collection(pc)
        fig.colorbar(pc, ax=ax, fraction=0.03, label="height (m)")
    x0, y0, x1, y1 = world.bounds(0.2)
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    ax.set_title(
        f"headset spatial mesh seen so far ({len(tri)} triangles), floor and ceiling hidden",
        fontsize=9,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


def _history_text(h: Any) -> str:
    """An object's mapping history as a short phrase (empty without one)."""
    if not isinstance(h, dict) or "times_seen" not in h:
        return ""
    probs = ", ".join(f"{k} {v:.2f}" for k, v in h.get("class_probabilities", {}).items())
    return (
        f"; mapped: seen {h['times_seen']} times, {h['first_seen']:.0f}-{h['last_seen']:.0f} s"
        + (f" ({probs})" if probs else "")
    )


def write_outputs(
    out: Path,
    world: World,
    mres: MappingResult,
    pres: PatrolResult,
    metrics: dict[str, Any],
    extra: dict[str, Any],
    seed: int,
    iou_target: float,
) -> dict[str, Path]:
    """Write maps, pictures, GeoJSON, events and the HTML report; returns the paths.

    ``seed`` and ``iou_target`` are the run's, for the report's text and progress figure.
    """
    from augmap.grid.mapio import write_map
    from augmap.semantic.export import save_semantic_png, write_geojson
    from augmap.session.bundle import write_nav2_bundle

    files: dict[str, Path] = {}
    spec = mres.spec
    s = mres.session
    layers = {
        "robot": s.layer("robot"),
        "hmd": s.layer("hmd"),
        "edits": s.layer("edits"),
        "objects": s.layer("objects"),
        "augmented": s.layer("augmented"),
        "ground_truth": mres.truth.occupancy,
    }
    # the nav2 bundle, as `augmap merge` and the server's export write it (same names)
    bundle = write_nav2_bundle(s, out, layers=("robot", "hmd", "edits", "objects"))
    files.update({k: v for k, v in bundle.items() if k.endswith(".yaml")})
    files["ground_truth.yaml"] = write_map(out / "ground_truth.yaml", layers["ground_truth"], spec)
    files["objects.geojson"] = write_geojson(
        out / "objects.geojson", mres.fusion.objects(), spec, world=world.name
    )
    # pictures
    pngs: dict[str, Path] = {}
    titles = {
        "robot": "robot SLAM map",
        "hmd": "headset layer (virtual 3D LiDAR)",
        "edits": "human edits",
        "objects": "semantic objects layer",
        "ground_truth": "ground truth (0.05-1.3 m)",
    }
    for name, title in titles.items():
        pic = _picture(spec, layers[name], title)
        if name == "edits":
            pic.tint(mres.keepout, (220, 0, 0), 0.35, label="keep-out zone")
        pngs[name] = pic.save(out / f"{name}.png")
    pngs["merged"] = bundle["merged.png"]
    pngs["costmap"] = bundle["costmap_view.png"]
    from augmap.grid.resample import rehome_layer

    fspec = mres.fusion.spec
    pngs["semantic"] = save_semantic_png(
        out / "semantic.png",
        fspec,
        mres.fusion.objects(),
        rehome_layer(layers["robot"], spec, fspec, -1),
        mres.fusion.labels,
        mres.fusion.class_names,
        title="semantic map (multi-view fusion)",
    )
    pic = _picture(spec, layers["augmented"], "paths: mapping and patrol")
    _world_outline(pic, world)
    if mres.wearer_path:
        pic.path(
            np.array([[x, y] for _, x, y in mres.wearer_path]),
            colour=(0, 170, 80),
            label="headset wearer (mapping)",
        )
    pic.path(
        np.array([[x, y] for _, x, y in mres.est_path]),
        colour=(120, 120, 255),
        width=1,
        label="robot, SLAM estimate (mapping)",
    )
    for pts in pres.people_paths.values():
        if pts:
            pic.path(np.asarray(pts[::5]), colour=(230, 0, 60), width=1, label="pedestrians")
    if pres.true_path:
        pic.path(
            np.array([[x, y] for _, x, y in pres.true_path]),
            colour=(0, 60, 200),
            width=2,
            label="robot, true path (patrol)",
        )
    for x, y in world.robot.patrol:
        pic.point((x, y), (0, 0, 0), 4, label="patrol waypoint")
    for e in pres.events:
        colour = {
            "person": (230, 0, 60),
            "added": (0, 150, 0),
            "removed": (200, 0, 200),
            "moved": (255, 120, 0),
        }.get(e["kind"], (0, 0, 0))
        if e["kind"] == "moved" and "from_x" in e:
            pic.path(
                np.array([[e["from_x"], e["from_y"]], [e["x"], e["y"]]]), colour=colour, width=2
            )
        if e["kind"] != "person":
            pic.point((e["x"], e["y"]), colour, 5, label=f"event: {e['kind']}")
            pic.text((e["x"], e["y"]), f"{e['kind']} {e['class']}", colour)
    pngs["paths"] = pic.save(out / "paths.png")
    if (pres.dynamic >= 0).any():
        pic = _picture(spec, layers["augmented"], "dynamic layer: predicted people")
        pic.tint(pres.dynamic == 100, (230, 0, 60), 0.7, label="predicted person cells")
        pngs["dynamic"] = pic.save(out / "dynamic.png")
    pngs["ablation"] = _ablation_png(
        out / "ablation.png", spec, extra["variants"], extra["ious"], mres.truth.occupancy
    )
    pngs["mapping_progress"] = _timeline_png(
        out / "mapping_progress.png", mres.iou_timeline, iou_target
    )
    if mres.frames:
        pngs["camera"] = _frame_png(out / "camera.png", mres.frames[0], mres.labels)
    pngs["hmd_mesh"] = _mesh_png(out / "hmd_mesh.png", mres.mesh_sensor.mesh(), world)
    files.update({f"{k}.png": v for k, v in pngs.items()})
    # events
    ev_path = out / "events.jsonl"
    with ev_path.open("w", encoding="utf-8") as f:
        for c in pres.collision_log:  # collisions first: they are what must never happen
            f.write(json.dumps({"kind": "collision", **c}) + "\n")
        for e in pres.events:
            f.write(json.dumps({k: v for k, v in e.items() if k != "paired"}) + "\n")
    files["events.jsonl"] = ev_path
    col_path = out / "collisions.jsonl"
    with col_path.open("w", encoding="utf-8") as f:
        for c in pres.collision_log:
            f.write(json.dumps(c) + "\n")
    files["collisions.jsonl"] = col_path
    files["report.html"] = _write_html(
        out / "report.html", world, seed, mres, pres, metrics, extra, pngs
    )
    return files


def _img(path: Path, alt: str, width: str = "100%") -> str:
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    return (
        f'<figure><img alt="{html.escape(alt)}" style="max-width:{width}" '
        f'src="data:image/png;base64,{data}"><figcaption>{html.escape(alt)}</figcaption>'
        "</figure>"
    )


def _table(rows: list[list[str]], head: list[str]) -> str:
    h = "".join(f"<th>{html.escape(c)}</th>" for c in head)
    b = "".join("<tr>" + "".join(f"<td>{c}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><thead><tr>{h}</tr></thead><tbody>{b}</tbody></table>"


def _collisions_html(out: Path, log: list[dict[str, Any]], pictures: int = 12) -> str:
    """The collisions (ground truth), each with what was hit, the plan and decision of that
    tick, and its picture; first in the report."""
    if not log:
        return "<h2>Collisions</h2><p>No collision.</p>"
    rows = [
        [
            _fmt(c["t"], 1),
            str(c["trial"]),
            html.escape(str(c.get("kind", "-"))),
            html.escape(f"{c['with']} ({c.get('class', '-')})"),
            f"({c['x']:.2f}, {c['y']:.2f})",
            _fmt(c["speed"], 2),
            html.escape(str(c["decision"])),
            html.escape(str(c.get("reason", "-"))),
            _fmt(c["est_error_m"], 3),
        ]
        for c in log
    ]
    parts = [
        f"<h2>Collisions: {len(log)}</h2>",
        _table(
            rows,
            [
                "t (s)",
                "trial",
                "hit",
                "what",
                "robot at (m)",
                "speed (m/s)",
                "decision",
                "reason",
                "SLAM error (m)",
            ],
        ),
        "<p>Every collision is also in collisions.jsonl (with the plan of that tick) and as a "
        "picture collision_N.png.</p><div class='grid'>",
    ]
    for c in log[:pictures]:
        pic = c.get("picture")
        if pic and (out / pic).exists():
            parts.append(_img(out / pic, f"collision at t={c['t']:.1f} s: {c['kind']} {c['with']}"))
    parts.append("</div>")
    return "\n".join(parts)


def _write_html(
    path: Path,
    world: World,
    seed: int,
    mres: MappingResult,
    pres: PatrolResult,
    m: dict[str, Any],
    extra: dict[str, Any],
    pngs: dict[str, Path],
) -> Path:
    nav = m["navigation"]
    trials = max(nav["trials"], 1)
    chair = [v for k, v in m["object_iou"].items() if k.startswith("chair")]
    enc = nav["pedestrian_encounters"]
    comparison = [
        ["map IoU (all sources)", _fmt(m["map_iou"]["all"]), "0.970", "Chiang & Huang: global map"],
        [
            "map IoU (robot only)",
            _fmt(m["map_iou"]["robot_only"]),
            "-",
            "LiDAR misses table tops, glass, the low box",
        ],
        [
            "chair IoU (mean of chairs)",
            _fmt(float(np.mean(chair)) if chair else None),
            "0.973",
            "Chiang & Huang",
        ],
        [
            "semantic completeness, one view",
            _fmt(m["semantic_completeness"]["single_view"]),
            "0.687",
            "Chiang & Huang",
        ],
        [
            "semantic completeness, several views",
            _fmt(m["semantic_completeness"]["multi_view"]),
            "0.941",
            "Chiang & Huang",
        ],
        [
            "object position error, pinhole (m)",
            _fmt(m["object_position_error_m"]["pinhole"]["mean"]),
            "0.031",
            "Chiang & Huang (exact pinhole)",
        ],
        [
            "object position error, angle model (m)",
            _fmt(m["object_position_error_m"]["angle"]["mean"]),
            "0.031",
            "the paper's model",
        ],
        [
            "navigation reliability",
            _fmt(nav["reached_goal"] / trials),
            "0.980",
            f"{nav['reached_goal']} of {nav['trials']} trials, {nav['collisions']} collisions",
        ],
        [
            "moving obstacles avoided",
            _fmt(nav["avoided"] / enc if enc else None),
            "0.900",
            f"{nav['avoided']} of {enc} encounters",
        ],
        [
            "replanning time, median (s)",
            _fmt(nav["replan_time_s"]["median"], 4),
            "0.42 (mean)",
            f"mean {_fmt(extra['replan_mean_s'], 4)} s, "
            f"p95 {_fmt(nav['replan_time_s']['p95'], 4)} s",
        ],
        [
            "loop rate (Hz, simulated)",
            _fmt(m["timing"]["loop_hz"], 1),
            "10",
            f"{_fmt(extra['wall_loop_hz'], 1)} loop iterations per wall-clock second",
        ],
        [
            "real-time factor",
            _fmt(m["timing"]["realtime_factor"], 2),
            "-",
            f"{extra['sim_time']:.0f} s simulated in {extra['wall_time']:.0f} s",
        ],
        [
            "mapping time to IoU 0.9 (s), robot only",
            _fmt(m["mapping_time_s"]["robot_only"], 1),
            "-",
            "null: never reached",
        ],
        [
            "mapping time to IoU 0.9 (s), collaborative",
            _fmt(m["mapping_time_s"]["collaborative"], 1),
            "shorter",
            "Sidaoui et al. claim",
        ],
        [
            "SLAM absolute trajectory error (m)",
            _fmt(m["slam_ate_m"], 4),
            "-",
            "RMSE over the mapping run",
        ],
        [
            "headset alignment error (m, deg)",
            f"{mres.alignment_error[0]:.3f}, {mres.alignment_error[1]:.2f}",
            "-",
            "map <- headset from one marker sighting on the robot",
        ],
    ]
    obj_rows = []
    rep = extra["object_reports"]["pinhole"]
    by_truth = {mm.truth_id: mm for mm in rep.matches}
    angle_by = {mm.truth_id: mm for mm in extra["object_reports"]["angle"].matches}
    for t in extra["truth_objects"]:
        mm = by_truth.get(t.id)
        am = angle_by.get(t.id)
        single = mres.single_view.get(t.id)
        obj_rows.append(
            [
                html.escape(str(t.id)),
                html.escape(t.class_name),
                _fmt(mm.iou if mm else 0.0),
                _fmt(mm.completeness if mm else 0.0),
                _fmt(float(np.mean(single)) if single else None),
                _fmt(mm.position_error if mm else None),
                _fmt(am.position_error if am else None),
            ]
        )
    trial_rows = [
        [
            str(tr.index + 1),
            f"({tr.goal[0]:.1f}, {tr.goal[1]:.1f})",
            "yes" if tr.reached else "no",
            f"{tr.end_t - tr.start_t:.1f}",
            str(tr.collisions),
            str(tr.replans),
        ]
        for tr in pres.trials
    ]
    ev_rows = [
        [
            _fmt(e["t"], 1),
            html.escape(e["kind"]),
            html.escape(e["class"]),
            f"({e['x']:.2f}, {e['y']:.2f})",
            html.escape(
                ", ".join(
                    f"{k}={v}"
                    for k, v in e.items()
                    if k not in ("t", "kind", "class", "x", "y", "paired", "history")
                )
                + _history_text(e.get("history"))
            ),
        ]
        for e in pres.events
    ]
    scripted_rows = [
        [
            _fmt(s["time"], 1),
            s["action"],
            html.escape(s["object"]),
            s["class"],
            "yes" if s["reported"] else "no",
        ]
        for s in pres.scripted
    ]
    iou_rows = [[VARIANT_TITLES[k], _fmt(v)] for k, v in extra["ious"].items()]
    parts = [
        "<!doctype html><html><head><meta charset='utf-8'>",
        f"<title>augmap demo: {html.escape(world.name)}</title>",
        "<style>body{font-family:sans-serif;max-width:1100px;margin:2em auto;color:#222}"
        "table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #ccc;padding:3px 8px;"
        "font-size:13px;text-align:left}th{background:#f3f3f3}figure{margin:1em 0}"
        "figcaption{font-size:12px;color:#555}.grid{display:grid;grid-template-columns:1fr 1fr;"
        "gap:8px}</style></head><body>",
        f"<h1>augmap demo: {html.escape(world.name)}</h1>",
        f"<p>World {html.escape(world.name)} ({world.size[0]} m x {world.size[1]} m), seed "
        f"{seed}, {nav['trials']} patrol trials. Simulated {extra['sim_time']:.0f} s "
        f"(mapping {mres.sim_time:.0f} s, patrol {pres.sim_time:.0f} s) in "
        f"{extra['wall_time']:.0f} s of wall time. Every figure below is measured against the "
        "simulator's ground truth.</p>",
        _collisions_html(path.parent, pres.collision_log),
        "<h2>Ours beside the papers</h2>",
        _table(comparison, ["figure", "ours", "paper", "notes"]),
        "<p>Map IoU is the IoU of the free (traversable) cells of a map and of the ground truth "
        "inside the room (ground truth: everything between 0.05 m and the robot's 1.3 m height; "
        "unexplored cells count as not free).</p>",
        "<h2>Ablation: which source adds what</h2>",
        _img(pngs["ablation"], "map variants and their IoU"),
        _table(iou_rows, ["map", "free-space IoU"]),
        _img(pngs["mapping_progress"], "IoU over the mapping run", "70%"),
        "<h2>Maps</h2><div class='grid'>",
        *(
            _img(pngs[k], k)
            for k in (
                "robot",
                "hmd",
                "edits",
                "objects",
                "merged",
                "costmap",
                "semantic",
                "ground_truth",
            )
            if k in pngs
        ),
        "</div>",
        _img(pngs["hmd_mesh"], "headset spatial mesh", "80%"),
        *([_img(pngs["camera"], "an RGB-D frame of the mapping run")] if "camera" in pngs else []),
        "<h2>Objects</h2>",
        _table(
            obj_rows,
            [
                "object",
                "class",
                "IoU",
                "completeness (multi-view)",
                "completeness (one view)",
                "position error pinhole (m)",
                "position error angle model (m)",
            ],
        ),
        "<p>Completeness and position error are limited by what a depth camera at 1 m can see: "
        "a tall cabinet against a wall shows only its front face inside the height band, so its "
        "fused footprint is a strip of the true one. The object position error includes the "
        "SLAM pose error at the time of each view (see the SLAM trajectory error above).</p>",
        "<h2>Patrol</h2>",
        _img(pngs["paths"], "robot, wearer and pedestrian paths; patrol events"),
        *(
            [_img(pngs["dynamic"], "dynamic layer while pausing for a person", "70%")]
            if "dynamic" in pngs
            else []
        ),
        _table(trial_rows, ["trial", "goal", "reached", "time (s)", "collisions", "replans"]),
        f"<p>Replanner decisions per tick: {html.escape(json.dumps(pres.decisions))}; fuzzy "
        f"avoidance active in {pres.fuzzy_activations} ticks.</p>",
        "<h3>Scripted changes and whether the patrol reported them</h3>",
        _table(scripted_rows, ["time (s)", "change", "object", "class", "reported"]),
        "<h3>Event log (events.jsonl)</h3>",
        _table(ev_rows, ["t (s)", "kind", "class", "where (m)", "details"]),
        "<h2>metrics.json</h2><pre>" + html.escape(json.dumps(m, indent=2, default=str)) + "</pre>",
        "</body></html>",
    ]
    path.write_text("\n".join(parts), encoding="utf-8")
    return path
