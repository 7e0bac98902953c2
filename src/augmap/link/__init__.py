"""The live robot link: ROS 2 messages and type hashes, Zenoh and rosbridge transports, TF,
scan/odometry ingestion, online SLAM and the session's outputs into the ROS graph.

Modules (imported on use; ``import augmap.link`` is cheap):

- :mod:`augmap.link.typehash`: RIHS01 type hashes from rosbags' message definitions;
- :mod:`augmap.link.msgs`: the typestore (with ``map_msgs`` and ``nav2_msgs`` types), CDR
  builders and parsers;
- :mod:`augmap.link.zenoh_link`: Zenoh sessions, ``bridge`` / ``rmw_zenoh`` keys, latched
  topics, rmw_zenoh liveliness tokens;
- :mod:`augmap.link.tf`, :mod:`augmap.link.ingest`: the TF buffer and the scan buffer;
- :mod:`augmap.link.live`: online SLAM and the robot map renderer;
- :mod:`augmap.link.service`: the link service ``augmap serve --zenoh`` runs;
- :mod:`augmap.link.replay`: ``augmap replay``.
"""
