"""MuJoCo's ant on the maze maps: robot model (dynamics, torso disc, local map) and the AntMaze env.

Nothing here is imported by ``import ditree_envs``; the AntMaze ids use string entry points, so
MuJoCo and gymnasium-robotics load only when an ant is actually used.

MuJoCo reads ``MUJOCO_GL`` once, when it is first imported. On a Linux machine without a display
the default (GLFW) cannot render offscreen, so unless the user chose a backend this package picks
EGL, which works headless (software Mesa is enough). Set ``MUJOCO_GL`` yourself to override.
"""

from __future__ import annotations

import os
import sys

if (sys.platform.startswith("linux") and "MUJOCO_GL" not in os.environ
        and not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY")):
    os.environ["MUJOCO_GL"] = "egl"
