"""Navigation: an A* plan on the live costmap (keep-out zones are lethal in it)."""

from __future__ import annotations

import math
from typing import Any

from fastapi import APIRouter, Request

from augmap.server import explain, frames
from augmap.server.bodies import BoundedRoute, PlanBody
from augmap.server.errors import ApiError
from augmap.server.state import server

router = APIRouter(route_class=BoundedRoute, tags=["nav"])


@router.post("/api/plan")
async def post_plan(request: Request, body: PlanBody) -> dict[str, Any]:
    """An A* path on the current costmap from ``start`` (default: the robot) to ``goal``; it
    goes around keep-out zones, and a start or goal inside one is refused (409) naming it."""
    st = server(request)
    for name, p in (("goal", body.goal), ("start", body.start)):
        if p is not None and not all(math.isfinite(v) for v in p):
            raise ApiError(422, f"field '{name}': coordinates must be finite, got {list(p)}")
    start = body.start
    if start is None:
        rp = st.runner.robot_pose
        if rp is None:
            raise ApiError(
                409, "plan: no robot pose yet: give 'start' [x, y], or set the robot's pose"
            )
        start = (rp["x"], rp["y"])
    s, goal = st.session, body.goal

    def run() -> dict[str, Any]:
        from augmap.nav.astar import NoPathError, plan

        try:
            # the session's costmap holds the keep-out zones as lethal cells
            path = plan(s.costmap(), s.spec, start, goal, smooth=True)
        except NoPathError as e:
            if e.reason in ("start_blocked", "goal_blocked"):
                name = e.reason.split("_")[0]
                at = start if name == "start" else goal
                why = explain.blocked_reason(s, name, at[0], at[1])
                if why is not None:
                    raise ApiError(409, f"plan: {why}") from None
            raise ApiError(409, f"plan: {e}") from None
        d = path.to_dict()
        return {
            "path": d["points"],
            "length_m": d["length_m"],
            "cost": d["cost"],
            "version": int(s.version),
        }

    out = await st.runner.call(run)
    st.deltas.broadcast(frames.path_frame(out["version"], out["path"]))
    return out
