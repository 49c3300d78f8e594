"""A scripted expert for LIBERO "touch" tasks, driven by the simulator's state.

The task: move the gripper (closed, pointing down) onto the top of the task's first object of interest and
touch it. The object is moved to a seeded random spot near where the LIBERO initial state puts it, so a policy
has to look at the external camera to find it; the other objects stay where the initial state puts them.
Success is the simulator's contact test: a gripper geom touches one of the object's geoms.

The expert plans a minimum-jerk path in end-effector space (rise/travel to a hover point above the object,
then descend onto it) and its action is the absolute end-effector target of the next frame; see
:func:`target_action` and :func:`r2c.libero.motion.osc_action` for how a target becomes an OSC_POSE command.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from r2c.errors import R2CError
from r2c.libero.env import LiberoScene, axis_angle_matrix, rotation_log
from r2c.libero.motion import osc_action

# Names of the 7 columns of an absolute end-effector target action (world frame).
TARGET_ACTION_NAMES = ["x", "y", "z", "rx", "ry", "rz", "gripper"]
GRIPPER_CLOSED = 1.0


@dataclass(frozen=True)
class TouchConfig:
    """Where the object goes and how the expert moves (metres, seconds).

    Attributes:
        spread: half-width of the square (x, y) the object's position is drawn from, around its initial spot.
        min_gap: smallest horizontal distance from the object's centre to any other object's centre.
        hover: height above the object's top of the point the gripper travels to before descending.
        press: how far below the object's top the final target is (so the fingers really touch it).
        travel_s: duration range of the travel to the hover point.
        descend_s: duration of the descent.
        lead_steps: control steps the commanded target runs ahead of the path (the OSC goal trails it).
    """

    spread: float = 0.08
    min_gap: float = 0.09
    hover: float = 0.10
    press: float = 0.015
    travel_s: tuple[float, float] = (1.4, 2.0)
    descend_s: float = 1.0
    lead_steps: int = 2


def _min_jerk(s: float) -> float:
    s = min(max(s, 0.0), 1.0)
    return 10 * s**3 - 15 * s**4 + 6 * s**5


class TouchTask:
    """The touch task on a :class:`LiberoScene`: object placement, success test and the expert's targets."""

    def __init__(self, scene: LiberoScene, config: TouchConfig = TouchConfig()) -> None:
        env = scene.env.env
        interest = list(getattr(env, "obj_of_interest", []) or [])
        if not interest or interest[0] not in env.objects_dict:
            raise R2CError(f"{scene.task.suite} task {scene.task.index} names no movable object of interest.")
        self.scene, self.config = scene, config
        self.object_name = interest[0]
        self._object = env.objects_dict[self.object_name]
        self._others = [name for name in env.objects_dict if name != self.object_name]

    # -- simulator state --------------------------------------------------------------------------------------
    def _body_pos(self, name: str) -> np.ndarray:
        model, data = self.scene.sim.model, self.scene.sim.data
        return np.array(data.body_xpos[model.body_name2id(self.scene.env.env.objects_dict[name].root_body)])

    def object_top(self) -> np.ndarray:
        """World position (3,) of the centre of the object's top, metres."""
        return self._body_pos(self.object_name) + np.asarray(self._object.top_offset, dtype=np.float64)

    def place_object(self, rng: np.random.Generator, settle_steps: int = 10) -> np.ndarray:
        """Move the object to a random free spot near its current one; returns its new (x, y)."""
        model, data = self.scene.sim.model, self.scene.sim.data
        joint = model.joint_name2id(self._object.joints[0])
        adr = int(model.jnt_qposadr[joint])
        start = np.array(data.qpos[adr : adr + 2])
        others = np.array([self._body_pos(name)[:2] for name in self._others]).reshape(-1, 2)
        for _ in range(200):
            xy = start + rng.uniform(-self.config.spread, self.config.spread, size=2)
            if others.size == 0 or np.min(np.linalg.norm(others - xy, axis=1)) >= self.config.min_gap:
                break
        else:
            xy = start  # the initial spot is always free
        data.qpos[adr : adr + 2] = xy
        data.qvel[int(model.jnt_dofadr[joint]) : int(model.jnt_dofadr[joint]) + 6] = 0.0
        self.scene.sim.forward()
        for _ in range(settle_steps):
            self.scene.step(hold_action(self.scene))
        return xy

    def touched(self) -> bool:
        """True when a gripper geom is in contact with one of the object's geoms (MuJoCo's contact list)."""
        model, data = self.scene.sim.model, self.scene.sim.data
        prefix = f"{self.object_name}_"
        for i in range(int(data.ncon)):
            contact = data.contact[i]
            g1, g2 = int(contact.geom1), int(contact.geom2)
            bodies = (model.body_id2name(model.geom_bodyid[g1]), model.body_id2name(model.geom_bodyid[g2]))
            names = (model.geom_id2name(g1) or "", model.geom_id2name(g2) or "")
            for a, b in ((0, 1), (1, 0)):
                if names[a].startswith("gripper0_") and (bodies[b] or "").startswith(prefix):
                    return True
        return False


class TouchExpert:
    """The expert's end-effector path for one episode (positions in world metres, rotation fixed).

    ``target(step)`` is the commanded pose at control step ``step``; the path is planned once, from the gripper's
    pose and the object's top when the episode starts (the object does not move before it is touched).
    """

    def __init__(self, task: TouchTask, rng: np.random.Generator) -> None:
        scene, cfg = task.scene, task.config
        self.start_pos, self.rot = scene.eef_pose()
        top = task.object_top()
        self.hover = top + np.array([0.0, 0.0, cfg.hover])
        self.goal = top - np.array([0.0, 0.0, cfg.press])
        self.travel_steps = round(float(rng.uniform(*cfg.travel_s)) * scene.control_freq)
        self.descend_steps = round(cfg.descend_s * scene.control_freq)
        self.lead = cfg.lead_steps

    @property
    def num_steps(self) -> int:
        return self.travel_steps + self.descend_steps

    def target(self, step: int) -> np.ndarray:
        """Target position (3,) at control step ``step`` (then held at the goal)."""
        step += self.lead
        if step < self.travel_steps:
            s = _min_jerk(step / self.travel_steps)
            return (1 - s) * self.start_pos + s * self.hover
        s = _min_jerk((step - self.travel_steps) / self.descend_steps)
        return (1 - s) * self.hover + s * self.goal

    def action(self, step: int) -> np.ndarray:
        """The absolute target action (float32 (7,), :data:`TARGET_ACTION_NAMES`) for control step ``step``."""
        return target_action(self.target(step), self.rot, GRIPPER_CLOSED)


def target_action(pos: np.ndarray, rot: np.ndarray, gripper: float) -> np.ndarray:
    """Absolute end-effector target (float32 (7,)): world position (m), axis-angle rotation (rad), gripper."""
    return np.concatenate([np.asarray(pos, np.float64), rotation_log(rot), [gripper]]).astype(np.float32)


def osc_from_target(scene: LiberoScene, action: np.ndarray) -> np.ndarray:
    """The OSC_POSE delta command (float32 (7,)) that drives the gripper towards an absolute target action."""
    a = np.asarray(action, dtype=np.float64)
    if a.shape != (7,) or not np.all(np.isfinite(a)):
        raise R2CError(f"an end-effector target action must be 7 finite numbers, got shape {a.shape}.")
    angle = float(np.linalg.norm(a[3:6]))
    rot = np.eye(3) if angle < 1e-9 else axis_angle_matrix(a[3:6] / angle, angle)
    return osc_action(a[:3], rot, float(np.sign(a[6]) or 1.0), *scene.eef_pose())


def hold_action(scene: LiberoScene) -> np.ndarray:
    """An OSC_POSE command that holds the gripper where it is, closed."""
    pos, rot = scene.eef_pose()
    return osc_action(pos, rot, GRIPPER_CLOSED, pos, rot)


def start_touch_episode(scene: LiberoScene, init_state: int, seed: int) -> tuple[TouchTask, np.random.Generator]:
    """Reset ``scene`` to LIBERO initial state ``init_state`` and place the object with ``seed``; returns the task
    and the generator, which goes on to draw the expert's timing."""
    scene.reset(init_state, seed=seed)
    rng = np.random.default_rng(seed)
    task = TouchTask(scene)
    task.place_object(rng)
    return task, rng


def expert_success_rate(scene: LiberoScene, states: list[int], seed: int, max_steps: int = 80) -> dict[str, Any]:
    """Run the expert on ``states`` (one episode each, placement seed ``seed + state``) and report how often it
    touches the object."""
    hits = 0
    for state in states:
        task, rng = start_touch_episode(scene, state, seed + state)
        expert = TouchExpert(task, rng)
        for step in range(max_steps):
            scene.step(osc_from_target(scene, expert.action(step)))
            if task.touched():
                hits += 1
                break
    return {"episodes": len(states), "success": hits / max(len(states), 1)}
