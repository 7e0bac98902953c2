"""``augmap serve``: run the live session server (REST, /ws deltas, rosbridge v2, web UI)."""

from __future__ import annotations

import errno
import ipaddress
import os
import socket
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Optional

import typer

from augmap.errors import InputError
from augmap.merge.cli import (
    InflationRadiusOption,
    RobotRadiusOption,
    costmap_params,
)
from augmap.merge.costmap import DEFAULT_INFLATION_RADIUS, DEFAULT_ROBOT_RADIUS

if TYPE_CHECKING:
    from augmap.grid.mapio import MapFile
    from augmap.grid.spec import GridSpec
    from augmap.merge.costmap import CostmapParams
    from augmap.session import Session


def is_loopback(host: str) -> bool:
    """127.0.0.0/8, ::1 and localhost are loopback; anything else (0.0.0.0 included) is not."""
    if host in ("localhost", "localhost."):
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def describe_grid(spec: GridSpec) -> str:
    """A grid in one phrase: ``80 x 60 cells of 0.05 m, origin (-1, -0.5, 0)``."""
    ox, oy, yaw = spec.origin
    return (
        f"{spec.width} x {spec.height} cells of {spec.resolution:g} m, origin "
        f"({ox:g}, {oy:g}, {yaw:g})"
    )


def bind_listener(host: str, port: int, option: str = "--port") -> socket.socket:
    """A TCP socket bound to ``host:port`` (not yet listening), for the server to serve on.

    Raises:
        InputError: the port is in use (or cannot be bound), naming the option and address.
    """
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
    except socket.gaierror as e:
        raise InputError(f"--host {host}: not an address of this machine ({e.strerror})") from None
    family, kind, proto, _, addr = infos[0]
    sock = socket.socket(family, kind, proto)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as uvicorn does
    try:
        sock.bind(addr)
    except OSError as e:
        sock.close()
        where = f"[{host}]:{port}" if ":" in host else f"{host}:{port}"
        if e.errno == errno.EADDRINUSE:
            raise InputError(
                f"{option} {port}: {where} is already in use (another augmap serve or another "
                f"program listens there): stop it or give another {option}"
            ) from None
        raise InputError(f"{option} {port}: cannot listen on {where} ({e.strerror})") from None
    sock.set_inheritable(True)
    return sock


def check_port_free(host: str, port: int, option: str) -> None:
    """Refuse a port another program listens on (checked by binding it for a moment)."""
    bind_listener(host, port, option).close()


def register(app: typer.Typer) -> None:
    """Add ``augmap serve`` to the command line."""

    @app.command("serve")
    def serve(
        map_yaml: Annotated[
            Optional[Path],  # noqa: UP045 - typer needs Optional here
            typer.Option("--map", help="map_server YAML: the robot map to start from"),
        ] = None,
        db: Annotated[
            Optional[Path],  # noqa: UP045
            typer.Option("--db", help="session SQLite file (resumed if it exists)"),
        ] = None,
        rehome: Annotated[
            bool,
            typer.Option(
                "--rehome",
                help="resume a --db session on a different --map: its edits and objects move "
                "onto the new map (they keep their map-frame metres)",
            ),
        ] = False,
        host: Annotated[
            str, typer.Option(help="interface; non-loopback needs --token")
        ] = "127.0.0.1",
        port: Annotated[int, typer.Option(help="TCP port")] = 8765,
        token: Annotated[
            Optional[str],  # noqa: UP045
            typer.Option(help="token required for writes (or $AUGMAP_TOKEN)"),
        ] = None,
        size: Annotated[
            str, typer.Option(help="empty map WxH in metres when there is no --map/--db")
        ] = "20x20",
        resolution: Annotated[float, typer.Option(help="m/cell of an empty map")] = 0.05,
        policy: Annotated[str, typer.Option(help="merge policy of a new session")] = "default",
        robot_radius: RobotRadiusOption = DEFAULT_ROBOT_RADIUS,
        inflation_radius: InflationRadiusOption = DEFAULT_INFLATION_RADIUS,
        dialect: Annotated[
            str, typer.Option(help="rosbridge default dialect: ros2 or ros1")
        ] = "ros2",
        fragment_size: Annotated[
            Optional[int],  # noqa: UP045
            typer.Option(help="fragment rosbridge frames longer than this (roslib only)"),
        ] = None,
        sync: Annotated[
            str,
            typer.Option(
                help="SQLite durability: full (an acknowledged edit survives a power "
                "loss) or normal (survives a crash or kill -9; faster commits)"
            ),
        ] = "full",
        log_level: Annotated[str, typer.Option(help="uvicorn log level")] = "info",
        allow_origin: Annotated[
            Optional[list[str]],  # noqa: UP045
            typer.Option(
                "--allow-origin",
                help="a web page origin (http://host:port) allowed to write and open "
                "websockets besides the server's own pages; repeatable",
            ),
        ] = None,
        max_map_pixels: Annotated[
            int, typer.Option(help="largest robot map accepted from clients (pixels)")
        ] = 16_000_000,
        # -- Foxglove (augmap.viewer) --
        foxglove: Annotated[
            bool,
            typer.Option("--foxglove", help="start a Foxglove WebSocket server next to HTTP"),
        ] = False,
        foxglove_port: Annotated[int, typer.Option(help="Foxglove WebSocket port")] = 8766,
        foxglove_write: Annotated[
            bool,
            typer.Option(
                "--foxglove-write",
                help="accept edits, poses and the undo/redo/plan services from Foxglove "
                "clients (loopback only: the Foxglove protocol carries no credentials)",
            ),
        ] = False,
        record: Annotated[
            Optional[Path],  # noqa: UP045
            typer.Option(help="record the session as MCAP (opens in Foxglove)"),
        ] = None,
        # -- the robot link (augmap.link) --
        zenoh: Annotated[
            bool, typer.Option("--zenoh", help="join the robot's Zenoh network")
        ] = False,
        zenoh_mode: Annotated[str, typer.Option(help="Zenoh mode: peer or client")] = "peer",
        zenoh_connect: Annotated[
            Optional[list[str]],  # noqa: UP045
            typer.Option(help="Zenoh endpoint to connect to, e.g. tcp/10.0.0.5:7447 (repeat)"),
        ] = None,
        zenoh_listen: Annotated[
            Optional[list[str]],  # noqa: UP045
            typer.Option(help="Zenoh endpoint to listen on (repeat)"),
        ] = None,
        ros_keys: Annotated[str, typer.Option(help="Zenoh keys: bridge or rmw_zenoh")] = "bridge",
        domain_id: Annotated[int, typer.Option(help="ROS_DOMAIN_ID (rmw_zenoh keys)")] = 0,
        rosbridge_client: Annotated[
            Optional[str],  # noqa: UP045
            typer.Option(help="join the robot's rosbridge_server, ws://ROBOT:9090"),
        ] = None,
        scan_topic: Annotated[str, typer.Option(help="robot LaserScan topic")] = "/scan",
        odom_topic: Annotated[str, typer.Option(help="robot Odometry topic")] = "/odom",
        robot_map_topic: Annotated[
            Optional[str],  # noqa: UP045
            typer.Option(help="the robot's own SLAM map topic (with TF map->odom)"),
        ] = None,
        slam: Annotated[bool, typer.Option("--slam", help="run SLAM on the robot's scans")] = False,
        odom_frame: Annotated[str, typer.Option(help="robot odometry frame")] = "odom",
        base_frame: Annotated[str, typer.Option(help="robot base frame")] = "base_link",
        map_period: Annotated[float, typer.Option(help="live SLAM map period (s)")] = 1.0,
        link_stats: Annotated[
            Optional[Path],  # noqa: UP045
            typer.Option(help="write the link's counters and trajectory here on exit (JSON)"),
        ] = None,
    ) -> None:
        """Serve a live session: web editor at http://HOST:PORT/, rosbridge at ws://HOST:PORT/."""
        import uvicorn

        from augmap.server.app import ServerConfig, create_app
        from augmap.server.security import normalise_origin

        host = host.strip()
        if host.startswith("[") and host.endswith("]"):
            host = host[1:-1]  # [::1] -> ::1 (the URL spelling of an IPv6 address)
        tok = token if token is not None else os.environ.get("AUGMAP_TOKEN")
        if tok is not None and not tok.strip():
            raise InputError(
                "the token is empty or whitespace: give a real secret with --token "
                "(or AUGMAP_TOKEN), or none at all"
            )
        tok = tok or None
        origins = tuple(allow_origin or ())
        for o in origins:
            if normalise_origin(o) is None:
                raise InputError(
                    f"--allow-origin {o!r}: expected an origin like http://192.168.1.5:3000"
                )
        if max_map_pixels < 1:
            raise InputError(f"--max-map-pixels must be >= 1, got {max_map_pixels}")
        if not is_loopback(host) and not tok:
            raise InputError(
                f"--host {host} is not a loopback address: give --token (or set "
                "AUGMAP_TOKEN) so that writes need it"
            )
        if dialect not in ("ros1", "ros2"):
            raise InputError(f"--dialect must be ros1 or ros2, got {dialect!r}")
        if not 0 < port < 65536:
            raise InputError(f"--port must be in 1..65535, got {port}")
        if fragment_size is not None and fragment_size < 100:
            raise InputError(f"--fragment-size must be >= 100, got {fragment_size}")
        if sync.lower() not in ("full", "normal"):
            raise InputError(f"--sync must be full or normal, got {sync!r}")
        from augmap.link.ingest import Frames
        from augmap.link.serve import ServeLinkOptions, attach

        link = ServeLinkOptions(
            zenoh, zenoh_mode, tuple(zenoh_connect or ()), tuple(zenoh_listen or ()), ros_keys,
            domain_id, rosbridge_client, scan_topic, odom_topic, robot_map_topic, slam,
            Frames(odom_frame, base_frame), map_period, str(link_stats) if link_stats else None,
        )  # fmt: skip
        link.check()
        if foxglove_write and not foxglove:
            raise InputError("--foxglove-write needs --foxglove")
        if foxglove and not 0 < foxglove_port < 65536:
            raise InputError(f"--foxglove-port must be in 1..65535, got {foxglove_port}")
        if foxglove and foxglove_port == port:
            raise InputError(f"--foxglove-port {foxglove_port} is the HTTP --port too")
        if record is not None and record.suffix.lower() != ".mcap":
            raise InputError(f"--record {record}: the recording must be an .mcap file")
        if rehome and (map_yaml is None or db is None):
            raise InputError(
                "--rehome moves a --db session onto a new --map: give both (or leave out --rehome)"
            )
        params = costmap_params(robot_radius, inflation_radius)
        if foxglove:
            check_port_free(host, foxglove_port, "--foxglove-port")
        session = open_session(
            map_yaml,
            db,
            size,
            resolution,
            policy,
            params,
            sync.upper(),
            rehome=rehome,
            say=lambda line: typer.echo(f"augmap serve: {line}", err=True),
        )
        try:
            listener = bind_listener(host, port)
        except InputError:
            session.close()
            raise
        cfg = ServerConfig(
            token=tok,
            rosbridge_dialect=dialect,  # type: ignore[arg-type]
            fragment_size=fragment_size,
            allow_origins=origins,
            # on a public interface (token required) clients use any of the machine's names
            check_host=is_loopback(host),
            max_map_pixels=max_map_pixels,
        )
        app_ = attach(create_app(session, cfg), session, link)
        from augmap.fleet.serve import attach as attach_fleet

        app_ = attach_fleet(app_, session, link)  # agents (augmap agent ...) over the same Zenoh
        if foxglove or record is not None:
            from augmap.viewer.live import WithViewers, start_viewers

            inner = app_
            app_ = WithViewers(
                inner,
                lambda: start_viewers(
                    session,
                    foxglove,
                    host,
                    foxglove_port,
                    foxglove_write,
                    record,
                    hmd=inner.state.server.hmd,
                    scans=getattr(inner, "scan_listeners", None),
                ),
            )
        url_host = f"[{host}]" if ":" in host else host
        where = f"http://{url_host}:{port}/"
        typer.echo(
            f"augmap serve: {where} (rosbridge ws://{url_host}:{port}/, db {db or 'none'}, "
            f"version {session.version})",
            err=True,
        )
        if foxglove:
            typer.echo(f"augmap serve: Foxglove ws://{url_host}:{foxglove_port}", err=True)
        config = uvicorn.Config(
            app_,
            host=host,
            port=port,
            log_level=log_level,
            ws_max_size=64 * 1024 * 1024,
            ws_ping_interval=20.0,
            ws_ping_timeout=20.0,
            timeout_graceful_shutdown=3,
            # one frame goes to many clients: compressing it once per client costs
            # more CPU than the bandwidth it saves on a LAN
            ws_per_message_deflate=False,
        )
        # served on the socket bound above: the port was checked before the banner
        uv = uvicorn.Server(config)
        uv.run(sockets=[listener])
        if not uv.started:
            raise typer.Exit(3)


def _parse_size(size: str) -> tuple[float, float]:
    try:
        w, h = (float(v) for v in size.lower().split("x"))
    except ValueError:
        raise InputError(f"--size: expected WxH in metres like 20x15, got {size!r}") from None
    if not (0 < w <= 2000 and 0 < h <= 2000):
        raise InputError(f"--size: each side must be in (0, 2000] m, got {size!r}")
    return w, h


def open_session(
    map_yaml: Path | None,
    db: Path | None,
    size: str,
    resolution: float,
    policy: str,
    costmap: CostmapParams,
    synchronous: str = "FULL",
    rehome: bool = False,
    say: Callable[[str], None] | None = None,
) -> Session:
    """Resume ``db`` if it holds a session, else start one from ``map_yaml`` or an empty map.

    A ``--map`` given with an existing session must be the session's own robot map (same grid,
    same cells), else it is refused naming both grids: its edits were drawn on the map it has.
    With ``rehome`` the session moves onto the new map on purpose (edits and objects keep their
    map-frame metres and are drawn again on the new grid), and ``say`` tells what happened. A
    resumed session keeps its stored settings (``costmap`` applies to a new one).
    """
    from augmap.grid.mapio import read_map
    from augmap.grid.spec import GridSpec
    from augmap.session import Session

    m = read_map(map_yaml) if map_yaml is not None else None
    if db is not None and db.is_file() and db.stat().st_size > 0:
        s = Session.open(db, synchronous=synchronous)
        if m is not None and map_yaml is not None:
            try:
                resume_on_map(s, m, map_yaml, db, rehome, say)
            except BaseException:
                s.close()
                raise
        return s
    if rehome:
        raise InputError(f"--rehome: {db} holds no session yet (nothing to move onto --map)")
    if m is not None:
        spec = m.spec
    else:
        if not (0 < resolution <= 10):
            raise InputError(f"--resolution must be in (0, 10] m, got {resolution}")
        w, h = _parse_size(size)
        spec = GridSpec(resolution, round(w / resolution), round(h / resolution), (0.0, 0.0, 0.0))
    s = Session(
        spec,
        db=db,
        policy=policy,
        costmap=costmap,
        synchronous=synchronous,
    )
    if m is not None:
        s.set_robot_map(m.data, m.spec)
    return s


def resume_on_map(
    s: Session,
    m: MapFile,
    map_yaml: Path,
    db: Path,
    rehome: bool,
    say: Callable[[str], None] | None = None,
) -> None:
    """Check a resumed session against the ``--map`` given; move it there only with ``rehome``.

    Raises:
        InputError: the map is another grid, or other cells on the same grid, and ``rehome``
            is off (one sentence naming both grids and the way out).
    """
    import numpy as np

    old = s.spec
    n_edits = len(s.edits())
    robot = s.layer("robot")
    same_grid = m.spec == old
    n_diff = int(np.count_nonzero(robot != m.data)) if same_grid else -1
    if same_grid and n_diff == 0:
        return  # the session's own map: resumed as it is
    if not rehome:
        if not same_grid:
            raise InputError(
                f"--map {map_yaml} is another grid ({describe_grid(m.spec)}) than the session "
                f"in {db} ({describe_grid(old)}), whose {n_edits} edit(s) were drawn on its own "
                "map: give --rehome to move the session onto this map, leave out --map to "
                "resume it as it is, or give another --db"
            )
        raise InputError(
            f"--map {map_yaml} differs from the robot map of the session in {db} in {n_diff} of "
            f"{old.width * old.height} cells (same grid: {describe_grid(old)}), whose "
            f"{n_edits} edit(s) were drawn on its own map: give --rehome to put this map under "
            "them, leave out --map to resume the session as it is, or give another --db"
        )
    s.set_robot_map(m.data, m.spec)
    if say is None:
        return
    if same_grid:
        say(
            f"--rehome: the robot map of {db} replaced by {map_yaml} ({n_diff} cells changed, "
            f"same grid); {n_edits} edit(s) kept where they were"
        )
        return
    rec = {r.id: r for r in s.edit_records()}
    active = [r for r in rec.values() if r.active]
    off = 0
    for r in active:
        x0, y0, x1, y1 = r.edit.bbox()
        mx0, my0, mx1, my1 = s.spec.bbox()
        if x1 < mx0 or x0 > mx1 or y1 < my0 or y0 > my1:
            off += 1
    say(
        f"--rehome: the session in {db} moved from {describe_grid(old)} onto {map_yaml} "
        f"({describe_grid(s.spec)}); {n_edits} edit(s) kept in map-frame metres"
        + (f", {off} of them now outside the map (kept in the log, drawing nothing)" if off else "")
    )
