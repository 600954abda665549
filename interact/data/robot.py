"""A Franka arm for synthetic human-robot episodes: goals -> IK -> smooth joint trajectories -> points.

The arm is moved in joint space, never by placing keypoints directly: each Cartesian goal (a grasp
point and an approach axis) is solved by damped-least-squares IK from the previous solution, and the
joints travel between solutions along minimum-jerk steps. Every recorded point then comes from forward
kinematics of the bundled Franka model (``server.kinematics``), so the keypoints keep the exact
geometry of the real data (two points on the approach axis, 0.14 m apart).

The 12 CoMaD robot points are the origins of link1..link7 and of the flange (link8), the finger base
three times, and the grasp point: link origins from ``link_origins_from_joints``, keypoints from
``keypoints_from_joints``.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from interact.contract import ROBOT_KEYPOINT_OFFSETS_M
from interact.data.motion import Channel, smooth_noise
from server.kinematics import FLANGE_FRAME, FrankaKinematics

# The arm's "ready" pose (FR3 and Panda), inside both arms' limits.
Q_READY = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
GRASP_OFFSET_M = ROBOT_KEYPOINT_OFFSETS_M[1]  # grasp point, past the flange along its z axis
LIMIT_MARGIN_RAD = 0.05
# Where the tele-operator's hand is for a given grasp point: a fixed translation in the robot's base
# frame (the operator stands away from the robot; in the CoMaD snapshot the two are related by a
# translation with no rotation, the robot following about 0.4 s behind).
TELEOP_OFFSET_BASE = np.array([-1.1, 1.0, -0.25])
TELEOP_WRIST_HAND_M = 0.067


def _yaw_quaternion(yaw: float) -> np.ndarray:
    return np.array([0.0, 0.0, np.sin(yaw / 2), np.cos(yaw / 2)])


class IKError(RuntimeError):
    """The goal is out of the arm's reach (or needs a configuration far from the start)."""


class RobotArm:
    """One Franka arm standing at ``base_xyz`` with yaw ``base_yaw`` (z-up world), planned in joint space."""

    def __init__(self, base_xyz, base_yaw: float, robot: str = "fr3", q_start: np.ndarray | None = None):
        self.kin = FrankaKinematics(robot)
        self.base_xyz = np.asarray(base_xyz, np.float64)
        self.base_yaw = float(base_yaw)
        self.base_pose = np.concatenate([self.base_xyz, _yaw_quaternion(self.base_yaw)])
        c, s = np.cos(self.base_yaw), np.sin(self.base_yaw)
        self.base_rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        self._model = self.kin.model
        self._data = self._model.createData()
        self._flange = self._model.getFrameId(FLANGE_FRAME)
        self.lower = np.asarray(self.kin.lower) + LIMIT_MARGIN_RAD
        self.upper = np.asarray(self.kin.upper) - LIMIT_MARGIN_RAD
        self.q_home = np.clip(Q_READY if q_start is None else np.asarray(q_start, np.float64), self.lower, self.upper)
        self.joints = Channel(self.q_home.copy())

    # --- kinematics ---------------------------------------------------------------------------------

    def to_base(self, point) -> np.ndarray:
        return self.base_rot.T @ (np.asarray(point, np.float64) - self.base_xyz)

    def to_world(self, point) -> np.ndarray:
        return self.base_rot @ np.asarray(point, np.float64) + self.base_xyz

    def grasp_point(self, q) -> tuple[np.ndarray, np.ndarray]:
        """Grasp point and approach axis of one configuration, in the world frame."""
        pin.framesForwardKinematics(self._model, self._data, np.asarray(q, np.float64))
        placement = self._data.oMf[self._flange]
        axis = placement.rotation[:, 2]
        return self.to_world(placement.translation + GRASP_OFFSET_M * axis), self.base_rot @ axis

    def solve(self, target, approach, q_seed=None, iters: int = 300) -> np.ndarray:
        """Joint angles that put the grasp point at ``target`` with the flange z axis along ``approach``.

        Damped least squares on position + the two tilt components of the approach axis (the roll
        about the axis is left free), with a pull towards the ready pose in the null space.
        """
        goal = self.to_base(target)
        axis_goal = self.base_rot.T @ (np.asarray(approach, np.float64) / np.linalg.norm(approach))
        q = np.array(self.q_home if q_seed is None else q_seed, np.float64)
        model, data = self._model, self._data
        damping = 0.03
        for _ in range(iters):
            pin.computeJointJacobians(model, data, q)
            pin.updateFramePlacements(model, data)
            placement = data.oMf[self._flange]
            axis = placement.rotation[:, 2]
            offset = GRASP_OFFSET_M * axis
            point = placement.translation + offset
            jac = pin.getFrameJacobian(model, data, self._flange, pin.LOCAL_WORLD_ALIGNED)
            jv, jw = jac[:3], jac[3:]
            skew = np.array([[0, -offset[2], offset[1]], [offset[2], 0, -offset[0]], [-offset[1], offset[0], 0]])
            j_point = jv - skew @ jw
            j_axis = -np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]]) @ jw
            e_point = goal - point
            e_axis = axis_goal - axis
            if np.linalg.norm(e_point) < 5e-4 and np.linalg.norm(e_axis) < 0.01:
                return q
            jac_task = np.vstack([j_point, 0.4 * j_axis])
            err = np.concatenate([e_point, 0.4 * e_axis])
            step_norm = np.linalg.norm(err)
            if step_norm > 0.1:
                err *= 0.1 / step_norm
            jjt = jac_task @ jac_task.T + damping**2 * np.eye(6)
            dq = jac_task.T @ np.linalg.solve(jjt, err)
            null = np.eye(7) - jac_task.T @ np.linalg.solve(jjt, jac_task)
            dq += null @ (0.05 * (self.q_home - q))
            q = np.clip(q + dq, self.lower, self.upper)
        point, axis = self.grasp_point(q)
        raise IKError(
            f"no IK solution for grasp point {np.round(target, 3)} (reached {np.round(point, 3)}), "
            f"approach {np.round(approach, 2)} (reached {np.round(axis, 2)})"
        )

    # --- planning -----------------------------------------------------------------------------------

    @property
    def goal(self) -> np.ndarray:
        return self.joints.goal

    def checkpoint(self) -> tuple:
        """The plan as it stands, to ``restore`` if a later goal turns out to be unreachable."""
        return len(self.joints.steps), self.joints.goal.copy()

    def restore(self, checkpoint: tuple) -> None:
        n_steps, goal = checkpoint
        del self.joints.steps[n_steps:]
        self.joints.goal = goal.copy()

    def move_joints(self, q, t0: float, duration: float) -> float:
        self.joints.move_to(q, t0, duration)
        return t0 + duration

    def move_to(self, target, approach, t0: float, rng: np.random.Generator, speed: float | None = None) -> float:
        """Plan a move of the grasp point to ``target`` (approach axis ``approach``); returns the arrival time.

        The duration follows the Cartesian distance at a tele-operated pace (peak speed about
        0.5-0.9 m/s).
        """
        q = self.solve(target, approach, q_seed=self.goal)
        start, _ = self.grasp_point(self.goal)
        distance = float(np.linalg.norm(np.asarray(target) - start))
        speed = rng.uniform(0.28, 0.42) if speed is None else speed
        joint_travel = float(np.max(np.abs(q - self.goal)))
        duration = max(0.5 + distance / speed * 0.6, 0.45 + 0.5 * joint_travel)
        return self.move_joints(q, t0, duration)

    def go_home(self, t0: float, rng: np.random.Generator) -> float:
        start, _ = self.grasp_point(self.goal)
        home, _ = self.grasp_point(self.q_home)
        distance = float(np.linalg.norm(home - start))
        duration = max(0.5 + distance / rng.uniform(0.28, 0.42) * 0.6, 0.45 + 0.5 * float(np.max(np.abs(self.q_home - self.goal))))
        return self.move_joints(self.q_home + rng.normal(0.0, 0.02, 7), t0, duration)

    def pick(self, target, approach, t0: float, rng: np.random.Generator, hold: float | None = None,
             via=None) -> dict:  # fmt: skip
        """Approach along ``approach`` (via a point 0.1 m short), grasp, back off; returns event times.

        ``via``: a staging point (between the candidate objects) the arm goes to first, hovers at
        briefly, and only then heads for ``target``; until that moment ("commit") its motion does not
        tell which object it is after, as when an operator brings the arm in before deciding.
        """
        approach = np.asarray(approach, np.float64) / np.linalg.norm(approach)
        target = np.asarray(target, np.float64)
        pre = target - 0.1 * approach
        t_commit = t0
        if via is not None:
            t_via = self.move_to(via, approach, t0, rng)
            t_commit = t_via + rng.uniform(-0.25, 0.35)  # blend through, or hover, before choosing
        t_pre = self.move_to(pre, approach, t_commit, rng)
        # blend the approach into the final move: start the last 0.1 m before the pre-grasp is reached
        t_arrive = self.move_to(target, approach, t_pre - 0.25, rng, speed=rng.uniform(0.15, 0.25))
        t_leave = t_arrive + (rng.uniform(0.3, 0.7) if hold is None else hold)
        t_back = self.move_to(pre + np.array([0.0, 0.0, 0.04]), approach, t_leave, rng, speed=rng.uniform(0.2, 0.3))
        return {"start": t0, "commit": t_commit, "arrive": t_arrive, "leave": t_leave, "clear": t_back}

    # --- rendering ----------------------------------------------------------------------------------

    def joint_trajectory(self, t: np.ndarray, rng: np.random.Generator, jitter: float = 0.002) -> np.ndarray:
        q = self.joints.at(t) + smooth_noise(rng, t, (7,), jitter, 0.2, 1.0)
        return np.clip(q, self.kin.lower, self.kin.upper)

    def points(self, q: np.ndarray) -> np.ndarray:
        """CoMaD's 12 robot points [T, 12, 3] (world frame) from joint angles [T, 7]."""
        links = self.kin.link_origins_from_joints(q, self.base_pose)  # link0 .. link8
        keypoints = self.kin.keypoints_from_joints(q, self.base_pose)
        return np.concatenate([links[:, 1:9], keypoints[:, [0, 0, 0, 1]]], axis=1)


def teleop_from_robot(
    robot_points: np.ndarray, base_rot: np.ndarray, rate_hz: float, rng: np.random.Generator, lag_s: float | None = None
) -> np.ndarray:
    """The tele-operator's wrist and hand [T, 2, 3] that drove the robot through ``robot_points``.

    The operator leads: their hand at time t is where the grasp point is at t + lag, moved by a fixed
    workspace translation; their wrist->hand direction is the approach axis. Small tremor and mapping
    error (about 1 cm, smooth) make the pairing realistic rather than exact.
    """
    n = len(robot_points)
    lag = int(round((rng.uniform(0.3, 0.45) if lag_s is None else lag_s) * rate_hz))
    ahead = np.minimum(np.arange(n) + lag, n - 1)
    grasp = robot_points[ahead, 11]
    axis = robot_points[ahead, 11] - robot_points[ahead, 10]
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    t = np.arange(n) / rate_hz
    hand = grasp + base_rot @ TELEOP_OFFSET_BASE + smooth_noise(rng, t, (3,), 0.008, 0.1, 0.8)
    axis = axis + smooth_noise(rng, t, (3,), 0.05, 0.1, 0.8)
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    wrist = hand - TELEOP_WRIST_HAND_M * axis
    return np.stack([wrist, hand], axis=1)
