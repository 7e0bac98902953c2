"""Scale-out: robots and headsets as separate processes on one session, over Zenoh.

Modules (imported on use; ``import augmap.fleet`` is cheap):

- :mod:`augmap.fleet.wire`: the Zenoh keys, agent ids, the agent info document;
- :mod:`augmap.fleet.compose`: agent layers carried into the session frame and fused, with the
  agent that decided each cell;
- :mod:`augmap.fleet.agents`: ``augmap agent robot`` (SLAM on a log or bag) and ``augmap agent
  hmd`` (the virtual 3D LiDAR on a mesh and a head path), publishing layer changes and poses;
- :mod:`augmap.fleet.align`: map-to-map alignment of one robot's map against the session's,
  accepted only when verified;
- :mod:`augmap.fleet.hub`: the session side: every agent's layer, liveliness (stale agents),
  alignment, composition into the session, per-headset undo, the fleet status;
- :mod:`augmap.fleet.serve`: the hub started inside ``augmap serve --zenoh``.
"""
