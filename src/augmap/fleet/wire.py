"""What agents and the session say to each other over Zenoh: keys, ids and the info document.

Every agent is ``<kind>/<id>`` with ``kind`` ``robot`` or ``hmd`` and a ROS-name-like id. Its
data go on ROS 2 topics under ``/fleet/<kind>/<id>/`` (the keys zenoh-bridge-ros2dds uses, so a
ROS 2 graph behind a bridge sees them, and the payloads are ROS 2 CDR):

==========================================  =====================================  ===========
key                                         payload                                when
==========================================  =====================================  ===========
``fleet/<kind>/<id>/map``                   ``nav_msgs/OccupancyGrid``             grid change
``fleet/<kind>/<id>/map_updates``           ``map_msgs/OccupancyGridUpdate``       each change
``fleet/<kind>/<id>/pose``                  ``geometry_msgs/PoseStamped``          each pose
``fleet/<kind>/<id>/info``                  ``std_msgs/String`` (JSON, see below)  start
``fleet/hmd/<id>/marker``                   ``std_msgs/String`` (JSON)             sightings
==========================================  =====================================  ===========

Layers and poses are in the agent's own frame (``frame_id`` of the grid: the robot's map frame,
the headset's world frame); the session places them. ``info`` and ``map`` are also answered as
queryables (``fleet/<kind>/<id>/info`` and ``fleet/<kind>/<id>/snapshot``: the current full
layer), so a session that starts after an agent, or comes back, gets everything at once.

Liveliness: each agent declares the token ``fleet/alive/<kind>/<id>``; it disappears when the
agent's process ends or its link drops (Zenoh closes it with the session or the transport's
lease), which is how the session tells a dead agent.

The session answers ``fleet/session/status`` (JSON: every agent, its state and alignment) and
``fleet/session/undo/<kind>/<id>`` / ``fleet/session/clear/<kind>/<id>`` (undo the agent's last
layer change / drop its whole layer; the reply is the agent's status).

The info document (JSON object): ``kind``, ``id``, ``frame`` (the layer's frame),
``resolution``, ``host``, ``pid``, and optionally ``start_pose`` ``[x, y, yaw]`` (a robot's
map frame in the session frame, when known) or ``alignment`` ``[x, y, yaw]`` (a headset's world
frame in the session frame, when known).
"""

from __future__ import annotations

import json
import math
import re
from typing import Any

from augmap.errors import InputError

KINDS = ("robot", "hmd")
PREFIX = "fleet"
ALIVE = f"{PREFIX}/alive"
STATUS_KEY = f"{PREFIX}/session/status"
_ID_RE = re.compile(r"^[A-Za-z][A-Za-z0-9_]{0,63}$")
MAX_INFO_BYTES = 64 * 1024


def check_id(agent_id: str) -> str:
    """``agent_id`` if it is a valid agent id (a letter, then letters, digits, ``_``; <= 64)."""
    if not isinstance(agent_id, str) or not _ID_RE.match(agent_id):
        raise InputError(
            f"agent id must start with a letter and hold only letters, digits and _ "
            f"(at most 64), got {agent_id!r}"
        )
    return agent_id


def check_kind(kind: str) -> str:
    """``kind`` if it is ``robot`` or ``hmd``."""
    if kind not in KINDS:
        raise InputError(f"agent kind must be one of {', '.join(KINDS)}, got {kind!r}")
    return kind


def topic(kind: str, agent_id: str, leaf: str) -> str:
    """The ROS topic ``/fleet/<kind>/<id>/<leaf>``."""
    return f"/{PREFIX}/{check_kind(kind)}/{check_id(agent_id)}/{leaf}"


def key(kind: str, agent_id: str, leaf: str) -> str:
    """The Zenoh key of :func:`topic` (bridge keys: no leading slash)."""
    return topic(kind, agent_id, leaf).lstrip("/")


def alive_key(kind: str, agent_id: str) -> str:
    """The agent's liveliness token."""
    return f"{ALIVE}/{check_kind(kind)}/{check_id(agent_id)}"


def parse_agent_key(k: str, leaf: str | None = None) -> tuple[str, str, str]:
    """(kind, id, leaf) of ``fleet/<kind>/<id>/<leaf>`` or ``fleet/alive/<kind>/<id>``."""
    parts = str(k).split("/")
    if len(parts) == 4 and parts[0] == PREFIX and parts[1] == "alive":
        return check_kind(parts[2]), check_id(parts[3]), "alive"
    if len(parts) != 4 or parts[0] != PREFIX:
        raise InputError(f"not a fleet key: {k!r}")
    kind, aid, lf = check_kind(parts[1]), check_id(parts[2]), parts[3]
    if leaf is not None and lf != leaf:
        raise InputError(f"fleet key {k!r}: expected .../{leaf}")
    return kind, aid, lf


def _pose3(v: Any, where: str) -> list[float]:
    if not isinstance(v, list) or len(v) != 3:
        raise InputError(f"{where}: expected [x, y, yaw], got {v!r}")
    out = []
    for i, x in enumerate(v):
        if isinstance(x, bool) or not isinstance(x, int | float) or not math.isfinite(x):
            raise InputError(f"{where}[{i}]: expected a finite number, got {x!r}")
        out.append(float(x))
    return out


def parse_info(text: str, where: str = "agent info") -> dict[str, Any]:
    """The info document, checked (raises InputError naming the field)."""
    if len(text) > MAX_INFO_BYTES:
        raise InputError(f"{where}: {len(text)} bytes, at most {MAX_INFO_BYTES}")
    try:
        d = json.loads(text)
    except (ValueError, RecursionError) as e:
        raise InputError(f"{where}: not JSON: {e}") from None
    if not isinstance(d, dict):
        raise InputError(f"{where}: expected a JSON object, got {type(d).__name__}")
    check_kind(d.get("kind"))  # type: ignore[arg-type]
    check_id(d.get("id"))  # type: ignore[arg-type]
    for f in ("start_pose", "alignment"):
        if d.get(f) is not None:
            d[f] = _pose3(d[f], f"{where}: field '{f}'")
    if d.get("kind") != "robot" and d.get("start_pose") is not None:
        raise InputError(f"{where}: field 'start_pose' is for robots")
    if d.get("kind") != "hmd" and d.get("alignment") is not None:
        raise InputError(f"{where}: field 'alignment' is for headsets")
    return d


def parse_pose_arg(text: str, option: str) -> list[float]:
    """``X,Y,YAW`` (metres, degrees) from the command line as [x, y, yaw (rad)]."""
    try:
        vals = [float(v) for v in text.split(",")]
    except ValueError:
        vals = []
    if len(vals) != 3 or not all(math.isfinite(v) for v in vals):
        raise InputError(f"{option}: expected X,Y,YAW_DEG like 1.5,-2,90, got {text!r}")
    return [vals[0], vals[1], math.radians(vals[2])]
