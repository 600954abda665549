"""A synthetic upper body: torso posture + two-bone arm IK, rendered as CoMaD's markers.

A person is planned as smooth channels (root position on the floor, heading, forward lean, side lean,
upper-body twist) and one keyframe track per hand. Hand keyframes are either world points (an object,
a handover point) or points fixed to the torso (the resting hand), so a resting hand moves with the
body. Arms are solved per frame with a two-bone IK whose elbow swings down and out, so segment lengths
are exact and plausible: upper arm 0.26-0.30 m, forearm 0.23-0.27 m, wrist-hand 0.065-0.08 m.

Frames: world z-up; the torso frame has x forward, y to the person's left, z up.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from interact.data.motion import Channel, excursions, minjerk, reach_duration, smooth_noise

SIDES = ("L", "R")
_SIGN = {"L": 1.0, "R": -1.0}
REACH_MARGIN = 0.93  # a reach target is comfortable when the wrist is within this share of arm length


@dataclass(frozen=True)
class BodyShape:
    """One person's proportions (metres)."""

    hip_height: float = 1.0  # pivot of the torso (hip joint height)
    spine: float = 0.48  # hip pivot -> top of the spine
    shoulder_half_width: float = 0.18
    upper_arm: float = 0.28
    forearm: float = 0.25
    hand: float = 0.072  # wrist marker -> hand marker
    handedness: str = "R"

    @staticmethod
    def sample(rng: np.random.Generator) -> "BodyShape":
        size = rng.uniform(0.92, 1.08)  # one scale for the whole person, plus small independent jitter
        return BodyShape(
            hip_height=float(0.97 * size * rng.uniform(0.97, 1.03)),
            spine=float(0.48 * size * rng.uniform(0.96, 1.04)),
            shoulder_half_width=float(0.175 * size * rng.uniform(0.94, 1.06)),
            upper_arm=float(np.clip(0.28 * size * rng.uniform(0.97, 1.03), 0.25, 0.30)),
            forearm=float(np.clip(0.25 * size * rng.uniform(0.96, 1.04), 0.23, 0.27)),
            hand=float(rng.uniform(0.065, 0.08)),
            handedness="R" if rng.random() < 0.85 else "L",
        )

    @property
    def arm_reach(self) -> float:
        return self.upper_arm + self.forearm


def _rot_z(a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    z, o = np.zeros_like(a), np.ones_like(a)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2)


def _rot_y(a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    z, o = np.zeros_like(a), np.ones_like(a)
    return np.stack([np.stack([c, z, s], -1), np.stack([z, o, z], -1), np.stack([-s, z, c], -1)], -2)


def _rot_x(a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    z, o = np.zeros_like(a), np.ones_like(a)
    return np.stack([np.stack([o, z, z], -1), np.stack([z, c, -s], -1), np.stack([z, s, c], -1)], -2)


def torso_rotation(heading, lean, side, twist) -> np.ndarray:
    """Upper-body rotation [..., 3, 3]: yaw (heading + twist), then forward lean, then side lean (left +)."""
    heading, lean, side, twist = np.broadcast_arrays(*(np.asarray(v, np.float64) for v in (heading, lean, side, twist)))
    return _rot_z(heading + twist) @ _rot_y(lean) @ _rot_x(-side)


def _normalize(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-9)


# Torso-frame points (x forward, y left, z up) relative to the hip pivot, as functions of the shape.
def _shoulder_local(shape: BodyShape, side: str) -> np.ndarray:
    return np.array([0.0, _SIGN[side] * shape.shoulder_half_width, shape.spine - 0.05])


def rest_hand_local(shape: BodyShape, side: str) -> np.ndarray:
    """Where a relaxed working hand sits: in front of the belly, elbow bent."""
    return np.array([0.30, _SIGN[side] * (shape.shoulder_half_width - 0.04), shape.spine - 0.43])


@dataclass
class HandTrack:
    """Keyframes of one hand: ("body", local xyz) or ("world", xyz), each reached by a min-jerk step."""

    first: tuple
    keys: list = field(default_factory=list)  # (t0, duration, (frame, xyz))
    goal: tuple = None
    busy_until: float = 0.0

    def __post_init__(self) -> None:
        self.goal = self.first

    def move_to(self, target: tuple, t0: float, duration: float) -> float:
        self.keys.append((float(t0), max(float(duration), 1e-3), target))
        self.goal = target
        self.busy_until = t0 + duration
        return t0 + duration


class BodyPlan:
    """The plan of one person's motion over an episode; ``render`` turns it into joint positions."""

    def __init__(self, shape: BodyShape, root_xy, heading: float):
        self.shape = shape
        self.home_xy = np.asarray(root_xy, np.float64)
        self.home_heading = float(heading)
        self.root = Channel(self.home_xy)
        self.heading = Channel(np.float64(heading))
        self.lean = Channel(np.float64(0.0))
        self.side = Channel(np.float64(0.0))
        self.twist = Channel(np.float64(0.0))
        self.hands = {s: HandTrack(("body", rest_hand_local(shape, s))) for s in SIDES}
        # a circling hand (stirring): level 0..1 times a circle of this radius and frequency
        self.circle_level = {s: Channel(np.float64(0.0)) for s in SIDES}
        self.circle_radius = 0.05
        self.circle_hz = 1.0

    # --- geometry at one instant (for planning) -----------------------------------------------------

    def _frame_at(self, t: float, root=None, lean=None, side=None, twist=None):
        root = self.root.value(t) if root is None else np.asarray(root)
        heading = float(self.heading.value(t))
        lean = float(self.lean.value(t)) if lean is None else lean
        side_v = float(self.side.value(t)) if side is None else side
        twist = float(self.twist.value(t)) if twist is None else twist
        pivot = np.array([root[0], root[1], self.shape.hip_height])
        return pivot, torso_rotation(heading, lean, side_v, twist)

    def body_point(self, local, t: float) -> np.ndarray:
        """A torso-frame point in the world at time ``t`` (with the plan as it stands)."""
        pivot, rot = self._frame_at(t)
        return pivot + rot @ np.asarray(local)

    def hand_goal_world(self, side: str, t: float) -> np.ndarray:
        frame, xyz = self.hands[side].goal
        return np.asarray(xyz) if frame == "world" else self.body_point(xyz, t)

    def bearing(self, point, t: float) -> float:
        """Angle of ``point`` from the person's heading (left positive), at time ``t``."""
        root = self.root.value(t)
        d = np.asarray(point)[:2] - root
        return float(np.arctan2(d[1], d[0]) - self.heading.value(t) + np.pi) % (2 * np.pi) - np.pi

    def local_of(self, point, t: float) -> np.ndarray:
        """``point`` in the person's heading frame at ``t``: x ahead, y to the left, z up (from the floor)."""
        root = self.root.value(t)
        h = float(self.heading.value(t))
        d = np.asarray(point, np.float64) - np.array([root[0], root[1], 0.0])
        c, s = np.cos(h), np.sin(h)
        return np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1], d[2]])

    def posture_for(self, side: str, target, t: float) -> tuple[float, float, float, float]:
        """(lean, side lean, twist, step) that bring ``target`` within comfortable reach of ``side``'s hand.

        Small leans come first, then a short step towards the target, then deeper leans.
        """
        shape = self.shape
        target = np.asarray(target, np.float64)
        bearing = self.bearing(target, t)
        twist = float(np.clip(0.6 * bearing, -0.7, 0.7))
        root = self.root.value(t)
        ahead = target[:2] - root
        dist = np.linalg.norm(ahead)
        direction = ahead / max(dist, 1e-9)
        lateral = self.local_of(target, t)[1]
        limit = REACH_MARGIN * shape.arm_reach + 0.8 * shape.hand
        best = None
        for step in (0.0, 0.12, 0.24, 0.36):
            for lean in np.linspace(0.0, 0.8, 17):
                if step > 0 and lean > 0.45:
                    break
                side_lean = float(np.clip(0.25 * lean * np.sign(lateral) * min(abs(lateral) / 0.4, 1.0), -0.15, 0.15))
                pivot, rot = self._frame_at(t, root=root + step * direction, lean=lean, side=side_lean, twist=twist)
                shoulder = pivot + rot @ _shoulder_local(shape, side)
                if np.linalg.norm(target - shoulder) <= limit:
                    cost = lean + 2.5 * step
                    if best is None or cost < best[0]:
                        best = (cost, lean, side_lean, twist, step)
                    break
        if best is None:
            return 0.8, 0.0, twist, 0.36
        return best[1], best[2], best[3], best[4]

    # --- actions ------------------------------------------------------------------------------------

    def reach(self, side: str, target, t0: float, rng: np.random.Generator, duration: float | None = None,
              posture: bool = True) -> float:  # fmt: skip
        """Move ``side``'s hand to the world point ``target`` from ``t0``; returns the arrival time.

        The torso leans, twists and (if needed) steps with the reach, starting a little later, so the
        target is within reach on arrival.
        """
        start = self.hand_goal_world(side, t0)
        if duration is None:
            duration = reach_duration(float(np.linalg.norm(np.asarray(target) - start)), rng)
        t_arrive = self.hands[side].move_to(("world", np.asarray(target, np.float64)), t0, duration)
        if posture:
            lean, side_lean, twist, step = self.posture_for(side, target, t_arrive)
            lag = rng.uniform(0.0, 0.1)
            body_t = t0 + lag
            body_d = max(duration - lag + rng.uniform(-0.05, 0.1), 0.3)
            self.lean.move_to(lean, body_t, body_d)
            self.side.move_to(side_lean, body_t, body_d)
            self.twist.move_to(twist, body_t, body_d)
            if step > 0:
                ahead = np.asarray(target)[:2] - self.home_xy
                direction = ahead / max(np.linalg.norm(ahead), 1e-9)
                self.root.move_to(self.home_xy + step * direction, body_t, body_d)
        return t_arrive

    def carry(self, side: str, target, t0: float, rng: np.random.Generator, duration: float | None = None) -> float:
        """Move a held object to ``target`` (a reach that starts from wherever the hand is going)."""
        return self.reach(side, target, t0, rng, duration)

    def rest(self, side: str, t0: float, rng: np.random.Generator, duration: float | None = None,
             relax_body: bool = True) -> float:  # fmt: skip
        """Bring ``side``'s hand back to its resting place; the torso straightens and steps back."""
        local = rest_hand_local(self.shape, side) + rng.normal(0.0, 0.015, 3)
        start = self.hand_goal_world(side, t0)
        if duration is None:
            duration = reach_duration(float(np.linalg.norm(self.body_point(local, t0) - start)), rng)
        t_end = self.hands[side].move_to(("body", local), t0, duration)
        other = "R" if side == "L" else "L"
        if relax_body and self.hands[other].goal[0] == "body":
            body_d = duration + rng.uniform(0.0, 0.2)
            self.lean.move_to(rng.normal(0.0, 0.02), t0, body_d)
            self.side.move_to(rng.normal(0.0, 0.01), t0, body_d)
            self.twist.move_to(rng.normal(0.0, 0.03), t0, body_d)
            self.root.move_to(self.home_xy + rng.normal(0.0, 0.01, 2), t0, body_d)
        return t_end

    def circle(self, side: str, level: float, t0: float, duration: float, radius: float, hz: float) -> None:
        """Fade a small horizontal circling of ``side``'s hand (stirring) to ``level`` (0..1)."""
        self.circle_radius, self.circle_hz = radius, hz
        self.circle_level[side].move_to(level, t0, duration)

    def free_hand(self, target, t: float) -> str:
        """The hand a person would use for ``target``: the one on its side, else the preferred hand."""
        lateral = self.local_of(target, t)[1]
        if abs(lateral) < 0.08:
            return self.shape.handedness
        return "L" if lateral > 0 else "R"

    # --- rendering ----------------------------------------------------------------------------------

    def render(self, t: np.ndarray, rng: np.random.Generator, sway: float = 0.01,
               hand_wander: float = 0.025, gestures_hz: float = 0.0, gesture_m: tuple = (0.1, 0.3),
               shifts_hz: float = 0.0, shift_m: tuple = (0.05, 0.25)) -> dict[str, np.ndarray]:  # fmt: skip
        """Joint and marker positions at times ``t`` [T]: a dict of name -> [T, 3] (no marker noise).

        ``hand_wander`` keeps the hands from ever being perfectly still between reaches: recorded
        people's wrists move at a median 0.2-0.3 m/s, not 0.06 as a still hand between reaches would.
        ``gestures_hz`` and ``shifts_hz``: occasional excursions of each hand and of the body's root
        (``motion.excursions``), the larger movements recorded people make besides the task.
        """
        shape = self.shape
        n = len(t)
        idle = self._free("L", t) * self._free("R", t)  # both hands resting: the body may shift too
        root = self.root.at(t) + smooth_noise(rng, t, (2,), sway) + idle[:, None] * excursions(rng, t, shifts_hz, shift_m, (2,))
        heading = self.heading.at(t) + smooth_noise(rng, t, (), 0.02)
        lean = self.lean.at(t) + smooth_noise(rng, t, (), 0.015)
        side = self.side.at(t) + smooth_noise(rng, t, (), 0.01)
        twist = self.twist.at(t) + smooth_noise(rng, t, (), 0.02)
        pivot = np.concatenate([root, np.full((n, 1), shape.hip_height)], axis=1)
        pivot[:, 2] += smooth_noise(rng, t, (), 0.004, 0.2, 0.4)  # breathing / knee give
        rot = torso_rotation(heading, lean, side, twist)

        def body(local) -> np.ndarray:
            return pivot + np.einsum("tij,j->ti", rot, np.asarray(local, np.float64))

        out = {"BackTop": body([-0.07, 0.0, shape.spine])}
        for s in SIDES:
            shoulder = body(_shoulder_local(shape, s))
            hand = (self._hand_path(s, t, body) + smooth_noise(rng, t, (3,), hand_wander, 0.2, 1.2)
                    + self._free(s, t)[:, None] * excursions(rng, t, gestures_hz, gesture_m))
            elbow, wrist, hand = arm_ik(shoulder, hand, rot, shape, s)
            lateral = rot[:, :, 1] * _SIGN[s]
            out[f"{s}ShoulderBack"] = shoulder + body([-0.06, 0.0, 0.02]) - pivot
            out[f"{s}ElbowOut"] = elbow + 0.03 * lateral
            out[f"{s}WristOut"] = wrist
            out[f"{s}HandOut"] = hand
            out[f"{s}ShoulderTop"] = shoulder + body([0.0, 0.0, 0.05]) - pivot
            out[f"{s}UArmHigh"] = shoulder + 0.35 * (elbow - shoulder) + 0.04 * lateral
            out[f"{s}WristIn"] = wrist + 0.05 * _normalize(np.cross(wrist - elbow, rot[:, :, 2])) * -_SIGN[s]
            out[f"Waist{s}Back"] = body([-0.11, _SIGN[s] * 0.12, 0.0])
            out[f"Waist{s}Front"] = body([0.11, _SIGN[s] * 0.14, 0.0])
        out["HeadTop"] = body([0.0, 0.0, shape.spine + 0.28])
        out["HeadFront"] = body([0.1, 0.0, shape.spine + 0.2])
        out["HeadSide"] = body([0.02, 0.08, shape.spine + 0.2])
        out["Chest"] = body([0.11, 0.0, shape.spine - 0.17])
        out["BackLeft"] = body([-0.12, 0.1, shape.spine - 0.2])
        out["BackRight"] = body([-0.12, -0.1, shape.spine - 0.22])
        return out

    def _free(self, side: str, t: np.ndarray, ramp_s: float = 0.3) -> np.ndarray:
        """1 while ``side``'s hand is at or on its way to rest, 0 while it works at a world point
        (reaching, holding, carrying), with ``ramp_s`` ramps between: where excursions may happen."""
        track = self.hands[side]
        free = np.full(len(t), float(track.first[0] == "body"))
        for t0, _, (frame, _) in sorted(track.keys, key=lambda k: k[0]):
            free[t >= t0] = float(frame == "body")
        if len(t) > 1:
            n = max(int(ramp_s / max(float(t[1] - t[0]), 1e-9)), 1)
            free = np.convolve(np.pad(free, (n // 2, n - 1 - n // 2), mode="edge"), np.ones(n) / n, mode="valid")
        return free

    def _hand_path(self, side: str, t: np.ndarray, body) -> np.ndarray:
        """Superposed min-jerk steps between keyframes, each keyframe evaluated along the rendered body."""
        track = self.hands[side]
        level = self.circle_level[side].at(t)
        angle = 2 * np.pi * self.circle_hz * t
        circling = self.circle_radius * level[:, None] * np.stack(
            [np.cos(angle), np.sin(angle), 0.2 * np.sin(2 * angle)], axis=1
        )

        def where(target) -> np.ndarray:
            frame, xyz = target
            return body(xyz) if frame == "body" else np.broadcast_to(np.asarray(xyz, np.float64), (len(t), 3))

        previous = where(track.first)
        path = previous.copy()
        for t0, duration, target in track.keys:
            current = where(target)
            path += minjerk((t - t0) / duration)[:, None] * (current - previous)
            previous = current
        return path + circling


def arm_ik(shoulder: np.ndarray, hand: np.ndarray, rot: np.ndarray, shape: BodyShape, side: str):
    """Elbow, wrist and (reachable) hand [T, 3] for a hand target, with the elbow down and out.

    The hand points along the shoulder->hand direction tipped downwards; targets beyond reach are
    pulled in along the shoulder->wrist line.
    """
    a, b, c = shape.upper_arm, shape.forearm, shape.hand
    direction = _normalize(_normalize(hand - shoulder) + np.array([0.0, 0.0, -0.6]))
    wrist = hand - c * direction
    d = wrist - shoulder
    dist = np.linalg.norm(d, axis=-1, keepdims=True)
    clamped = np.clip(dist, abs(a - b) + 0.08, a + b - 0.005)
    u = d / np.maximum(dist, 1e-9)
    wrist = shoulder + u * clamped
    hand = wrist + c * direction
    cos_alpha = np.clip((a * a + clamped**2 - b * b) / (2 * a * clamped), -1.0, 1.0)
    sin_alpha = np.sqrt(1.0 - cos_alpha**2)
    pole = np.einsum("tij,j->ti", rot, np.array([-0.25, _SIGN[side] * 0.55, -1.0]))
    perp = _normalize(pole - np.sum(pole * u, axis=-1, keepdims=True) * u)
    elbow = shoulder + a * cos_alpha * u + a * sin_alpha * perp
    return elbow, wrist, hand
