"""``augmap replay``: publish a bag's topics live over Zenoh or to a rosbridge server."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated, Optional

import typer

from augmap.errors import InputError


def replay(
    bag: Annotated[Path, typer.Argument(help="ROS 1 .bag, or ROS 2 bag folder / .db3 / .mcap")],
    zenoh_connect: Annotated[
        Optional[list[str]],  # noqa: UP045 - typer needs Optional here
        typer.Option(help="Zenoh endpoint of the session, e.g. tcp/127.0.0.1:7447 (repeat)"),
    ] = None,
    zenoh_listen: Annotated[
        Optional[list[str]],  # noqa: UP045
        typer.Option(help="Zenoh endpoint to listen on (repeat)"),
    ] = None,
    ros_keys: Annotated[str, typer.Option(help="Zenoh keys: bridge or rmw_zenoh")] = "bridge",
    domain_id: Annotated[int, typer.Option(help="ROS_DOMAIN_ID (rmw_zenoh keys)")] = 0,
    rosbridge: Annotated[
        Optional[str],  # noqa: UP045
        typer.Option(help="publish to a rosbridge server instead, ws://HOST:PORT"),
    ] = None,
    rate: Annotated[float, typer.Option(help="bag-time speed-up; 0 = as fast as possible")] = 1.0,
    topic: Annotated[
        Optional[list[str]],  # noqa: UP045
        typer.Option("--topic", help="replay only this topic (repeat); default all"),
    ] = None,
    max_messages: Annotated[
        Optional[int],  # noqa: UP045
        typer.Option(help="stop after N messages"),
    ] = None,
    wait: Annotated[
        float, typer.Option(help="seconds to wait for a subscriber on every topic")
    ] = 30.0,
    delay: Annotated[float, typer.Option(help="seconds to wait after that")] = 0.5,
    quiet: Annotated[bool, typer.Option("--quiet", help="no progress line")] = False,
) -> None:
    """Publish a bag's messages live, in bag time divided by --rate (scans, odometry, TF, maps)."""
    import itertools

    from augmap.link.replay import Sender, ZenohSender, bag_messages, bag_topics
    from augmap.link.replay import replay as run

    if rate < 0:
        raise InputError(f"--rate must be >= 0, got {rate}")
    if rosbridge and (zenoh_connect or zenoh_listen):
        raise InputError("choose one: --zenoh-connect/--zenoh-listen or --rosbridge")
    sender: Sender
    if rosbridge:
        from augmap.link.rosbridge_client import RosbridgeSender

        sender = RosbridgeSender(rosbridge)
    else:
        from augmap.link.zenoh_link import ZenohLink, ZenohOptions

        opts = ZenohOptions(
            connect=tuple(zenoh_connect or ()),
            listen=tuple(zenoh_listen or ()),
            keys=ros_keys,
            domain_id=domain_id,
            node_name="augmap_replay",
        )
        sender = ZenohSender(ZenohLink(opts))
    wanted = set(topic) if topic else None
    if wait > 0:
        missing = sender.wait_subscribers(bag_topics(bag, wanted), wait)
        if missing:
            print(
                f"replay: no subscriber after {wait:g} s on {', '.join(missing)}", file=sys.stderr
            )
    msgs = bag_messages(bag, wanted)
    if max_messages is not None:
        msgs = itertools.islice(msgs, max_messages)
    tty = sys.stderr.isatty()
    last = [0.0]

    def progress(n: int, bag_t: float) -> None:
        if quiet:
            return
        import time

        now = time.monotonic()
        if now - last[0] < (0.2 if tty else 5.0):
            return
        last[0] = now
        end = "\r" if tty else "\n"
        print(f"replay: {n} messages, bag time {bag_t:8.1f} s", end=end, file=sys.stderr)

    try:
        st = run(msgs, sender, rate, progress, start_delay=delay)
    finally:
        sender.close()
    if tty and not quiet:
        print(file=sys.stderr)
    typer.echo(
        json.dumps(
            {
                "messages": st.messages,
                "per_topic": st.per_topic,
                "wall_s": round(st.wall_s, 3),
                "bag_s": round(st.bag_s, 3),
                "max_lag_s": round(st.max_lag_s, 4),
            }
        )
    )


def register(app: typer.Typer) -> None:
    app.command("replay")(replay)
