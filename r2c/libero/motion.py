"""Smooth scripted arm paths over the table, followed with robosuite's OSC_POSE controller.

LIBERO ships no demonstrations here, so the recorder moves the arm along random but smooth end-effector paths:
via-points sampled in a box above the work surface (relative to where the gripper starts), joined by minimum-jerk
segments in position and by geodesic interpolation in orientation, with the gripper opening or closing at some
via-points. The controller then tracks the path, so the arm pushes objects physically when it meets them, as a real
arm would. Everything is drawn from one ``numpy.random.Generator``: the same seed gives the same path.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from r2c.libero.env import axis_angle_matrix, rotation_log

# robosuite's OSC_POSE maps an action in [-1, 1] to at most 5 cm and 0.5 rad per control step.
OSC_POS_SCALE = 0.05
OSC_ROT_SCALE = 0.5


@dataclass(frozen=True)
class MotionConfig:
    """Where and how fast the scripted gripper moves.

    Offsets are metres relative to the gripper's start position (x towards the camera, y to the side);
    heights are metres above the work surface; angles are radians about the start orientation.
    """

    x_range: tuple[float, float] = (-0.05, 0.40)
    y_range: tuple[float, float] = (-0.30, 0.30)
    height_range: tuple[float, float] = (0.06, 0.42)
    segment_s: tuple[float, float] = (0.8, 1.8)  # duration of one via-point to via-point segment
    pause_prob: float = 0.2  # chance that the gripper rests at a via-point for part of a segment
    yaw_range: float = 0.7  # rotation about the vertical axis
    tilt_range: float = 0.25  # rotation about the two horizontal axes
    gripper_toggle_prob: float = 0.35  # chance that the gripper switches open/closed at a via-point
    # The OSC goal is re-anchored at the current pose every step, so the arm trails its goal; aiming a few steps
    # ahead on the path halves the tracking error (measured: 8.5 cm -> 4.7 cm mean with 4 steps).
    lead_steps: int = 4


def _min_jerk(s: np.ndarray) -> np.ndarray:
    """Minimum-jerk time scaling of s in [0, 1]: zero velocity and acceleration at both ends."""
    return 10 * s**3 - 15 * s**4 + 6 * s**5


class ScriptedPath:
    """A via-point path of the gripper: ``target(step)`` gives position (3,), rotation (3, 3), gripper (-1 | +1).

    Args:
        start_pos: gripper start position (3,) in world metres.
        start_rot: gripper start rotation (3, 3).
        surface_z: height (m) of the surface objects stand on.
        num_steps: control steps the path must cover.
        control_freq: control steps per second.
        rng: random generator (the only source of randomness).
        config: ranges and timing.
    """

    def __init__(
        self,
        start_pos: np.ndarray,
        start_rot: np.ndarray,
        surface_z: float,
        num_steps: int,
        control_freq: int,
        rng: np.random.Generator,
        config: MotionConfig = MotionConfig(),
    ) -> None:
        self.config = config
        start_pos = np.asarray(start_pos, dtype=np.float64)
        start_rot = np.asarray(start_rot, dtype=np.float64)
        times, positions, rotations, grippers = [0.0], [start_pos], [start_rot], [-1.0]
        low_z = surface_z + config.height_range[0]
        high_z = max(surface_z + config.height_range[1], low_z + 0.05)
        total_s = num_steps / control_freq
        while times[-1] < total_s:
            duration = float(rng.uniform(*config.segment_s))
            if rng.random() < config.pause_prob:  # hold the previous via-point for a moment
                times.append(times[-1] + duration * float(rng.uniform(0.2, 0.5)))
                positions.append(positions[-1])
                rotations.append(rotations[-1])
                grippers.append(grippers[-1])
            offset = np.array([rng.uniform(*config.x_range), rng.uniform(*config.y_range), 0.0])
            pos = start_pos + offset
            pos[2] = rng.uniform(low_z, high_z)
            yaw = rng.uniform(-config.yaw_range, config.yaw_range)
            tilt = rng.uniform(-config.tilt_range, config.tilt_range, size=2)
            # Perturb about world axes so the gripper stays roughly pointing down.
            turn = axis_angle_matrix([0, 0, 1], yaw) @ axis_angle_matrix([1, 0, 0], tilt[0])
            turn = turn @ axis_angle_matrix([0, 1, 0], tilt[1])
            grip = -grippers[-1] if rng.random() < config.gripper_toggle_prob else grippers[-1]
            times.append(times[-1] + duration)
            positions.append(pos)
            rotations.append(turn @ start_rot)
            grippers.append(grip)
        self.times = np.asarray(times)
        self.positions = np.stack(positions)
        self.rotations = np.stack(rotations)
        self.grippers = np.asarray(grippers)
        self.control_freq = control_freq

    def target(self, step: int) -> tuple[np.ndarray, np.ndarray, float]:
        """Desired gripper position (3,), rotation (3, 3) and gripper command at control step ``step``."""
        t = step / self.control_freq
        i = int(np.clip(np.searchsorted(self.times, t, side="right") - 1, 0, len(self.times) - 2))
        span = self.times[i + 1] - self.times[i]
        s = float(_min_jerk(np.clip((t - self.times[i]) / span, 0.0, 1.0)))
        pos = (1 - s) * self.positions[i] + s * self.positions[i + 1]
        R0 = self.rotations[i]
        delta = rotation_log(self.rotations[i + 1] @ R0.T)
        angle = float(np.linalg.norm(delta))
        rot = R0 if angle < 1e-9 else axis_angle_matrix(delta / angle, s * angle) @ R0
        # The gripper switches once the arm is half-way to the via-point where the switch was drawn.
        grip = float(self.grippers[i + 1] if s >= 0.5 else self.grippers[i])
        return pos, rot, grip

    def action(self, step: int, eef_pos: np.ndarray, eef_rot: np.ndarray) -> np.ndarray:
        """The OSC_POSE action (float32 (7,)) to apply at control step ``step`` given the gripper's current pose."""
        pos, rot, grip = self.target(step + 1 + self.config.lead_steps)
        return osc_action(pos, rot, grip, eef_pos, eef_rot)


def osc_action(
    target_pos: np.ndarray,
    target_rot: np.ndarray,
    gripper: float,
    eef_pos: np.ndarray,
    eef_rot: np.ndarray,
    steps: int = 1,
) -> np.ndarray:
    """The 7-D OSC_POSE delta action (float32 in [-1, 1]) that moves the gripper to the target in ``steps`` steps.

    robosuite adds the position delta (world frame) and the axis-angle rotation delta (world frame) to the current
    gripper pose to form the controller's goal at every step, so holding this action for ``steps`` control steps
    covers the whole offset.
    """
    dpos = (np.asarray(target_pos) - np.asarray(eef_pos)) / steps / OSC_POS_SCALE
    drot = rotation_log(np.asarray(target_rot) @ np.asarray(eef_rot).T) / steps / OSC_ROT_SCALE
    action = np.concatenate([np.clip(dpos, -1, 1), np.clip(drot, -1, 1), [gripper]])
    return action.astype(np.float32)
