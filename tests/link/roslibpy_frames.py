"""roslibpy's own frames for the protocol check (run as a script, twisted needs a process):
``python roslibpy_frames.py PORT`` advertises, publishes, subscribes and unsubscribes once."""

from __future__ import annotations

import sys
import time

import roslibpy

ros = roslibpy.Ros(host="127.0.0.1", port=int(sys.argv[1]), is_secure=False)
ros.run(timeout=20)
pub = roslibpy.Topic(ros, "/robot/pose", "geometry_msgs/msg/PoseStamped", latch=True)
pub.advertise()
pub.publish(roslibpy.Message({"header": {"frame_id": "map"}, "pose": {}}))
sub = roslibpy.Topic(ros, "/augmented_map", "nav_msgs/msg/OccupancyGrid")
sub.subscribe(lambda m: None)
time.sleep(1.0)
sub.unsubscribe()
pub.unadvertise()
time.sleep(0.5)
ros.terminate()
