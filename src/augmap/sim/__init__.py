"""The simulated world with ground truth: rooms, sensors, agents and the ``augmap demo`` loop.

``world`` defines worlds (YAML) and their ground truth, ``sensors`` casts rays for the 2D LiDAR,
the RGB-D camera and the headset's spatial mesh, ``agents`` moves the robot, the wearer and the
pedestrians, ``scenarios`` holds the built-in worlds, and ``demo`` runs the whole loop.
"""
