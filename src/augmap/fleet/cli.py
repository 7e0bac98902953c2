"""``augmap agent robot`` and ``augmap agent hmd``: one robot's SLAM or one headset's virtual
3D LiDAR as its own process, publishing over Zenoh to ``augmap serve --zenoh``."""

from __future__ import annotations

import contextlib
import json
import sys
import threading
import time
from pathlib import Path
from typing import Annotated, Any, Optional

import typer

from augmap.errors import InputError

agent_app = typer.Typer(
    help="Agents on any machine: a robot's SLAM or a headset's virtual LiDAR, over Zenoh.",
    no_args_is_help=True,
)

Endpoints = Annotated[
    Optional[list[str]],  # noqa: UP045 - typer needs Optional here
    typer.Option("--zenoh-connect", help="Zenoh endpoint of the session, tcp/HOST:PORT (repeat)"),
]
Listen = Annotated[
    Optional[list[str]],  # noqa: UP045
    typer.Option("--zenoh-listen", help="Zenoh endpoint to listen on (repeat)"),
]
Hold = Annotated[
    Optional[float],  # noqa: UP045
    typer.Option(
        "--hold",
        help="stay up this many seconds after the input ends (the session keeps the agent "
        "live); -1 = until interrupted; default: leave at once",
    ),
]


def _options(connect: list[str] | None, listen: list[str] | None, node: str) -> Any:
    from augmap.link.zenoh_link import ZenohOptions

    o = ZenohOptions(
        connect=tuple(connect or ()), listen=tuple(listen or ()), keys="bridge", node_name=node
    )
    o.check()
    return o


def _progress(quiet: bool, name: str) -> Any:
    tty = sys.stderr.isatty()
    last = [0.0]

    def show(text: str) -> None:
        now = time.monotonic()
        if quiet or now - last[0] < (0.2 if tty else 5.0):
            return
        last[0] = now
        print(f"{name}: {text}", end="\r" if tty else "\n", file=sys.stderr, flush=True)

    return show


def _hold(seconds: float | None) -> None:
    if seconds is None:
        return
    stop = threading.Event()
    with contextlib.suppress(KeyboardInterrupt):
        stop.wait(None if seconds < 0 else seconds)


@agent_app.command("robot")
def robot(
    agent_id: Annotated[str, typer.Option("--id", help="robot id (letters, digits, _)")],
    bag: Annotated[
        Optional[Path],  # noqa: UP045
        typer.Option("--bag", help="CARMEN log or ROS 1/2 bag to map (else live topics)"),
    ] = None,
    zenoh_connect: Endpoints = None,
    zenoh_listen: Listen = None,
    rate: Annotated[float, typer.Option(help="log-time speed-up; 0 = as fast as possible")] = 1.0,
    scans: Annotated[
        Optional[str],  # noqa: UP045
        typer.Option(help="only scans FIRST:LAST of the log (0-based, LAST excluded)"),
    ] = None,
    start_pose: Annotated[
        Optional[str],  # noqa: UP045
        typer.Option(help="the robot's map frame in the session frame: X,Y,YAW_DEG"),
    ] = None,
    map_period: Annotated[float, typer.Option(help="seconds between map updates")] = 1.0,
    resolution: Annotated[
        Optional[float],  # noqa: UP045
        typer.Option(help="map cell size (m); default the SLAM config's"),
    ] = None,
    scan_topic: Annotated[str, typer.Option(help="live LaserScan topic")] = "/scan",
    odom_topic: Annotated[str, typer.Option(help="live Odometry topic")] = "/odom",
    hold: Hold = None,
    quiet: Annotated[bool, typer.Option("--quiet", help="no progress lines")] = False,
) -> None:
    """Run SLAM for one robot and publish its map changes and pose."""
    from augmap.fleet import wire
    from augmap.fleet.agents import AgentLink, RobotAgent, live_robot

    wire.check_id(agent_id)
    if rate < 0:
        raise InputError(f"--rate must be >= 0, got {rate}")
    if not 0.05 <= map_period <= 60:
        raise InputError(f"--map-period must be in [0.05, 60] s, got {map_period}")
    info: dict[str, Any] = {"frame": f"{agent_id}/map"}
    if start_pose is not None:
        info["start_pose"] = wire.parse_pose_arg(start_pose, "--start-pose")
    opts = _options(zenoh_connect, zenoh_listen, f"augmap_robot_{agent_id}")
    records: list[Any] = []
    if bag is not None:
        from augmap.slam.run import load_scans

        records = load_scans(bag).scans
        if scans is not None:
            records = records[_span(scans, len(records))]
        if not records:
            raise InputError(f"{bag}: no scans to map (--scans {scans})")
    link = AgentLink("robot", agent_id, opts, info)
    show = _progress(quiet, f"robot {agent_id}")
    try:
        if bag is not None:
            agent = RobotAgent(link, records, rate, map_period, resolution=resolution)
            agent.run(show)
            out = {"id": agent_id, "scans": agent.processed, "renders": agent.renders}
        else:
            out = live_robot(link, scan_topic, odom_topic, map_period, resolution, show)
        out["published"] = link.layer.counts
        typer.echo(json.dumps(out))
        _hold(hold)
    finally:
        link.close()


def _span(text: str, n: int) -> slice:
    try:
        a, b = (int(v) if v else None for v in text.split(":"))
    except ValueError:
        raise InputError(f"--scans: expected FIRST:LAST like 0:1500, got {text!r}") from None
    return slice(a, b if b is not None else n)


@agent_app.command("hmd")
def hmd(
    agent_id: Annotated[str, typer.Option("--id", help="headset id (letters, digits, _)")],
    mesh_path: Annotated[Path, typer.Option("--mesh", help="OBJ, PLY, GLB/GLTF or STL")],
    poses: Annotated[
        Path, typer.Option("--poses", help="head poses: TUM file, folder or .zip of *.pose.txt")
    ],
    zenoh_connect: Endpoints = None,
    zenoh_listen: Listen = None,
    rate: Annotated[float, typer.Option(help="sweeps per second; 0 = as fast as possible")] = 30,
    every: Annotated[int, typer.Option(help="use every N-th pose")] = 1,
    up: Annotated[str, typer.Option(help="mesh up axis: x, y, z, -x, -y, -z")] = "z",
    left_handed: Annotated[bool, typer.Option("--left-handed", help="mirror Z (Unity)")] = False,
    transform: Annotated[
        Optional[Path],  # noqa: UP045
        typer.Option(help="4x4 mesh -> headset world matrix file (instead of --up)"),
    ] = None,
    pose_frame: Annotated[
        str, typer.Option(help="head (x forward, z up) | optical (z forward, y down)")
    ] = "head",
    resolution: Annotated[float, typer.Option(help="layer cell size (m)")] = 0.05,
    band: Annotated[
        tuple[float, float], typer.Option(help="obstacle band ZMIN ZMAX above the floor (m)")
    ] = (0.05, 1.8),
    max_distance: Annotated[float, typer.Option(help="max horizontal ray distance (m)")] = 5.0,
    alignment: Annotated[
        Optional[str],  # noqa: UP045
        typer.Option(help="the headset's world frame in the session frame: X,Y,YAW_DEG"),
    ] = None,
    update_period: Annotated[float, typer.Option(help="seconds between layer updates")] = 0.1,
    backend: Annotated[str, typer.Option(help="ray engine: auto | embree | numpy")] = "auto",
    hold: Hold = None,
    quiet: Annotated[bool, typer.Option("--quiet", help="no progress lines")] = False,
) -> None:
    """Run the virtual 3D LiDAR for one headset and publish its layer changes and pose."""
    from augmap.fleet import wire
    from augmap.fleet.agents import AgentLink, HmdAgent
    from augmap.hmd.mesh import load_mesh_with_report
    from augmap.hmd.poses import read_poses, transform_poses
    from augmap.hmd.project import grid_for_mesh
    from augmap.hmd.sensor import HmdSensorConfig, optical_to_head

    wire.check_id(agent_id)
    if pose_frame not in ("head", "optical"):
        raise InputError(f"--pose-frame must be head or optical, got {pose_frame!r}")
    if every < 1:
        raise InputError(f"--every must be >= 1, got {every}")
    if rate < 0:
        raise InputError(f"--rate must be >= 0, got {rate}")
    info: dict[str, Any] = {"frame": f"{agent_id}/world", "resolution": resolution}
    if alignment is not None:
        info["alignment"] = wire.parse_pose_arg(alignment, "--alignment")
    opts = _options(zenoh_connect, zenoh_listen, f"augmap_hmd_{agent_id}")
    mesh, report = load_mesh_with_report(
        mesh_path, up=up, left_handed=left_handed, transform=transform
    )
    series = read_poses(poses).every(every)
    if len(series) == 0:
        raise InputError(f"{poses}: no usable poses")
    import numpy as np

    heads = transform_poses(np.asarray(report.transform, dtype=np.float64), series.poses)
    if pose_frame == "optical":
        heads = optical_to_head(heads)
    g = grid_for_mesh(mesh, resolution)
    from augmap.grid.spec import GridSpec

    spec = GridSpec(g.resolution, g.width, g.height, g.origin, f"{agent_id}/world")
    cfg = HmdSensorConfig(z_min=band[0], z_max=band[1], max_distance=max_distance)
    link = AgentLink("hmd", agent_id, opts, info)
    try:
        agent = HmdAgent(link, mesh, heads, spec, cfg, rate, update_period, backend)
        agent.run(_progress(quiet, f"hmd {agent_id}"))
        typer.echo(
            json.dumps(
                {
                    "id": agent_id,
                    "sweeps": agent.sweeps,
                    "busy_s": round(agent.busy_s, 3),
                    "published": link.layer.counts,
                }
            )
        )
        _hold(hold)
    finally:
        link.close()


def register(app: typer.Typer) -> None:
    """Add ``augmap agent ...`` to the root command."""
    app.add_typer(agent_app, name="agent")
