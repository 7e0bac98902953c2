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
) -> None:
    """Project a 7-Scenes style frame folder into a map: obstacle evidence in the band (and,
    with --onnx, fused objects). Writes semantic.yaml/.pgm, objects.geojson, semantic.png and
    stats.json in OUT."""
    from augmap.errors import InputError
    from augmap.grid.mapio import read_map, write_map
    from augmap.semantic.camera import Intrinsics
    from augmap.semantic.export import save_semantic_png, write_geojson
    from augmap.semantic.frames import project_folder, read_matrix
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
    intr = Intrinsics.from_file(intrinsics) if intrinsics is not None else None
    t = read_matrix(transform, what="transform") if transform is not None else None
    det = None
    if onnx is not None:
        from augmap.semantic.detectors import OnnxSegmentationDetector

        det = OnnxSegmentationDetector(onnx)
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
