"""``augmap serve``: the live collaborative session over HTTP, websockets and rosbridge v2.

- :func:`augmap.server.app.create_app` (session, :class:`ServerConfig`) -> FastAPI app:
  REST API, ``/ws`` map deltas, rosbridge v2 on ``/rosbridge`` (and ``/``), the web UI;
- :class:`augmap.server.rosbridge.RosbridgeHub`: the protocol (topics, latching, throttling,
  services, png, fragments) independent of the session;
- :mod:`augmap.server.rosmsg`: ROS messages in rosbridge JSON, ROS 1 and ROS 2 dialects;
- :class:`augmap.server.ws.DeltaHub`: fan-out with bounded per-client queues.

Heavy imports (FastAPI, uvicorn) happen in the submodules, so ``import augmap.server`` is cheap.
"""
