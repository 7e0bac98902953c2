"""``augmap semantic ...``: project real RGB-D frame folders into a map."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Optional

import typer

semantic_app = typer.Typer(
    help="RGB-D semantics: frames -> map points, objects.", no_args_is_help=True
)


@semantic_app.command("project")
def project_cmd(
    frames: Annotated[
        Path, typer.Option("--frames", help="folder of frame-XXXXXX.{color,depth,pose}")
    ],
    out: Annotated[Path, typer.Option("--out", help="output folder")],
    map_yaml: Annotated[
        Optional[Path],  # noqa: UP045 - typer needs Optional here
        typer.Option("--map", help="map_server YAML whose grid to project into (else one is made)"),
    ] = None,
    intrinsics: Annotated[
        Optional[Path],  # noqa: UP045
        typer.Option("--intrinsics", help="3x3 matrix text or JSON/YAML fx fy cx cy"),
    ] = None,
    band: Annotated[
        tuple[float, float], typer.Option("--band", help="obstacle height band ZMIN ZMAX (m)")
    ] = (0.05, 2.0),
    transform: Annotated[
        Optional[Path],  # noqa: UP045
        typer.Option(
            "--transform", help="4x4 map <- world text file (else from gravity-direction.txt)"
        ),
    ] = None,
    floor: Annotated[
        Optional[float],  # noqa: UP045
        typer.Option(
            "--floor", help="floor height in the gravity-aligned world (default: estimated)"
        ),
    ] = None,
    model: Annotated[str, typer.Option("--model", help="pinhole | angle")] = "pinhole",
    stride: Annotated[int, typer.Option("--stride", help="use every n-th pixel row/column")] = 2,
    resolution: Annotated[
        float, typer.Option("--resolution", help="cell size without --map (m)")
    ] = 0.05,
    every: Annotated[int, typer.Option("--every", help="use every n-th frame")] = 1,
    max_frames: Annotated[
        Optional[int],  # noqa: UP045
        typer.Option("--max-frames", help="at most this many frames"),
    ] = None,
    color_intrinsics: Annotated[
        Optional[Path],  # noqa: UP045
        typer.Option("--color-intrinsics", help="colour camera intrinsics (align depth to it)"),
    ] = None,
    color_from_depth: Annotated[
        Optional[Path],  # noqa: UP045
        typer.Option("--color-from-depth", help="4x4 colour <- depth extrinsics text file"),
    ] = None,
    onnx: Annotated[
        Optional[Path],  # noqa: UP045
        typer.Option("--onnx", help="YOLO-seg ONNX model to label the colour images"),
    ] = None,
    masks: Annotated[
        Optional[Path],  # noqa: UP045
        typer.Option(
            "--masks",
            help="object masks: a folder of per-frame 16-bit instance PNGs with id -> class "
            "JSON, or a COCO JSON file (polygons or RLE)",
        ),
    ] = None,
    min_score: Annotated[
        float, typer.Option("--min-score", help="drop COCO annotations scored lower")
    ] = 0.0,
    depth_scale: Annotated[
        float,
        typer.Option(
            "--depth-scale",
            help="metres per depth unit: 0.001 mm (Kinect, 7-Scenes), 0.0002 TUM, 0.00025 L515",
        ),
    ] = 0.001,
    depth_invalid: Annotated[
        int, typer.Option("--depth-invalid", help="raw depth value meaning no reading (and 0)")
    ] = 65535,
    max_depth: Annotated[
        float, typer.Option("--max-depth", help="ignore depth beyond this (m)")
    ] = 8.0,
    poses: Annotated[
        Optional[Path],  # noqa: UP045
        typer.Option(
            "--poses",
            help="camera-to-world poses, one line per frame: TUM (t tx ty tz qx qy qz qw), "
            "3x4 or 4x4 rows (instead of frame-XXXXXX.pose.txt)",
        ),
    ] = None,
    camera_height: Annotated[
        Optional[float],  # noqa: UP045
        typer.Option(
            "--camera-height",
            help="camera height above the floor (m): a fixed camera without poses, or the "
            "first camera with poses (sets the map frame)",
        ),
    ] = None,
    camera_pitch: Annotated[
        float, typer.Option("--camera-pitch", help="camera tilt down (degrees)")
    ] = 0.0,
    one_based: Annotated[
        bool,
        typer.Option(
            "--one-based", help="the intrinsics are 1-based (MATLAB calibration: SUN RGB-D, NYU)"
        ),
    ] = False,
    fusion_opts: Annotated[
        Optional[list[str]],  # noqa: UP045
        typer.Option(
            "--fusion",
            help="fusion setting KEY=VALUE (repeatable), e.g. --fusion min_views=2; "
            "see augmap.semantic.fusion.FusionParams",
        ),
    ] = None,
    shape_opts: Annotated[
        Optional[list[str]],  # noqa: UP045
        typer.Option(
            "--shape",
            help="CLASS=SHAPE footprint (rectangle, hull, cells), repeatable",
        ),
    ] = None,
    action_opts: Annotated[
        Optional[list[str]],  # noqa: UP045
        typer.Option(
            "--action",
            help="CLASS=ACTION (occupy, free, keepout, ignore, dynamic), repeatable",
        ),
    ] = None,
) -> None:
    """Project a 7-Scenes style frame folder into a map: obstacle evidence in the band (and,
    with --masks or --onnx, fused objects). Writes semantic.yaml/.pgm, objects.geojson,
    semantic.png and stats.json in OUT."""
    import math

    from augmap.errors import InputError
    from augmap.grid.mapio import read_map, write_map
    from augmap.merge.objects import ObjectAction
    from augmap.semantic.camera import Intrinsics
    from augmap.semantic.export import save_semantic_png, write_geojson
    from augmap.semantic.footprint import parse_shape
    from augmap.semantic.frames import (
        CameraSetup,
        list_frames,
        project_folder,
        read_depth,
        read_matrix,
        read_trajectory,
    )
    from augmap.semantic.params import parse_fusion_options
    from augmap.semantic.projection import MODELS

    if model not in MODELS:
        raise InputError(f"--model must be one of {', '.join(MODELS)}, got {model!r}")
    if band[0] > band[1]:
        raise InputError(f"--band must be ZMIN <= ZMAX, got {band[0]} {band[1]}")
    spec = None
    base = None
    if map_yaml is not None:
        m = read_map(map_yaml)
        spec, base = m.spec, m.data
    if onnx is not None and masks is not None:
        raise InputError("give --masks or --onnx, not both")
    intr = None
    if intrinsics is not None:
        # a bare 3x3 matrix has no image size: take the depth images'
        h0, w0 = read_depth(list_frames(frames, need_poses=False)[0].depth).shape
        intr = Intrinsics.from_file(intrinsics, int(w0), int(h0))
    if one_based:
        if intr is None:
            raise InputError("--one-based needs --intrinsics (the file it applies to)")
        intr = intr.from_one_based()
    t = read_matrix(transform, what="transform") if transform is not None else None
    det = None
    if onnx is not None:
        from augmap.semantic.detectors import OnnxSegmentationDetector

        det = OnnxSegmentationDetector(onnx)
    mask_src = None
    if masks is not None:
        from augmap.semantic.masks import open_masks

        mask_src = open_masks(masks, min_score)
    actions: dict[str, str] = {}
    for a in action_opts or []:
        cls, sep, act = a.partition("=")
        if not sep or not cls.strip():
            raise InputError(f"--action must be CLASS=ACTION, got {a!r}")
        actions[cls.strip()] = ObjectAction.parse(act, f"--action {cls.strip()}").value
    shapes: dict[str, str] = {}
    for a in shape_opts or []:
        cls, sep, shp = a.partition("=")
        if not sep or not cls.strip():
            raise InputError(f"--shape must be CLASS=SHAPE, got {a!r}")
        shapes[cls.strip()] = parse_shape(shp.strip(), f"--shape {cls.strip()}")
    camera = CameraSetup(
        depth_scale=depth_scale,
        depth_invalid=depth_invalid,
        poses=read_trajectory(poses) if poses is not None else None,
        camera_height=camera_height,
        camera_pitch=math.radians(camera_pitch),
        max_depth=max_depth,
    )
    res = project_folder(
        frames,
        spec,
        intr,
        t,
        band,
        floor,
        model,  # type: ignore[arg-type]
        stride,
        resolution,
        every,
        max_frames,
        det,
        progress=True,
        color_intrinsics=Intrinsics.from_file(color_intrinsics) if color_intrinsics else None,
        color_from_depth=(
            read_matrix(color_from_depth, what="extrinsics") if color_from_depth else None
        ),
        masks=mask_src,
        camera=camera,
        params=parse_fusion_options(fusion_opts or []),
        actions=actions,
        shapes=shapes,
    )
    fusion = res.fusion
    out.mkdir(parents=True, exist_ok=True)
    obstacle = fusion.obstacle_int8()
    write_map(out / "semantic.yaml", obstacle, fusion.spec, mode="trinary")
    objs = fusion.objects()
    write_geojson(out / "objects.geojson", objs, fusion.spec)
    pic_base = base if base is not None else obstacle
    save_semantic_png(
        out / "semantic.png",
        fusion.spec,
        objs,
        pic_base,
        fusion.labels,
        fusion.class_names,
        title=f"{_scene_name(frames)}: {res.frames} frames",
    )
    stats = dict(res.stats, objects=len(objs))
    (out / "stats.json").write_text(json.dumps(stats, indent=1) + "\n", encoding="utf-8")
    typer.echo(
        f"{res.frames} frames, {res.points} points, floor at {res.floor:.3f} m, "
        f"{stats['observed_cells']} cells observed, {len(objs)} objects -> {out}"
    )
    if "consecutive_consistency" in stats:
        c = stats["consecutive_consistency"]
        typer.echo(
            f"consecutive frames agree within {c['median_m'] * 100:.1f} cm median, "
            f"{c['p90_m'] * 100:.1f} cm p90 ({c['pairs']} pairs)"
        )


def register(app: typer.Typer) -> None:
    """Add ``augmap semantic ...`` to the root command."""
    app.add_typer(semantic_app, name="semantic")


def _scene_name(folder: Path) -> str:
    p = folder.resolve()
    return p.parent.name if p.name == "frames" else p.name
