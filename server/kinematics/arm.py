"""Kinematics of a serial arm from its robot description: joint states or flange poses to the model's
keypoints, link capsules over many configurations at once, and inverse kinematics for flange poses.

The arm is a description folder (``server.robots``): its URDF is loaded once into a Pinocchio model;
each instance owns one model and one data buffer and reuses them for every call. The keypoints are
the description's offsets along its approach axis, in the flange frame. Only revolute joints with
position limits are supported (an arm's joints); the check is made when the arm is built.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from typing import Sequence

import numpy as np
import pinocchio as pin

from server.errors import InvalidInput
from server.kinematics.poses import (
    as_batch,
    normalised_quaternions,
    row_field,
    base_transform,
    matrices_to_quaternions,
    quaternions_to_matrices,
)
from server.robots import RobotDescription

# Joint states from float32 telemetry can land a hair outside a limit that is itself a rounded
# number; such values are accepted.
LIMIT_TOLERANCE_RAD = 1e-6
# Inverse kinematics: a solution puts the flange this close to the asked pose (metres, radians).
IK_POSITION_TOLERANCE_M = 1e-4
IK_ANGLE_TOLERANCE_RAD = 1e-3
IK_ITERATIONS = 100
IK_DAMPING = 1e-4
IK_CACHE_SIZE = 4096
# Further starts when the seed's descent ends in a local minimum: the middle of the joint ranges, then
# fixed pseudo-random configurations (the same every run, so answers are reproducible).
IK_RESTARTS = 6


class ArmKinematics:
    """Kinematics of the arm one ``RobotDescription`` describes, built once and reused.

    Joint states are the description's joints in its order, in radians. Points and poses are returned
    in the world frame (z-up, metres) given by ``base_pose``, the pose of the base frame in the world.
    Instances are safe to share between threads (Pinocchio calls on one instance are serialised; each
    takes microseconds).
    """

    def __init__(self, description: RobotDescription, keypoint_offsets_m: Sequence[float] | None = None):
        self.description = description
        self.robot = description.name
        self.joint_names = tuple(description.joints)
        where = f"{description.urdf}"
        try:
            self.model = pin.buildModelFromUrdf(str(description.urdf))
        except Exception as error:  # Pinocchio's parse errors are plain RuntimeErrors
            raise ValueError(f"{where}: not a usable URDF: {error}") from None
        self.data = self.model.createData()
        model = self.model
        if model.nq != len(self.joint_names) or tuple(model.names[1:]) != self.joint_names:
            raise ValueError(
                f"{where}: its moving joints {list(model.names[1:])} must be the description's joints "
                f"{list(self.joint_names)}, in order"
            )
        self.dof = model.nq
        self.lower = np.array(model.lowerPositionLimit, dtype=np.float64)
        self.upper = np.array(model.upperPositionLimit, dtype=np.float64)
        if not (np.isfinite(self.lower).all() and np.isfinite(self.upper).all() and (self.lower < self.upper).all()):
            raise ValueError(f"{where}: every joint needs finite position limits, lower < upper")
        offsets = description.keypoint_offsets_m if keypoint_offsets_m is None else keypoint_offsets_m
        self.keypoint_offsets_m = np.asarray(offsets, dtype=np.float64)
        self.approach_axis = np.asarray(description.approach_axis, dtype=np.float64)
        self._flange_id = self._frame_id(description.flange_frame, "flange_frame")
        base = model.frames[self._frame_id(description.base_frame, "base_frame")]
        if base.parentJoint != 0 or not np.allclose(base.placement.homogeneous, np.eye(4)):
            raise ValueError(f"{where}: base_frame {description.base_frame!r} must be the URDF's root link")
        self._lock = threading.Lock()
        self._chain()
        self._capsules()
        self._ik_cache: OrderedDict[bytes, np.ndarray | None] = OrderedDict()
        middle = 0.5 * (self.lower + self.upper)
        spread = np.random.default_rng(0).uniform(self.lower, self.upper, size=(IK_RESTARTS, self.dof))
        self._restarts = [middle, *(0.5 * (middle + row) for row in spread)]

    def __repr__(self) -> str:
        return f"{type(self).__name__}(robot={self.robot!r})"

    def _frame_id(self, name: str, key: str) -> int:
        if not self.model.existFrame(name):
            raise ValueError(f"{self.description.urdf}: {key} {name!r} is not a frame of the URDF")
        return self.model.getFrameId(name)

    # --- validation --------------------------------------------------------------------------------

    def check_joints(self, joint_positions, field: str = "joint_positions") -> np.ndarray:
        """Joint states as float64 [N, dof], or InvalidInput naming the first bad value.

        ``field`` names the request field in errors; for a batch, the row index is appended
        ("joint_positions[2][3]") or put where ``field`` has "{i}" ("candidates[{i}].joint_positions").
        """
        q, batched = as_batch(joint_positions, self.dof, field, "joint positions")
        outside = (q < self.lower - LIMIT_TOLERANCE_RAD) | (q > self.upper + LIMIT_TOLERANCE_RAD)
        if outside.any():
            row, j = (int(k) for k in np.argwhere(outside)[0])
            raise InvalidInput(
                f"{row_field(field, row if batched else None)}[{j}]",
                f"{self.joint_names[j]} = {q[row, j]:.6g} rad is outside the {self.robot.upper()} limits "
                f"[{self.lower[j]:.4f}, {self.upper[j]:.4f}] rad",
            )
        return q

    # --- joint space -------------------------------------------------------------------------------

    def _placements(self, q: np.ndarray, frame_ids: Sequence[int]) -> np.ndarray:
        """Homogeneous placements [N, len(frame_ids), 4, 4] of frames in the base frame."""
        out = np.empty((len(q), len(frame_ids), 4, 4))
        model, data = self.model, self.data
        with self._lock:
            for n in range(len(q)):
                pin.forwardKinematics(model, data, q[n])
                for k, frame_id in enumerate(frame_ids):
                    out[n, k] = pin.updateFramePlacement(model, data, frame_id).homogeneous
        return out

    def flange_transforms_from_joints(
        self, joint_positions, base_pose=None, *, field: str = "joint_positions", base_field: str = "base_pose"
    ) -> np.ndarray:
        """Flange placements as homogeneous matrices [N, 4, 4] in the world frame."""
        q = self.check_joints(joint_positions, field)
        rotation, translation = base_transform(base_pose, base_field)
        local = self._placements(q, [self._flange_id])[:, 0]
        world = np.empty_like(local)
        world[:, :3, :3] = rotation @ local[:, :3, :3]
        world[:, :3, 3] = local[:, :3, 3] @ rotation.T + translation
        world[:, 3] = (0.0, 0.0, 0.0, 1.0)
        return world

    def flange_pose_from_joints(
        self, joint_positions, base_pose=None, *, field: str = "joint_positions", base_field: str = "base_pose"
    ) -> tuple[np.ndarray, np.ndarray]:
        """Flange pose in the world frame: position [N, 3] and quaternion [N, 4] (xyzw, w >= 0).

        With the default base pose this is the flange pose in the base frame, the form that
        ``keypoints_from_ee_pose`` takes.
        """
        world = self.flange_transforms_from_joints(joint_positions, base_pose, field=field, base_field=base_field)
        return world[:, :3, 3].copy(), matrices_to_quaternions(world[:, :3, :3])

    def keypoints_from_joints(
        self, joint_positions, base_pose=None, *, field: str = "joint_positions", base_field: str = "base_pose"
    ) -> np.ndarray:
        """The model's robot keypoints [N, P, 3] (float64, world frame) from joint states [N, dof]."""
        world = self.flange_transforms_from_joints(joint_positions, base_pose, field=field, base_field=base_field)
        return self._keypoints(world[:, :3, 3], world[:, :3, :3] @ self.approach_axis)

    # --- Cartesian space ---------------------------------------------------------------------------

    def keypoints_from_ee_pose(
        self, position, quaternion, base_pose=None, *, field: str = "ee_pose", base_field: str = "base_pose"
    ) -> np.ndarray:
        """Keypoints [N, P, 3] (world frame) from flange poses given in the robot base frame.

        ``position`` [N, 3] (metres) and ``quaternion`` [N, 4] (xyzw, normalised here) are the pose of
        the flange frame relative to the base frame, as a Cartesian planner reports it. Errors name
        "{field}.position" / "{field}.quaternion".
        """
        positions, quaternions = self._flange_poses(position, quaternion, field)
        rotation, translation = base_transform(base_pose, base_field)
        approach = (quaternions_to_matrices(quaternions) @ self.approach_axis) @ rotation.T
        return self._keypoints(positions @ rotation.T + translation, approach)

    def _flange_poses(self, position, quaternion, field: str) -> tuple[np.ndarray, np.ndarray]:
        positions, _ = as_batch(position, 3, f"{field}.position", "coordinates (x, y, z)")
        quaternions, batched_q = as_batch(quaternion, 4, f"{field}.quaternion", "quaternion components (x, y, z, w)")
        if len(positions) != len(quaternions):
            raise InvalidInput(
                field, f"position has {len(positions)} rows but quaternion has {len(quaternions)}; they must match"
            )
        return positions, normalised_quaternions(quaternions, batched_q, f"{field}.quaternion")

    def _keypoints(self, flange_positions: np.ndarray, approach_axes: np.ndarray) -> np.ndarray:
        return flange_positions[:, None, :] + self.keypoint_offsets_m[None, :, None] * approach_axes[:, None, :]

    # --- inverse kinematics ------------------------------------------------------------------------

    def joints_for_flange_pose(self, position, quaternion, seed, *, field: str = "ee_pose") -> np.ndarray:
        """Joint states [dof] within the limits that put the flange at ``position`` / ``quaternion``
        (base frame), found from ``seed`` [dof] (the arm's last observed joints) by damped least
        squares; the solution nearest the seed's branch, so the arm's path to it is a short one.
        InvalidInput on ``field`` when the pose is out of reach. Results are cached by pose and seed.
        """
        positions, quaternions = self._flange_poses(position, quaternion, field)
        seed = np.clip(np.asarray(seed, dtype=np.float64).reshape(self.dof), self.lower, self.upper)
        key = positions[0].tobytes() + quaternions[0].tobytes() + seed.tobytes()
        with self._lock:
            if key in self._ik_cache:
                self._ik_cache.move_to_end(key)
                solution = self._ik_cache[key]
            else:
                solution = self._solved(pin.SE3(quaternions_to_matrices(quaternions)[0], positions[0]), seed)
                self._ik_cache[key] = solution  # None too: a pose out of reach is refused at once next time
                if len(self._ik_cache) > IK_CACHE_SIZE:
                    self._ik_cache.popitem(last=False)
        if solution is not None:
            return solution.copy()
        raise InvalidInput(
            field,
            f"is out of reach of the {self.robot.upper()} within its joint limits: inverse kinematics from the "
            f"last observed joints and {len(self._restarts)} other starts found no configuration within "
            f"{IK_POSITION_TOLERANCE_M * 1e3:g} mm and {IK_ANGLE_TOLERANCE_RAD:g} rad of it",
        )

    def _solved(self, target: "pin.SE3", seed: np.ndarray) -> np.ndarray | None:
        """The first descent, from the seed then the fixed starts, that reaches ``target``; None if none."""
        for start in (seed, *self._restarts):
            q, position_error, angle_error = self._solve(target, start)
            if position_error <= IK_POSITION_TOLERANCE_M and angle_error <= IK_ANGLE_TOLERANCE_RAD:
                return q
        return None

    def _solve(self, target: "pin.SE3", start: np.ndarray) -> tuple[np.ndarray, float, float]:
        """One damped least-squares descent (the caller holds the lock)."""
        model, data, frame = self.model, self.data, self._flange_id
        q = start.copy()
        error = np.full(6, np.inf)
        for _ in range(IK_ITERATIONS):
            pin.forwardKinematics(model, data, q)
            current = pin.updateFramePlacement(model, data, frame)
            error = pin.log6(current.actInv(target)).vector  # in the flange frame
            if np.linalg.norm(error[:3]) <= IK_POSITION_TOLERANCE_M and np.linalg.norm(error[3:]) <= IK_ANGLE_TOLERANCE_RAD:
                break
            jacobian = pin.computeFrameJacobian(model, data, q, frame, pin.ReferenceFrame.LOCAL)
            step = jacobian.T @ np.linalg.solve(jacobian @ jacobian.T + IK_DAMPING * np.eye(6), error)
            q = np.clip(q + step, self.lower, self.upper)
        else:
            pin.forwardKinematics(model, data, q)
            error = pin.log6(pin.updateFramePlacement(model, data, frame).actInv(target)).vector
        # the translation part of log6 is not the position error: measure it directly
        position_error = float(np.linalg.norm(data.oMf[frame].translation - target.translation))
        return q, position_error, float(np.linalg.norm(error[3:]))

    # --- link capsules over many configurations ----------------------------------------------------

    def _chain(self) -> None:
        """The joint tree in a form numpy evaluates for many configurations at once.

        Each revolute joint turns about its own axis; a fixed rotation ``Q_j`` per joint maps z onto
        that axis, so that every joint turns about z of its "primed" frame J'_j = J_j Q_j, and the
        constant placements are rewritten between primed frames: M'_j = Q_parent^T M_j Q_j.
        """
        model, data = self.model, self.data
        neutral = np.clip(pin.neutral(model), self.lower, self.upper)
        self._parents = [int(model.parents[j]) for j in range(1, model.njoints)]
        turns = np.eye(4)[None].repeat(model.njoints, axis=0)
        for j in range(1, model.njoints):
            if model.joints[j].nq != 1 or model.joints[j].nv != 1:
                raise ValueError(f"{self.description.urdf}: joint {model.names[j]!r} is not a revolute joint")
            q0, q1 = neutral.copy(), neutral.copy()
            q1[model.joints[j].idx_q] += 0.5
            pin.forwardKinematics(model, data, q0)
            before = data.liMi[j].copy()
            pin.forwardKinematics(model, data, q1)
            after = data.liMi[j].copy()
            relative = before.actInv(after)
            angle_axis = pin.log3(relative.rotation)
            if np.linalg.norm(relative.translation) > 1e-9 or abs(np.linalg.norm(angle_axis) - 0.5) > 1e-9:
                raise ValueError(f"{self.description.urdf}: joint {model.names[j]!r} is not a revolute joint")
            turns[j, :3, :3] = _rotation_onto_z(angle_axis / 0.5)
        self._turns = turns
        self._fixed = np.stack(
            [
                turns[parent].T @ model.jointPlacements[j].homogeneous @ turns[j]
                for j, parent in zip(range(1, model.njoints), self._parents)
            ]
        )  # [dof, 4, 4]; rotation-only turns: their transpose is their inverse
        # Rz(q) = cos(q) A + sin(q) B + C, so M Rz(q) is a sum of three constant matrices' multiples
        a, b, c = np.diag([1.0, 1.0, 0.0, 0.0]), np.zeros((4, 4)), np.diag([0.0, 0.0, 1.0, 1.0])
        b[0, 1], b[1, 0] = -1.0, 1.0
        self._fixed_turns = np.stack([np.concatenate([m @ a, m @ b, m @ c], axis=1).T for m in self._fixed])
        self._q_index = [model.joints[j].idx_q for j in range(1, model.njoints)]

    def _capsules(self) -> None:
        model = self.model
        joints, points, radii, links = [], [], [], []
        for capsule in self.description.capsules:
            frame = model.frames[self._frame_id(capsule.frame, f"capsule frame of {capsule.link}")]
            to_joint = self._turns[frame.parentJoint].T @ frame.placement.homogeneous
            ends = np.array([[*capsule.start, 1.0], [*capsule.end, 1.0]]) @ to_joint.T
            joints.append(frame.parentJoint)
            points.append(ends[:, :3])
            radii.append(capsule.radius_m)
            links.append(capsule.link)
        self.capsule_joint = np.array(joints)  # [L] the joint (0: the base) each capsule moves with
        self.capsule_points = np.stack(points)  # [L, 2, 3] in those joints' primed frames
        self.capsule_radii = np.array(radii)  # [L]
        self.capsule_links = links  # [L] names, as the description gives them
        # every end as a homogeneous point [2L, 4] and the joint it moves with [2L]
        self._end_points = np.concatenate([self.capsule_points, np.ones((len(links), 2, 1))], axis=2).reshape(-1, 4)
        end_joints = np.repeat(self.capsule_joint, 2)
        self._end_groups = [
            (joint, rows, self._end_points[rows])
            for joint in sorted(set(joints))
            for rows in [np.flatnonzero(end_joints == joint)]
        ]

    def joint_frames(
        self, q: np.ndarray, base_pose=None, *, base_field: str = "base_pose", world: tuple | None = None
    ) -> np.ndarray:
        """Primed joint frames in the world frame for checked joint states [N, dof], by vectorised
        forward kinematics: [njoints, 4, 3, N], indexed (joint (0: the base), column, row,
        configuration), so entry [j, c, r, n] is row r of column c of joint j's 3 x 4 [R | t].

        Column-major with the configurations last, each joint is one BLAS product
        ([12, 4] @ [4, 3 N]) and three operations on contiguous blocks; numpy's stacked matmul of many
        4 x 4 matrices is several times slower.
        """
        n = len(q)
        rotation, translation = world if world is not None else base_transform(base_pose, base_field)
        frames = np.empty((len(self._parents) + 1, 4, 3, n))
        frames[0, :3] = rotation.T[:, :, None]
        frames[0, 3] = translation[:, None]
        angles = np.ascontiguousarray(q[:, self._q_index].T)  # [dof, N]
        cos, sin = np.cos(angles), np.sin(angles)
        terms = np.empty((12, 3 * n))
        scratch = np.empty((4, 3, n))
        for j, parent in enumerate(self._parents, start=1):
            # F M Rz(q) = cos(q) F M A + sin(q) F M B + F M C: one product with [MA | MB | MC]^T
            np.matmul(self._fixed_turns[j - 1], frames[parent].reshape(4, 3 * n), out=terms)
            split = terms.reshape(3, 4, 3, n)
            out = frames[j]
            np.multiply(cos[j - 1], split[0], out=out)
            np.multiply(sin[j - 1], split[1], out=scratch)
            out += scratch
            out += split[2]
        return frames

    def capsule_ends(
        self, q: np.ndarray, base_pose=None, *, base_field: str = "base_pose", world: tuple | None = None
    ) -> np.ndarray:
        """World-frame ends [L, 2, 3, N] (capsule, end, coordinate, configuration) of every capsule's
        segment for checked joint states [N, dof]: the layout the clearance computation reads.
        ``world``: the base's (rotation, translation) from ``base_transform``, checked once by the caller."""
        frames = self.joint_frames(q, base_pose, base_field=base_field, world=world)
        n = len(q)
        ends = np.empty((2 * len(self.capsule_links), 3, n))
        for joint, rows, points in self._end_groups:  # points [m, 4] homogeneous, in the joint's frame
            ends[rows] = (points @ frames[joint].reshape(4, 3 * n)).reshape(len(rows), 3, n)
        return ends.reshape(len(self.capsule_links), 2, 3, n)

    def chain(self) -> dict:
        """The arm as ``joint_frames`` evaluates it, for clients that draw it (the /ui page): each joint's
        parent (0: the base), its constant placement M' (4 x 4, row-major) after which it turns about
        z, and each capsule's segment in its joint's frame."""
        return {
            "parents": list(self._parents),
            "placements": [np.round(m, 9).ravel().tolist() for m in self._fixed],
            "capsules": [
                {"link": link, "joint": int(joint), "from": np.round(ends[0], 9).tolist(),
                 "to": np.round(ends[1], 9).tolist(), "radius_m": float(radius)}
                for link, joint, ends, radius in zip(
                    self.capsule_links, self.capsule_joint, self.capsule_points, self.capsule_radii
                )
            ],
        }

    def capsule_segments(self, q: np.ndarray, base_pose=None, *, base_field: str = "base_pose") -> np.ndarray:
        """World-frame ends [N, L, 2, 3] of every capsule's segment for checked joint states [N, dof]."""
        return self.capsule_ends(q, base_pose, base_field=base_field).transpose(3, 0, 1, 2)


def _rotation_onto_z(axis: np.ndarray) -> np.ndarray:
    """A rotation Q with Q @ z = ``axis`` (unit)."""
    z = np.array([0.0, 0.0, 1.0])
    if np.allclose(axis, z):
        return np.eye(3)
    if np.allclose(axis, -z):
        return np.diag([1.0, -1.0, -1.0])
    v = np.cross(z, axis)
    angle = np.arctan2(np.linalg.norm(v), float(z @ axis))
    return pin.exp3(v / np.linalg.norm(v) * angle)
