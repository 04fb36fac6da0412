"""PointMaze: gymnasium-robotics' force-actuated ball (4-D state) on the project's maps.

Registered through the robot registry only (``ditree_envs/point/spec.py``); docs/robots.md walks
through what it took.
"""
