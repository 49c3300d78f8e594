"""A scripted expert for LIBERO's pick-and-place tasks ("pick up the X and place it in the basket").

The expert reads the simulator's state (the gripper's pose, the object's and the basket's positions) and plans
its path in phases, each a minimum-jerk segment in end-effector space from where the gripper is when the phase
starts: hover above the object with the gripper open, descend to the grasp height, close, lift, carry the
object above the basket, open. Its action is robosuite's relative OSC_POSE command in [-1, 1] (LeRobot's LIBERO
convention, ``control_mode="relative"``), so demonstrations recorded from it train policies that
``lerobot-eval --env.type=libero`` runs unchanged. Success is LIBERO's own task predicate
(``env.check_success()``: the object inside the basket's containment region).

The expert needs only what every LIBERO scene exposes: ``env.obj_of_interest`` (the object, then the basket),
``env.objects_dict`` and the robot's grip site; it is exact for the simulator and never looks at an image.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from r2c.errors import R2CError
from r2c.libero.expert import _min_jerk
from r2c.libero.motion import osc_action

GRIPPER_OPEN = -1.0
GRIPPER_CLOSED = 1.0


@dataclass(frozen=True)
class PickPlaceConfig:
    """Heights (metres) and phase durations (seconds) of the expert; ranges are drawn per episode.

    Attributes:
        hover: height of the approach point above the grasp point.
        grasp_depth: how far below the object's centre (its body origin) the grip site goes, clipped so that
            the fingertips stay ``floor_clearance`` above the object's bottom.
        floor_clearance: smallest height of the grip site above the object's bottom.
        lift: height above the grasp point that the object is lifted to before it is carried.
        rim_clearance: height of the object's bottom above the container's rim while it is carried; the
            rim is the top of the container's containment region (LIBERO's ``<container>_contain_region``).
        drop_clearance: height of the object's bottom above the rim when the gripper opens.
        approach_s, descend_s, close_s, lift_s, carry_s, lower_s, release_s: phase durations (lower: from the
            carrying height down to the release point, where the arm, which trails its path, comes to rest).
        lead_steps: control steps the commanded target runs ahead of the path (the OSC goal trails it).
        jitter: half-width (m) of a uniform offset of the approach and release points in x and y, so that
            demonstrations do not all follow one path.
    """

    hover: float = 0.10
    grasp_depth: float = 0.0
    floor_clearance: float = 0.012
    lift: float = 0.18
    rim_clearance: float = 0.05
    drop_clearance: float = 0.03
    approach_s: tuple[float, float] = (1.4, 1.9)
    descend_s: float = 0.9
    close_s: float = 0.5
    lift_s: float = 0.8
    carry_s: tuple[float, float] = (1.4, 1.8)
    lower_s: float = 0.7
    release_s: float = 0.6
    lead_steps: int = 2
    jitter: float = 0.01


@dataclass
class _Phase:
    name: str
    goal: np.ndarray
    steps: int
    gripper: float
    start: np.ndarray | None = None


class PickPlaceExpert:
    """The expert for one episode of a pick-and-place task on a robosuite/LIBERO environment.

    Args:
        env: LIBERO's problem environment (``OffScreenRenderEnv(...).env``), already reset to the episode's
            initial state.
        rng: draws the episode's timing and jitter (the same generator state gives the same path).
        control_freq: control steps per second.
        config: heights and durations.

    ``action()`` returns the next float32 (7,) OSC_POSE command in [-1, 1] and advances the plan by one control
    step; ``done`` is True once the release phase has ended (the object is then in the basket when the
    episode succeeds).
    """

    def __init__(
        self, env: Any, rng: np.random.Generator, control_freq: int = 20, config: PickPlaceConfig = PickPlaceConfig()
    ) -> None:
        interest = list(getattr(env, "obj_of_interest", []) or [])
        if len(interest) < 2 or not all(name in env.objects_dict for name in interest[:2]):
            raise R2CError("this LIBERO task names no object and container to pick from and place into.")
        self.env, self.config = env, config
        self.object_name, self.container_name = interest[0], interest[1]
        self.freq = control_freq
        obj = self._body_pos(self.object_name)
        lo, hi = self._extent(self.object_name)
        bottom = lo[2]
        grasp_z = max(obj[2] - config.grasp_depth, bottom + config.floor_clearance)
        # Close the fingers across the object's narrower horizontal side (boxes lie in either direction).
        self.rot = self._eef()[1]
        if hi[0] - lo[0] < hi[1] - lo[1]:
            self.rot = _yaw(np.pi / 2) @ self.rot if self._fingers_along_y() else self.rot
        elif not self._fingers_along_y():
            self.rot = _yaw(np.pi / 2) @ self.rot
        centre = (lo + hi) / 2  # the geometry's centre: a body's origin need not be
        grasp = np.array([centre[0], centre[1], grasp_z])
        box = self._body_pos(self.container_name)
        j = config.jitter
        hover = grasp + np.array([*rng.uniform(-j, j, 2), config.hover])
        below = grasp_z - bottom  # grip site to the object's bottom
        rim = self._container_rim(box[2])
        carry_z = max(grasp_z + config.lift, rim + below + config.rim_clearance)
        lifted = np.array([grasp[0], grasp[1], carry_z])
        offset = np.array([*rng.uniform(-j, j, 2), 0.0])
        above = np.array([box[0], box[1], carry_z]) + offset
        drop = np.array([box[0], box[1], rim + below + config.drop_clearance]) + offset
        steps = lambda s: max(1, round(float(s) * control_freq))  # noqa: E731
        self.phases = [
            _Phase("approach", hover, steps(rng.uniform(*config.approach_s)), GRIPPER_OPEN),
            _Phase("descend", grasp, steps(config.descend_s), GRIPPER_OPEN),
            _Phase("close", grasp, steps(config.close_s), GRIPPER_CLOSED),
            _Phase("lift", lifted, steps(config.lift_s), GRIPPER_CLOSED),
            _Phase("carry", above, steps(rng.uniform(*config.carry_s)), GRIPPER_CLOSED),
            _Phase("lower", drop, steps(config.lower_s), GRIPPER_CLOSED),
            _Phase("release", drop, steps(config.release_s), GRIPPER_OPEN),
        ]
        self._phase, self._step = 0, 0

    # -- simulator state --------------------------------------------------------------------------------------
    def _body_pos(self, name: str) -> np.ndarray:
        sim = self.env.sim
        return np.array(sim.data.body_xpos[sim.model.body_name2id(self.env.objects_dict[name].root_body)])

    def _extent(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """World axis-aligned bounds (min (3,), max (3,)) of the collision geoms of object ``name``."""
        model, data = self.env.sim.model, self.env.sim.data
        prefix = f"{name}_"
        corners = []
        signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=np.float64)
        for g in range(model.ngeom):
            body = model.body_id2name(int(model.geom_bodyid[g])) or ""
            if not body.startswith(prefix) or (model.geom_contype[g] == 0 and model.geom_conaffinity[g] == 0):
                continue
            centre, half = model.geom_aabb[g][:3], model.geom_aabb[g][3:]
            local = centre + signs * half
            corners.append(local @ np.asarray(data.geom_xmat[g]).reshape(3, 3).T + data.geom_xpos[g])
        if not corners:
            pos = self._body_pos(name)
            return pos - 0.02, pos + 0.02
        points = np.concatenate(corners)
        return points.min(axis=0), points.max(axis=0)

    def _fingers_along_y(self) -> bool:
        """True when the gripper's fingers, at its start orientation, close along the world y axis."""
        # The Panda hand's fingers move along the grip site's x axis.
        return abs(self._eef()[1][1, 0]) > abs(self._eef()[1][0, 0])

    def _container_rim(self, fallback_z: float) -> float:
        """World height of the top of the container's containment region (its origin + 0.15 m without one)."""
        sim = self.env.sim
        site = f"{self.container_name}_contain_region"
        sid = sim.model.site_name2id(site) if site in sim.model.site_names else -1
        if sid < 0:
            return fallback_z + 0.15
        return float(sim.data.site_xpos[sid][2] + sim.model.site_size[sid][2])

    def _eef(self) -> tuple[np.ndarray, np.ndarray]:
        robot, data = self.env.robots[0], self.env.sim.data
        return np.array(data.site_xpos[robot.eef_site_id]), np.array(data.site_xmat[robot.eef_site_id]).reshape(3, 3)

    # -- plan -------------------------------------------------------------------------------------------------
    @property
    def phase(self) -> str:
        return self.phases[min(self._phase, len(self.phases) - 1)].name

    @property
    def done(self) -> bool:
        return self._phase >= len(self.phases)

    @property
    def num_steps(self) -> int:
        return sum(p.steps for p in self.phases)

    def action(self) -> np.ndarray:
        """The next OSC_POSE command (float32 (7,)); after the plan ends it holds the last pose, gripper open."""
        pos, rot = self._eef()
        if self.done:
            last = self.phases[-1]
            return osc_action(last.goal, self.rot, last.gripper, pos, rot)
        phase = self.phases[self._phase]
        if phase.start is None:
            # Each phase starts where the previous one's path ended (not where the arm lags behind it).
            phase.start = self.phases[self._phase - 1].goal if self._phase > 0 else pos
        s = _min_jerk((self._step + 1 + self.config.lead_steps) / phase.steps)
        target = (1 - s) * phase.start + s * phase.goal
        self._step += 1
        if self._step >= phase.steps:
            self._phase, self._step = self._phase + 1, 0
        return osc_action(target, self.rot, phase.gripper, pos, rot)


def _yaw(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def run_expert(
    env: Any, rng: np.random.Generator, control_freq: int = 20, max_steps: int = 280, extra_steps: int = 0,
    config: PickPlaceConfig = PickPlaceConfig(),
) -> dict[str, Any]:
    """Run the expert on a reset LIBERO ``OffScreenRenderEnv`` until success or ``max_steps``; no rendering.

    Returns ``{"success": bool, "steps": int}`` (steps up to and including the first successful one).
    """
    expert = PickPlaceExpert(env.env, rng, control_freq, config)
    for step in range(max_steps):
        env.step(expert.action())
        if env.check_success():
            for _ in range(extra_steps):
                env.step(expert.action())
            return {"success": True, "steps": step + 1}
        if expert.done and step > expert.num_steps + control_freq:
            break
    return {"success": False, "steps": max_steps}
