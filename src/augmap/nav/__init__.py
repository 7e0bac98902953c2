"""Navigation on the augmented costmap.

- :mod:`augmap.nav.astar`: A* on nav2-valued costmaps (numba), line-of-sight smoothing.
- :mod:`augmap.nav.fuzzy`: the fuzzy reactive avoidance controller (wheel-speed changes).
- :mod:`augmap.nav.tracking`: people as moving obstacles: pixel motion -> velocity, Kalman tracks.
- :mod:`augmap.nav.replan`: predicted people -> dynamic layer; slow / pause / replan decisions.

Modules are imported on use (numba compiles on first call).
"""
