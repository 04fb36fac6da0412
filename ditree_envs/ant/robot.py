"""The ant as a :class:`~ditree_envs.problem.Robot`: MuJoCo dynamics, torso disc, local map.

State (29-D, the D4RL / Minari AntMaze layout): ``qpos`` (15) = torso x, y, z, quaternion
(w, x, y, z), 8 hinge angles; then ``qvel`` (14) = torso linear (3) and angular (3) velocity,
8 hinge velocities. ``state[:2]`` is the env's ``achieved_goal`` and ``state[2:]`` its
27-D ``observation``. Action (8-D): hinge torques in [-1, 1] (gear 150), held for 5 MuJoCo steps
of 0.01 s, so one step is 0.05 s.

Dynamics are MuJoCo itself, through :func:`mujoco.rollout.rollout` on a private model built from
the same ``ant.xml`` that gymnasium-robotics' AntMaze (v5) loads, with one change made to every
ant model of the project (:func:`configure_model`, the env's included): the constraint solver's
warm start is disabled. With it, a step depends on the previous step's accelerations, which the
29-D state does not hold, so a path planned edge by edge (each edge simulated from its start
state) drifts from the same actions executed in one go: 1e-12 after one split, enough for a
100 m tree path to end in a wall when re-simulated. Without it the dynamics are a function of
the 29-D state: splitting a rollout anywhere gives the same states bit for bit (and a step is
slightly cheaper). So an action sequence replays bit for bit in the env and in one
``propagate`` call, however the planner built it.

Walls: ``AntRobot()`` simulates the ant on the open floor, ``AntRobot(maze)`` in the maze world
of the env, walls included as MuJoCo boxes. The two agree bit for bit until the ant touches a
wall. The legs stay within about 1.19 m of the torso centre after the first 0.1 s (1.211 m in the
start pose, whose ankles lie outside their joint limits), against the 1.2 m torso disc that the
collision check uses, so the margin is about a centimetre, less than MuJoCo's 0.02 m contact
margin: the validator replays every ant solution in the maze world and rejects any wall contact
(docs/ant.md, "Leg reach against the torso disc"). Walls
cost a lot with the ant's RK4 integrator (one ``mj_step`` grows with the number of geoms: 1.7x
slower on the 7x13 Race map, 2.5x on the 31x31 Huge map), so planners use the open-floor model
and the maze-world model is there for checks that want physical walls.
"""

from __future__ import annotations

import contextlib
import importlib
import io
import os
import sys
from functools import lru_cache
from pathlib import Path

import mujoco
import numpy as np
from mujoco import rollout as mj_rollout

from ..collision import DiscChecker
from ..local_map import LocalMapSampler, to_heading_frame
from ..maze import Maze
from ..problem import check_batch

NQ = 15
NV = 14
STATE_DIM = NQ + NV
ACTION_DIM = 8
FRAME_SKIP = 5          # MuJoCo steps per env step
TIMESTEP = 0.01         # s, ant.xml
DT = FRAME_SKIP * TIMESTEP
CELL_SIZE = 4.0         # m; gymnasium-robotics' maze_size_scaling for the ant (fixed in v5)
MAZE_HEIGHT = 0.5       # wall height in cells (2 m)
START_Z = 0.75          # m, the torso height of ant.xml's initial pose
TORSO_RADIUS = 1.2      # m, the collision disc of the paper's ant planner (FACTS §3)
GOAL_TOLERANCE = 1.8    # m, 0.45 cells: the paper's ant planner (FACTS §3)
LOCAL_MAP_SIZE = 16     # samples per side
LOCAL_MAP_SCALE = 1.0   # m per sample: a 16 m window, world-aligned, in training and planning

ACTION_LOW = -np.ones(ACTION_DIM)
ACTION_HIGH = np.ones(ACTION_DIM)
QPOS = slice(0, NQ)
QVEL = slice(NQ, STATE_DIM)

_GR_NOTICE = "environment's reward functions were updated"


def import_gymnasium_robotics(module: str = ""):
    """Import gymnasium-robotics (or its submodule ``module``, e.g. ``"envs.maze.maze_v4"``)
    without the notice about the Adroit envs that the package prints when first imported."""
    if "gymnasium_robotics" not in sys.modules:
        buf = io.StringIO()
        with contextlib.redirect_stderr(buf):
            importlib.import_module("gymnasium_robotics")
        rest = [line for line in buf.getvalue().splitlines() if _GR_NOTICE not in line]
        if rest:
            print("\n".join(rest), file=sys.stderr)
    return importlib.import_module("gymnasium_robotics" + (f".{module}" if module else ""))


def ant_xml_path() -> str:
    """Gymnasium's ``ant.xml``, the file gymnasium-robotics' AntMaze v5 builds its maze around."""
    from gymnasium.envs.mujoco import ant_v5

    return str(Path(ant_v5.__file__).parent / "assets" / "ant.xml")


def check_ant_maze(maze: Maze) -> None:
    if maze.cell_size != CELL_SIZE:
        raise ValueError(f"the ant needs a maze with {CELL_SIZE} m cells, got {maze.cell_size} m; "
                         f"use scenario.maze(cell_size={CELL_SIZE}) or maze.scaled({CELL_SIZE})")


def maze_world_xml(maze: Maze) -> str:
    """The MJCF of gymnasium-robotics' AntMaze world for ``maze`` (walls as 4 x 4 x 2 m boxes)."""
    check_ant_maze(maze)
    gr_maze = import_gymnasium_robotics("envs.maze.maze_v4").Maze
    _, path = gr_maze.make_maze(ant_xml_path(), maze.grid.tolist(), CELL_SIZE, MAZE_HEIGHT)
    try:
        return Path(path).read_text()
    finally:
        with contextlib.suppress(OSError):
            os.remove(path)  # gymnasium-robotics leaves it in the temp folder


@lru_cache(maxsize=1)
def _open_floor_xml() -> str:
    return Path(ant_xml_path()).read_text()


@lru_cache(maxsize=64)
def _checker(maze: Maze) -> DiscChecker:
    check_ant_maze(maze)
    return DiscChecker(maze, TORSO_RADIUS)


@lru_cache(maxsize=64)
def _sampler(maze: Maze) -> LocalMapSampler:
    return LocalMapSampler(maze, LOCAL_MAP_SIZE, LOCAL_MAP_SCALE)


def configure_model(model: mujoco.MjModel) -> mujoco.MjModel:
    """Disable the solver warm start (see the module docstring), in place; returns the model."""
    model.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_WARMSTART)
    return model


class _Simulator:
    """A compiled model with its own MjData (one per thread) and the rollout call."""

    def __init__(self, xml: str, nthread: int):
        self.model = configure_model(mujoco.MjModel.from_xml_string(xml))
        m = self.model
        if (m.nq, m.nv, m.nu, m.na) != (NQ, NV, ACTION_DIM, 0) or m.opt.timestep != TIMESTEP:
            raise RuntimeError(f"unexpected ant model: nq={m.nq} nv={m.nv} nu={m.nu} na={m.na} "
                               f"timestep={m.opt.timestep}")
        self.nfull = mujoco.mj_stateSize(m, mujoco.mjtState.mjSTATE_FULLPHYSICS)
        if self.nfull != 1 + NQ + NV:  # time, qpos, qvel and nothing else
            raise RuntimeError(f"unexpected FULLPHYSICS state size {self.nfull}")
        self.datas = [mujoco.MjData(m) for _ in range(max(1, nthread))]
        self.pool = mj_rollout.Rollout(nthread=nthread) if nthread > 0 else None

    def rollout(self, init: np.ndarray, ctrl: np.ndarray) -> np.ndarray:
        if self.pool is not None:
            state, _ = self.pool.rollout(self.model, self.datas, init, ctrl)
        else:
            state, _ = mj_rollout.rollout(self.model, self.datas[0], init, ctrl)
        return state


def _check_shapes(states: np.ndarray, actions: np.ndarray) -> None:
    check_batch(states, actions, STATE_DIM, ACTION_DIM)


class AntRobot:
    """Gymnasium's ant (gymnasium-robotics AntMaze v5) on 4 m cells.

    Args:
        maze: ``None`` simulates the ant on the open floor (the default for planning, see the
            module docstring); a maze simulates it among that maze's walls, as the env does.
        nthread: MuJoCo rollout threads for batched propagation; 0 runs on the calling thread.

    Not thread-safe: one instance owns its MuJoCo data. It pickles (the model is rebuilt on
    first use), so worker processes can each get a copy.
    """

    name = "ant"
    state_dim = STATE_DIM
    action_dim = ACTION_DIM
    dt = DT
    action_low = ACTION_LOW
    action_high = ACTION_HIGH
    goal_tolerance = GOAL_TOLERANCE
    local_map_size = LOCAL_MAP_SIZE
    local_map_scale = LOCAL_MAP_SCALE
    cell_size = CELL_SIZE
    torso_radius = TORSO_RADIUS

    def __init__(self, maze: Maze | None = None, nthread: int = 0):
        if maze is not None:
            check_ant_maze(maze)
        if nthread < 0:
            raise ValueError(f"nthread must be >= 0, got {nthread}")
        self.maze = maze
        self.nthread = int(nthread)
        self._sim: _Simulator | None = None

    @property
    def wall_contacts(self) -> bool:
        """Whether propagation simulates the maze walls (True when built with a maze)."""
        return self.maze is not None

    def __getstate__(self) -> dict:
        return {"maze": self.maze, "nthread": self.nthread}

    def __setstate__(self, state: dict) -> None:
        self.__init__(state["maze"], state["nthread"])

    def __repr__(self) -> str:
        where = f"maze {self.maze.name!r}" if self.maze is not None else "open floor"
        return f"AntRobot({where}, nthread={self.nthread})"

    @property
    def model(self) -> mujoco.MjModel:
        """The MuJoCo model propagation runs on."""
        return self._simulator().model

    def _simulator(self) -> _Simulator:
        if self._sim is None:
            xml = maze_world_xml(self.maze) if self.maze is not None else _open_floor_xml()
            self._sim = _Simulator(xml, self.nthread)
        return self._sim

    # --- dynamics -------------------------------------------------------------------------
    def propagate(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """``states[B, 29], actions[B, T, 8] -> states[B, T+1, 29]``; row 0 is the input.

        Stateless and deterministic. Actions outside [-1, 1] are clamped by MuJoCo (the
        actuators are ``ctrllimited``). Should MuJoCo find the simulation diverging, it resets
        it; the states from that step on are returned as NaN, which :meth:`in_collision` rejects.
        """
        states = np.asarray(states, dtype=np.float64)
        actions = np.asarray(actions, dtype=np.float64)
        _check_shapes(states, actions)
        B, T, _ = actions.shape
        out = np.empty((B, T + 1, STATE_DIM))
        out[:, 0] = states
        if B == 0 or T == 0:
            return out
        sim = self._simulator()
        init = np.zeros((B, sim.nfull))
        init[:, 1:] = states  # time 0, qpos, qvel
        ctrl = np.repeat(actions, FRAME_SKIP, axis=1)
        traj = sim.rollout(init, ctrl)[:, FRAME_SKIP - 1::FRAME_SKIP]
        out[:, 1:] = traj[:, :, 1:]
        # mj_resetData after a divergence sets time back to 0; time is exact otherwise.
        reset = traj[:, :, 0] < np.arange(1, T + 1) * DT - 0.5 * TIMESTEP
        if reset.any():
            for b in np.flatnonzero(reset.any(axis=1)):
                out[b, 1 + np.argmax(reset[b]):] = np.nan
        return out

    # --- footprint ------------------------------------------------------------------------
    @staticmethod
    def up_z(states: np.ndarray) -> np.ndarray:
        """World-z component of the torso's z-axis, ``[...]`` (1 upright, -1 upside down)."""
        q = np.asarray(states, dtype=np.float64)[..., 3:7]
        w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
        return (w * w + z * z - x * x - y * y) / np.maximum(w * w + x * x + y * y + z * z, 1e-300)

    def flipped(self, states: np.ndarray) -> np.ndarray:
        """True where the torso's z-axis points below the horizon."""
        return self.up_z(states) < 0.0

    def _check_state_dim(self, states: np.ndarray) -> np.ndarray:
        s = np.asarray(states, dtype=np.float64)
        if s.ndim == 0 or s.shape[-1] != STATE_DIM:
            raise ValueError(f"states must have shape [..., {STATE_DIM}], got {s.shape}")
        return s

    def in_collision(self, maze: Maze, states: np.ndarray) -> np.ndarray:
        """The 1.2 m torso disc touches a wall or leaves the map, the ant is flipped, or the
        state is not finite; ``states[..., 29] -> bool[...]``."""
        s = self._check_state_dim(states)
        hit = _checker(maze).collides(s[..., 0], s[..., 1])
        return hit | self.flipped(s) | ~np.isfinite(s).all(axis=-1)

    def clearance(self, maze: Maze, states: np.ndarray) -> np.ndarray:
        s = self._check_state_dim(states)
        return _checker(maze).clearance(s[..., 0], s[..., 1])

    def position(self, states: np.ndarray) -> np.ndarray:
        return np.asarray(states)[..., :2]

    @staticmethod
    def heading(states: np.ndarray) -> np.ndarray:
        """Yaw of the torso [rad] (the x-axis' direction in the ground plane)."""
        q = np.asarray(states, dtype=np.float64)[..., 3:7]
        w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
        return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))

    # --- observation ----------------------------------------------------------------------
    def local_map(self, maze: Maze, states: np.ndarray, yaw_frame: bool = False) -> np.ndarray:
        """16 x 16 crops at 1 m per sample (a 16 m window), ``[B, 16, 16]``: world-aligned (the
        env's observation), or with ``yaw_frame`` turned with the torso's yaw (rows = the torso's
        left axis, columns = its forward axis, as the car's map)."""
        s = np.asarray(states, dtype=np.float64).reshape(-1, STATE_DIM)
        return _sampler(maze)(s[:, :2], self.heading(s) if yaw_frame else None)

    def relative_goal(self, states: np.ndarray, goal: np.ndarray, yaw_frame: bool = False) -> np.ndarray:
        """The goal relative to the torso, ``[..., 2]``: in the world frame, or with
        ``yaw_frame`` in the torso's yaw frame ``(forward, left)``."""
        s = np.asarray(states, dtype=np.float64)
        d = np.asarray(goal, dtype=np.float64) - s[..., :2]
        return to_heading_frame(d, self.heading(s)) if yaw_frame else d

    # --- states ---------------------------------------------------------------------------
    def start_state(self, xy, heading_deg: float = 0.0) -> np.ndarray:
        """The ant at rest in ant.xml's initial pose at ``xy``, turned by ``heading_deg`` (yaw)."""
        s = np.zeros(STATE_DIM)
        s[:2] = xy
        s[2] = START_Z
        h = np.radians(heading_deg)
        s[3] = np.cos(h / 2.0)
        s[6] = np.sin(h / 2.0)
        return s

    def joint_ranges(self) -> np.ndarray:
        """``[8, 2]`` hinge limits [rad] from the model, in state order."""
        return self._simulator().model.jnt_range[1:].copy()

    def sample_states(self, rng: np.random.Generator, xy: np.ndarray) -> np.ndarray:
        """Upright ants at ``xy[B, 2]``: uniform yaw and hinge angles, torso at 0.75 m, at rest."""
        xy = np.asarray(xy, dtype=np.float64)
        if xy.ndim != 2 or xy.shape[1] != 2:
            raise ValueError(f"xy must have shape [B, 2], got {xy.shape}")
        n = len(xy)
        s = np.zeros((n, STATE_DIM))
        s[:, :2] = xy
        s[:, 2] = START_Z
        yaw = rng.uniform(-np.pi, np.pi, n)
        s[:, 3] = np.cos(yaw / 2.0)
        s[:, 6] = np.sin(yaw / 2.0)
        r = self.joint_ranges()
        s[:, 7:NQ] = rng.uniform(r[:, 0], r[:, 1], (n, ACTION_DIM))
        return s


def state_from_obs(obs: dict) -> np.ndarray:
    """The 29-D state from an AntMaze observation: ``achieved_goal`` followed by ``observation``."""
    return np.concatenate([np.asarray(obs["achieved_goal"]), np.asarray(obs["observation"])], axis=-1)


#: The open-floor ant that planning problems use by default.
ANT = AntRobot()
