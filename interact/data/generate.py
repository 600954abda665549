"""Procedural two-agent interactions in CoMaD's format, built so that conditioning on the partner matters.

CoMaD itself cannot be downloaded here, so this module writes stand-in episodes with the same layout,
rates, markers and frames. In every task the person's choice of goal (or of timing, or of which way to
move) depends on the partner's or the robot's goal, and that goal shows only in the partner's future
motion, so a model that sees the partner's planned action can forecast the person better than one
that does not. ``info`` (written to ``scene.json``) records who went where and when.

Human-human tasks (kind "HH"), Person_1 and Person_2 both simulated people:
- ``handover``: the giver picks an object up on its side and brings it to a meeting point that varies
  (sideways, height, how far across); the receiver reacts after 0.15-0.6 s and reaches for that point
  with the hand on its side. The meeting point is visible only in the giver's motion.
- ``tabletop`` (table setting): 2 or 3 shared objects mid-table. A leader takes one at random; the
  follower takes the object nearest its own hand among those the leader is not taking. Both carry
  them to their own places. Start order and gaps vary, sometimes the two start together.
- ``react`` (reactive stirring): one stirs a pot; the other comes in from the left or the right of the
  pot to pour. The stirrer pulls the spoon back and leans (sometimes steps) away from the side the pourer
  comes from, 0.2-0.45 s after the pourer starts, and resumes when the pourer leaves.

Human-robot tasks (kind "HR"), the robot a Franka FR3 moved through IK and smooth joint trajectories,
its points from forward kinematics; ``teleop`` is the tele-operator's wrist and hand that led it:
- ``cabinet``: two objects on a cabinet shelf, one near the person, one far. The robot comes in to
  the middle of the shelf, then takes one at random; if it takes the far one the person takes the
  near one (0.15-0.45 s after the robot's choice shows), if it takes the near one the person waits
  (or, having started first, aborts the reach) and sometimes takes the far one once the robot has
  left.
- ``cart``: the robot brings objects from its table to one of 2-3 cart slots; the person takes the
  object from the slot the robot filled, after the robot has withdrawn. Sometimes the person goes
  first, and the robot waits and then refills the slot the person emptied.
- ``tabletop``: two objects between them; each takes one, never the same. Usually the robot moves in
  first (above the middle, then down to its choice) and the person goes for the other once the choice
  shows; sometimes the person goes first and the robot takes the other.

Bodies have plausible proportions (see ``body``), hands follow minimum-jerk reaches at 0.5-1.5 m/s
peak, torsos lean, twist and step with the reach, reaction delays and gaps vary, and markers carry
2-4 mm of noise and occasional dropouts (stored as 0, as in CoMaD). Each scene is placed at a random
position and heading in the world (z-up, metres). Everything is seeded: the same seed gives the same
episodes, bit for bit, whatever the number of worker processes.
"""

from __future__ import annotations

import copy
import os
import time
import zlib
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from interact.contract import CAPTURE_RATE_HZ, HUMAN_JOINTS
from interact.data.body import SIDES, BodyPlan, BodyShape
from interact.data.comad import HH_MARKERS, HR_PERSON_POINTS, Episode, write_episode
from interact.data.robot import IKError, RobotArm, teleop_from_robot
from interact.data.windows import split_counts

# recorded H-R episodes are 3-15 s of nearly continuous action (the CoMaD snapshot: the person moves
# in 125 of its 128 windows), so H-R cycles follow each other closely
HR_GAP_S = (0.05, 0.5)  # from the end of one cycle to the next
HR_FIRST_S = (0.2, 0.9)  # the first cycle's start

HH_TASKS = ("handover", "tabletop", "react")
HR_TASKS = ("cabinet", "cart", "tabletop", "handover", "react")
TASKS = {"HH": HH_TASKS, "HR": HR_TASKS}
N_SUBJECTS = 16  # a fixed pool of simulated subjects; each keeps its proportions across episodes
_SUBJECT_SEED = 20231121


@dataclass(frozen=True)
class Options:
    """Knobs of the generator; the defaults aim at CoMaD-like data."""

    duration_s: tuple[float, float] = (8.0, 20.0)
    # calibrated against the recorded CoMaD and mocap clips (benchmarks/results/accuracy.md, "generated
    # vs recorded motion"): 1-3 mm of jitter at 15 Hz
    marker_noise_m: tuple[float, float] = (0.0005, 0.002)  # white noise per marker, drawn per episode
    dropout_prob: float = 0.15  # chance per person per episode of one marker gap (stored as 0)
    # CoMaD's recordings repeat whole frames: the snapshot holds every point for 15-20 capture frames
    # (0.13-0.17 s) every 25-45 frames, then jumps to the current pose (42% of its frames are repeats)
    stall_prob: float = 0.6  # chance per episode that the recording stalls like that
    # recorded people are rarely still: their wrists travel a median 0.3 m in 1 s (0.08 with hands
    # resting between reaches), so hands and body wander around their plan
    hand_wander_m: tuple[float, float] = (0.025, 0.025)  # RMS, drawn per episode and person
    sway_m: tuple[float, float] = (0.01, 0.01)  # the body's horizontal wander, RMS
    gestures_hz: tuple[float, float] = (0.3, 0.7)  # hand excursions per second (see motion.excursions)
    gesture_m: tuple[float, float] = (0.15, 0.35)
    shifts_hz: tuple[float, float] = (0.3, 0.6)  # weight shifts and small steps of the body per second
    shift_m: tuple[float, float] = (0.1, 0.35)
    stall_frames: tuple[int, int] = (10, 21)  # length of one hold, capture frames
    stall_gap_frames: tuple[int, int] = (8, 40)  # recorded frames between two holds
    random_frame: bool = True  # place each scene at a random position and heading
    robot: str = "fr3"


def subject_shape(subject: int) -> BodyShape:
    return BodyShape.sample(np.random.default_rng([_SUBJECT_SEED, subject]))


def _episode_rng(seed: int, kind: str, task: str, index: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([seed, zlib.crc32(kind.encode()), zlib.crc32(task.encode()), index]))


# --- scene helpers ---------------------------------------------------------------------------------


class _Scene:
    """The person at the origin facing +x; the partner or robot across a table at x = ``across``."""

    def __init__(self, rng: np.random.Generator, kind: str, duration: float):
        self.rng = rng
        self.kind = kind
        self.duration = duration
        self.table_z = float(rng.uniform(0.74, 0.9))
        subjects = rng.choice(N_SUBJECTS, size=2, replace=False)
        self.subjects = [int(s) for s in subjects]
        self.person = BodyPlan(subject_shape(self.subjects[0]), [0.0, 0.0], 0.0)
        self.partner: BodyPlan | None = None
        self.robot: RobotArm | None = None
        self.info: dict = {"task": None, "kind": kind, "cycles": []}

    def add_partner(self, across: float) -> BodyPlan:
        self.across = across
        self.partner = BodyPlan(subject_shape(self.subjects[1]), [across, self.rng.normal(0, 0.05)], np.pi)
        return self.partner

    def add_robot(self, across: float, lateral: float = 0.0) -> RobotArm:
        self.across = across
        self.robot = RobotArm([across, lateral, self.table_z], np.pi + self.rng.normal(0.0, 0.05))
        return self.robot

    @staticmethod
    def ahead_of(plan: BodyPlan, ahead: float, left: float, z: float) -> np.ndarray:
        """A world point ``ahead`` in front of and ``left`` of a person's home spot."""
        h = plan.home_heading
        c, s = np.cos(h), np.sin(h)
        x0, y0 = plan.home_xy
        return np.array([x0 + c * ahead - s * left, y0 + s * ahead + c * left, z])

    def place_spot(self, plan: BodyPlan, side: str) -> np.ndarray:
        """Where a person puts down what it took: on its own side of the table, mostly on the side of
        the hand that holds it."""
        rng = self.rng
        if rng.random() < 0.85:
            left = (1.0 if side == "L" else -1.0) * rng.uniform(0.12, 0.4)
        else:
            left = (-1.0 if side == "L" else 1.0) * rng.uniform(0.0, 0.15)
        return self.ahead_of(plan, rng.uniform(0.3, 0.42), left, self.table_z + 0.06)

    def take_and_place(self, plan: BodyPlan, side: str, target, t0: float, place=None, hold=None,
                       arrived: float | None = None) -> dict:  # fmt: skip
        """Reach ``target``, grasp, carry to ``place`` (own side by default), let go, rest. Event times.

        ``arrived``: the hand is already on its way to ``target`` and gets there at this time.
        """
        rng = self.rng
        t_arrive = plan.reach(side, target, t0, rng) if arrived is None else arrived
        t_leave = t_arrive + (rng.uniform(0.15, 0.45) if hold is None else hold)
        place = self.place_spot(plan, side) if place is None else place
        t_placed = plan.carry(side, place, t_leave, rng)
        t_rest = plan.rest(side, t_placed + rng.uniform(0.1, 0.3), rng)
        return {"start": t0, "arrive": t_arrive, "leave": t_leave, "placed": t_placed, "rest": t_rest}


# --- human-human tasks -------------------------------------------------------------------------------


def _hh_handover(scene: _Scene) -> None:
    rng = scene.rng
    across = rng.uniform(1.05, 1.4)
    partner = scene.add_partner(across)
    people = [scene.person, partner]
    giver = int(rng.integers(2))
    t = rng.uniform(0.3, 1.0)
    while t < scene.duration - 3.0:
        g, r = people[giver], people[1 - giver]
        pick = scene.ahead_of(g, rng.uniform(0.3, 0.45), rng.uniform(-0.35, 0.35), scene.table_z + 0.06)
        hand_g = g.free_hand(pick, t)
        t_pick = g.reach(hand_g, pick, t, rng)
        t_go = t_pick + rng.uniform(0.2, 0.5)
        frac = rng.uniform(0.4, 0.65)  # how far the giver brings it across
        g0, r0 = np.append(g.home_xy, 0.0), np.append(r.home_xy, 0.0)
        meet = g0 + frac * (r0 - g0)
        meet[1] += rng.uniform(-0.32, 0.32)
        meet[2] = rng.uniform(0.95, 1.25)
        t_meet_g = g.carry(hand_g, meet, t_go, rng)
        anticipating = rng.random() < 0.2
        delay = rng.uniform(-0.1, 0.15) if anticipating else rng.uniform(0.15, 0.6)
        t_r = t_go + delay
        towards_r = (r0 - g0) / np.linalg.norm(r0 - g0)
        grab = meet + 0.05 * towards_r + rng.normal(0.0, 0.01, 3)
        hand_r = r.free_hand(grab, t_r)
        t_meet_r = r.reach(hand_r, grab, t_r, rng, duration=max(t_meet_g - t_r + rng.uniform(-0.1, 0.3), 0.5))
        t_swap = max(t_meet_g, t_meet_r) + rng.uniform(0.15, 0.4)
        g.rest(hand_g, t_swap, rng)
        placed = scene.take_and_place(
            r, hand_r, grab, t_r, hold=t_swap - t_meet_r + rng.uniform(0.0, 0.15), arrived=t_meet_r
        )
        scene.info["cycles"].append(
            {
                "giver": "person" if giver == 0 else "partner",
                "meet_pos": meet.tolist(),
                "giver_hand": hand_g,
                "receiver_hand": hand_r,
                "giver_start": t, "carry_start": t_go, "giver_arrive": t_meet_g,
                "receiver_start": t_r, "receiver_arrive": t_meet_r, "swap": t_swap,
            }
        )  # fmt: skip
        t = max(placed["rest"], t_swap + 0.5) + rng.uniform(0.2, 1.2)
        if rng.random() < 0.6:
            giver = 1 - giver


def _objects_row(scene: _Scene, k: int, centre_x: float) -> np.ndarray:
    rng = scene.rng
    spacing = rng.uniform(0.25, 0.34) if k == 3 else rng.uniform(0.32, 0.55)
    ys = (np.arange(k) - (k - 1) / 2) * spacing + rng.normal(0.0, 0.03)
    xs = centre_x + rng.normal(0.0, 0.04, k)
    return np.stack([xs, ys, np.full(k, scene.table_z + 0.05)], axis=1)


def _nearest_free(plan: BodyPlan, objects: np.ndarray, taken: int, t: float) -> int:
    """The object nearest to ``plan``'s hands at rest, other than ``taken``."""
    hands = np.stack([plan.hand_goal_world(s, t) for s in SIDES])
    dist = np.linalg.norm(objects[:, None, :] - hands[None], axis=-1).min(axis=1)
    dist[taken] = np.inf
    return int(np.argmin(dist))


def _hh_tabletop(scene: _Scene) -> None:
    rng = scene.rng
    across = rng.uniform(1.1, 1.35)
    partner = scene.add_partner(across)
    people = [scene.person, partner]
    k = int(rng.choice([2, 3]))
    base_objects = _objects_row(scene, k, across / 2)
    scene.info["n_objects"] = k
    t = rng.uniform(0.3, 1.0)
    while t < scene.duration - 2.5:
        objects = base_objects + np.append(rng.normal(0.0, 0.025, (k, 2)), np.zeros((k, 1)), axis=1)
        leader = int(rng.integers(2))
        lead, follow = people[leader], people[1 - leader]
        j_lead = int(rng.integers(k))
        r = rng.random()
        gap = rng.uniform(-0.2, 0.2) if r < 0.3 else rng.uniform(0.2, 0.9)
        t_lead, t_follow = t, t + gap
        j_follow = _nearest_free(follow, objects, j_lead, t_follow)
        hand_l = lead.free_hand(objects[j_lead], t_lead)
        hand_f = follow.free_hand(objects[j_follow], t_follow)
        ev_l = scene.take_and_place(lead, hand_l, objects[j_lead] + rng.normal(0, 0.01, 3), t_lead)
        ev_f = scene.take_and_place(follow, hand_f, objects[j_follow] + rng.normal(0, 0.01, 3), t_follow)
        goals = {0: j_lead, 1: j_follow} if leader == 0 else {0: j_follow, 1: j_lead}
        events = {0: ev_l, 1: ev_f} if leader == 0 else {0: ev_f, 1: ev_l}
        scene.info["cycles"].append(
            {
                "objects_pos": objects.tolist(),
                "leader": "person" if leader == 0 else "partner",
                "person_goal": goals[0], "partner_goal": goals[1],
                "person_start": events[0]["start"], "person_arrive": events[0]["arrive"],
                "partner_start": events[1]["start"], "partner_arrive": events[1]["arrive"],
            }
        )  # fmt: skip
        t = max(ev_l["rest"], ev_f["rest"]) + rng.uniform(0.2, 1.2)


def _stir_setup(scene: _Scene, stirrer: BodyPlan) -> tuple:
    """The stirrer reaches the pot and starts stirring: (hand, pot, radius, hz, left, first free time)."""
    rng = scene.rng
    hand_s = stirrer.shape.handedness
    pot = scene.ahead_of(stirrer, rng.uniform(0.34, 0.42), rng.normal(0.0, 0.04), scene.table_z + 0.14)
    radius, hz = rng.uniform(0.035, 0.06), rng.uniform(0.6, 1.1)
    t_in = stirrer.reach(hand_s, pot, rng.uniform(0.2, 0.6), rng)
    stirrer.circle(hand_s, 1.0, t_in - 0.2, 0.6, radius, hz)
    # the stirrer's left, as seen in the world: which way "left of the pot" is
    h = stirrer.home_heading
    left = np.array([-np.sin(h), np.cos(h), 0.0])
    return hand_s, pot, radius, hz, left, t_in


def _pour_point(scene: _Scene, pot: np.ndarray, left: np.ndarray) -> tuple[float, np.ndarray]:
    """Which side the pourer comes in from (+1: the stirrer's left) and where it pours."""
    rng = scene.rng
    from_side = float(rng.choice([-1.0, 1.0]))
    return from_side, pot + from_side * rng.uniform(0.1, 0.2) * left + np.array([0.0, 0.0, rng.uniform(0.12, 0.22)])


def _dodge(scene: _Scene, stirrer: BodyPlan, stir: tuple, from_side: float, t_start: float, t_leave: float) -> dict:
    """The stirrer's reaction to a pourer that starts coming in at ``t_start`` and leaves at
    ``t_leave``: pull the spoon back and away from the pourer's side, lean (sometimes step) away,
    and go back to stirring once the pourer has gone. Event times and where the spoon went."""
    rng = scene.rng
    hand_s, pot, radius, hz, left, _ = stir
    h = stirrer.home_heading
    t_react = t_start + rng.uniform(0.2, 0.45)
    dodge = rng.uniform(0.1, 0.2)
    away = pot - from_side * dodge * left - 0.08 * np.array([np.cos(h), np.sin(h), 0.0])
    away[2] += rng.uniform(0.0, 0.06)
    react_d = rng.uniform(0.45, 0.8)
    stirrer.circle(hand_s, rng.uniform(0.0, 0.3), t_react, 0.4, radius, hz)
    stirrer.reach(hand_s, away, t_react, rng, duration=react_d, posture=False)
    stirrer.side.move_to(-from_side * rng.uniform(0.06, 0.14), t_react, react_d)
    stirrer.twist.move_to(-from_side * rng.uniform(0.05, 0.15), t_react, react_d)
    stepped = rng.random() < 0.5
    if stepped:
        stirrer.root.move_to(stirrer.home_xy - from_side * rng.uniform(0.05, 0.15) * left[:2], t_react, react_d + 0.1)
    t_resume = t_leave + rng.uniform(0.2, 0.5)
    t_stir = stirrer.reach(hand_s, pot, t_resume, rng, posture=False)
    stirrer.circle(hand_s, 1.0, t_stir - 0.2, 0.5, radius, hz)
    back_d = t_stir - t_resume + 0.1
    stirrer.side.move_to(0.0, t_resume, back_d)
    stirrer.twist.move_to(0.0, t_resume, back_d)
    if stepped:
        stirrer.root.move_to(stirrer.home_xy, t_resume, back_d + 0.1)
    return {"away_pos": away.tolist(), "stirrer_react": t_react, "stirrer_resume": t_resume,
            "stirrer_stir": t_stir, "stepped": stepped}


def _hh_react(scene: _Scene) -> None:
    rng = scene.rng
    across = rng.uniform(1.0, 1.3)
    partner = scene.add_partner(across)
    people = [scene.person, partner]
    stirrer_i = int(rng.integers(2))
    stirrer, pourer = people[stirrer_i], people[1 - stirrer_i]
    stir = _stir_setup(scene, stirrer)
    scene.info.update({"stirrer": "person" if stirrer_i == 0 else "partner", "pot_pos": stir[1].tolist()})
    t = stir[5] + rng.uniform(0.8, 2.0)
    while t < scene.duration - 3.0:
        from_side, pour = _pour_point(scene, stir[1], stir[4])
        hand_p = pourer.free_hand(pour, t)
        t_arrive = pourer.reach(hand_p, pour, t, rng)
        t_leave = t_arrive + rng.uniform(0.8, 1.8)
        pourer.circle(hand_p, 0.25, t_arrive, 0.3, 0.03, 0.5)  # tipping the bowl
        pourer.circle(hand_p, 0.0, t_leave - 0.2, 0.3, 0.03, 0.5)
        t_back = pourer.rest(hand_p, t_leave, rng)
        reaction = _dodge(scene, stirrer, stir, from_side, t, t_leave)
        scene.info["cycles"].append(
            {"from_side": from_side, "pour_pos": pour.tolist(), "pourer_start": t, "pourer_arrive": t_arrive,
             "pourer_leave": t_leave, **reaction}
        )  # fmt: skip
        t = max(t_back, reaction["stirrer_stir"]) + rng.uniform(0.5, 2.5)


# --- human-robot tasks -------------------------------------------------------------------------------


def _robot_drop(scene: _Scene) -> np.ndarray:
    """Where the robot puts what it took: on its own side, off to one side."""
    rng = scene.rng
    robot = scene.robot
    local = np.array([rng.uniform(0.1, 0.3), rng.choice([-1, 1]) * rng.uniform(0.35, 0.5), rng.uniform(0.1, 0.2)])
    return robot.to_world(local)


def _robot_take(scene: _Scene, target, approach, t0: float, place=None, via=None) -> dict:
    """The robot picks at ``target`` (through the staging point ``via``, if given), drops it off (its
    own side by default) and goes home. Event times."""
    rng = scene.rng
    robot = scene.robot
    events = robot.pick(target, approach, t0, rng, via=via)
    place = _robot_drop(scene) if place is None else place
    t_place = robot.move_to(place, [0.0, 0.0, -1.0], events["clear"] - 0.2, rng)
    t_release = t_place + rng.uniform(0.2, 0.4)
    events["placed"] = t_place
    events["home"] = robot.go_home(t_release, rng)
    return events


def _hr_cycles(scene: _Scene, cycle, t: float, margin: float = 2.5) -> None:
    """Run ``cycle(t) -> next t`` until the episode is over; a cycle with an unreachable robot goal is
    undone (person and robot plans both) and tried again a little later with new draws."""
    while t < scene.duration - margin:
        saved = (copy.deepcopy(scene.person), scene.robot.checkpoint(), len(scene.info["cycles"]))
        try:
            t = cycle(t)
        except IKError:
            scene.person = saved[0]
            scene.robot.restore(saved[1])
            del scene.info["cycles"][saved[2] :]
            scene.info["ik_retries"] = scene.info.get("ik_retries", 0) + 1
            t += 0.3


def _hr_cabinet(scene: _Scene) -> None:
    rng = scene.rng
    robot = scene.add_robot(rng.uniform(1.1, 1.3), rng.normal(0.0, 0.05))
    side = float(rng.choice([-1.0, 1.0]))  # the cabinet stands to the person's left (+1) or right
    shelf_y = side * rng.uniform(0.42, 0.52)
    shelf_z = rng.uniform(1.0, 1.3)
    into = np.array([0.0, side, -0.15])  # the robot reaches into the shelf, slightly downwards
    scene.info["cabinet_side"] = side

    def cycle(t: float) -> float:
        person = scene.person
        near = np.array([rng.uniform(0.4, 0.56), shelf_y, shelf_z + 0.06])
        far = np.array([rng.uniform(0.72, 0.86), shelf_y, shelf_z + 0.06])
        objects = np.stack([near, far])
        robot_goal = int(rng.integers(2))
        person_first = rng.random() < 0.35
        hand = person.free_hand(near, t)
        person_goal, aborted, person_start, person_arrive = None, False, None, None
        t_robot = t + rng.uniform(0.2, 0.7) if person_first else t
        # the arm comes in to the middle of the shelf first: its choice shows only after that
        stage = objects.mean(axis=0) + np.array([rng.normal(0.0, 0.04), -side * rng.uniform(0.12, 0.2), 0.02])
        r_ev = _robot_take(scene, objects[robot_goal] + np.array([0.0, -side * 0.02, 0.0]), into, t_robot, via=stage)
        t_end = r_ev["home"]
        if robot_goal == 1:  # the robot goes far: the person takes the near object
            person_start = t if person_first else r_ev["commit"] + rng.uniform(0.15, 0.45)
            p_ev = scene.take_and_place(person, hand, near, person_start)
            person_goal, person_arrive = 0, p_ev["arrive"]
            t_end = max(t_end, p_ev["rest"])
        elif person_first:  # both went for the near object: the person gives way
            person_start = t
            person.reach(hand, near, person_start, rng)
            person.rest(hand, t_robot + rng.uniform(0.3, 0.5), rng)
            aborted = True
        if robot_goal == 0 and rng.random() < 0.5:  # afterwards the person takes the far one
            t_late = r_ev["clear"] + rng.uniform(0.3, 0.7)
            p_ev = scene.take_and_place(person, hand, far, t_late)
            person_goal, person_start, person_arrive = 1, t_late, p_ev["arrive"]
            t_end = max(t_end, p_ev["rest"])
        scene.info["cycles"].append(
            {
                "objects_pos": objects.tolist(), "robot_goal": robot_goal, "person_goal": person_goal,
                "person_first": person_first, "aborted": aborted, "robot_start": t_robot,
                "robot_commit": r_ev["commit"], "robot_arrive": r_ev["arrive"], "person_start": person_start,
                "person_arrive": person_arrive,
            }
        )  # fmt: skip
        return t_end + rng.uniform(*HR_GAP_S)

    _hr_cycles(scene, cycle, rng.uniform(*HR_FIRST_S))


def _hr_cart(scene: _Scene) -> None:
    rng = scene.rng
    robot = scene.add_robot(rng.uniform(1.05, 1.2), rng.normal(0.0, 0.05))
    n_slots = int(rng.choice([2, 3]))
    cart_x, cart_z = rng.uniform(0.48, 0.58), rng.uniform(0.78, 0.95)
    ys = (np.arange(n_slots) - (n_slots - 1) / 2) * rng.uniform(0.2, 0.26)
    slots = np.stack([np.full(n_slots, cart_x), ys, np.full(n_slots, cart_z + 0.05)], axis=1)
    scene.info["slots_pos"] = slots.tolist()
    down = np.array([0.0, 0.0, -1.0])

    def cycle(t: float) -> float:
        person = scene.person
        slot = int(rng.integers(n_slots))
        drop = slots[slot] + np.array([0.0, 0.0, 0.04])
        pick = robot.to_world([rng.uniform(0.15, 0.35), rng.choice([-1, 1]) * rng.uniform(0.35, 0.5), 0.05])
        robot_first = rng.random() < 0.6
        if robot_first:
            r_ev = _robot_take(scene, pick, down, t, place=drop)
            t_person = r_ev["placed"] + rng.uniform(0.5, 1.0)  # once the gripper has let go and is leaving
            hand = person.free_hand(slots[slot], t_person)
            p_ev = scene.take_and_place(person, hand, slots[slot], t_person)
        else:
            hand = person.free_hand(slots[slot], t)
            p_ev = scene.take_and_place(person, hand, slots[slot], t)
            r_ev = _robot_take(scene, pick, down, p_ev["leave"] + rng.uniform(0.3, 0.8), place=drop)
        scene.info["cycles"].append(
            {
                "slot": slot, "robot_first": robot_first, "robot_start": r_ev["start"],
                "robot_placed": r_ev["placed"], "person_start": p_ev["start"], "person_arrive": p_ev["arrive"],
            }
        )  # fmt: skip
        return max(r_ev["home"], p_ev["rest"]) + rng.uniform(*HR_GAP_S)

    _hr_cycles(scene, cycle, rng.uniform(*HR_FIRST_S))


def _hr_tabletop(scene: _Scene) -> None:
    rng = scene.rng
    scene.add_robot(rng.uniform(1.0, 1.15), rng.normal(0.0, 0.05))
    down = np.array([0.0, 0.0, -1.0])

    def cycle(t: float) -> float:
        person = scene.person
        objects = _objects_row(scene, 2, rng.uniform(0.45, 0.55))
        stage = objects.mean(axis=0) + np.array([rng.uniform(0.05, 0.15), rng.normal(0.0, 0.03), rng.uniform(0.12, 0.2)])
        robot_first = rng.random() < 0.65
        if robot_first:
            robot_goal = int(rng.integers(2))
            person_goal = 1 - robot_goal
            r_ev = _robot_take(scene, objects[robot_goal], down, t, via=stage)
            t_person = r_ev["commit"] + rng.uniform(0.15, 0.5)  # waits until the robot has chosen
        else:
            person_goal = int(rng.integers(2))
            robot_goal = 1 - person_goal
            t_person = t
            r_ev = _robot_take(scene, objects[robot_goal], down, t + rng.uniform(0.3, 0.8))
        hand = person.free_hand(objects[person_goal], t_person)
        p_ev = scene.take_and_place(person, hand, objects[person_goal], t_person)
        scene.info["cycles"].append(
            {
                "objects_pos": objects.tolist(), "robot_goal": robot_goal, "person_goal": person_goal,
                "robot_first": robot_first, "robot_start": r_ev["start"], "robot_commit": r_ev["commit"],
                "robot_arrive": r_ev["arrive"],
                "person_start": t_person, "person_arrive": p_ev["arrive"],
            }
        )  # fmt: skip
        return max(r_ev["home"], p_ev["rest"]) + rng.uniform(*HR_GAP_S)

    _hr_cycles(scene, cycle, rng.uniform(*HR_FIRST_S))


def _hr_handover(scene: _Scene) -> None:
    """The robot picks an object up on its side and brings it to a meeting point that varies
    (sideways, height, how far across); the person reaches for that point 0.15-0.6 s after the arm
    heads there (sometimes earlier), takes the object once both are there and puts it down on its side."""
    rng = scene.rng
    robot = scene.add_robot(rng.uniform(1.0, 1.25), rng.normal(0.0, 0.05))
    down = np.array([0.0, 0.0, -1.0])

    def cycle(t: float) -> float:
        person = scene.person
        pick = robot.to_world([rng.uniform(0.3, 0.45), rng.choice([-1, 1]) * rng.uniform(0.2, 0.4), 0.05])
        r_ev = robot.pick(pick, down, t, rng)
        base, home = robot.base_xyz.copy(), np.append(person.home_xy, 0.0)
        towards = (home - base) / np.linalg.norm(home - base)
        meet = base + rng.uniform(0.5, 0.68) * (home - base)
        meet[:2] += rng.uniform(-0.3, 0.3) * np.array([-towards[1], towards[0]])
        meet[2] = rng.uniform(0.95, 1.25)
        approach = towards + np.array([0.0, 0.0, -0.4])  # the gripper points at the person, tilted down
        t_go = r_ev["clear"] - 0.1
        t_meet_r = robot.move_to(meet, approach, t_go, rng)
        anticipating = rng.random() < 0.2
        t_p = t_go + (rng.uniform(-0.1, 0.15) if anticipating else rng.uniform(0.15, 0.6))
        grab = meet + 0.06 * towards + rng.normal(0.0, 0.01, 3)
        hand = person.free_hand(grab, t_p)
        t_meet_p = person.reach(hand, grab, t_p, rng, duration=max(t_meet_r - t_p + rng.uniform(-0.1, 0.3), 0.5))
        t_swap = max(t_meet_r, t_meet_p) + rng.uniform(0.15, 0.4)
        t_home = robot.go_home(t_swap + rng.uniform(0.05, 0.2), rng)
        p_ev = scene.take_and_place(person, hand, grab, t_p, hold=t_swap - t_meet_p + rng.uniform(0.0, 0.15),
                                    arrived=t_meet_p)
        scene.info["cycles"].append(
            {"meet_pos": meet.tolist(), "robot_start": t, "robot_go": t_go, "robot_arrive": t_meet_r,
             "person_start": t_p, "person_arrive": t_meet_p, "swap": t_swap, "anticipating": anticipating}
        )  # fmt: skip
        return max(t_home, p_ev["rest"]) + rng.uniform(*HR_GAP_S)

    _hr_cycles(scene, cycle, rng.uniform(*HR_FIRST_S))


def _hr_react(scene: _Scene) -> None:
    """The person stirs a pot; the robot comes in from the person's left or right to pour into it,
    and the person pulls the spoon back and leans (sometimes steps) away from that side until the
    robot has gone, as in the H-H task with the robot as the pourer."""
    rng = scene.rng
    robot = scene.add_robot(rng.uniform(0.95, 1.15), rng.normal(0.0, 0.05))
    stir = _stir_setup(scene, scene.person)
    scene.info["pot_pos"] = stir[1].tolist()
    down = np.array([0.0, 0.0, -1.0])

    def cycle(t: float) -> float:
        from_side, pour = _pour_point(scene, stir[1], stir[4])
        t_arrive = robot.move_to(pour, down + 0.3 * from_side * stir[4], t, rng)
        t_leave = t_arrive + rng.uniform(0.8, 1.8)
        t_home = robot.go_home(t_leave, rng)
        reaction = _dodge(scene, scene.person, stir, from_side, t, t_leave)
        scene.info["cycles"].append(
            {"from_side": from_side, "pour_pos": pour.tolist(), "robot_start": t, "robot_arrive": t_arrive,
             "robot_leave": t_leave, **reaction}
        )  # fmt: skip
        return max(t_home, reaction["stirrer_stir"]) + rng.uniform(0.3, 1.5)

    _hr_cycles(scene, cycle, stir[5] + rng.uniform(0.5, 1.5))


_PLANNERS = {
    ("HH", "handover"): _hh_handover,
    ("HH", "tabletop"): _hh_tabletop,
    ("HH", "react"): _hh_react,
    ("HR", "cabinet"): _hr_cabinet,
    ("HR", "cart"): _hr_cart,
    ("HR", "tabletop"): _hr_tabletop,
    ("HR", "handover"): _hr_handover,
    ("HR", "react"): _hr_react,
}


# --- rendering -----------------------------------------------------------------------------------------


def _scene_transform(rng: np.random.Generator, enabled: bool) -> tuple[np.ndarray, np.ndarray]:
    if not enabled:
        return np.eye(3), np.zeros(3)
    yaw = rng.uniform(-np.pi, np.pi)
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]), np.array([*rng.uniform(-1.5, 1.5, 2), 0.0])


def _transform_info(value, rot: np.ndarray, shift: np.ndarray, key: str = ""):
    if isinstance(value, dict):
        return {k: _transform_info(v, rot, shift, k) for k, v in value.items()}
    if isinstance(value, list) and key.endswith("_pos"):
        array = np.asarray(value, np.float64)
        return (array @ rot.T + shift).tolist()
    if isinstance(value, list):
        return [_transform_info(v, rot, shift, key) for v in value]
    if isinstance(value, (np.floating, np.integer, np.bool_)):
        return value.item()
    return value


def _noisy(points: np.ndarray, rng: np.random.Generator, sigma: float) -> np.ndarray:
    return points + rng.normal(0.0, sigma, points.shape)


def _dropout(points: np.ndarray, rng: np.random.Generator, prob: float, candidates: Sequence[int]) -> list:
    """Zero one marker over a short gap, with probability ``prob``; returns what was dropped."""
    if rng.random() >= prob:
        return []
    n = len(points)
    marker = int(rng.choice(candidates))
    length = int(rng.uniform(0.05, 0.5) * CAPTURE_RATE_HZ)
    start = int(rng.integers(0, max(n - length, 1)))
    points[start : start + length, marker] = 0.0
    return [{"marker": marker, "start": start, "frames": length}]


def _stall_index(n: int, rng: np.random.Generator, options: Options) -> np.ndarray | None:
    """For each capture frame, the frame whose values the recording shows (itself, or an earlier
    one while the recording holds); None when this episode does not stall."""
    if rng.random() >= options.stall_prob:
        return None
    index = np.arange(n)
    t = int(rng.integers(*options.stall_gap_frames))
    while t < n:
        length = int(rng.integers(*options.stall_frames))
        index[t : t + length] = t - 1
        t += length + int(rng.integers(*options.stall_gap_frames))
    return index


def generate_episode(kind: str, task: str, seed: int = 0, index: int = 0, name: str | None = None,
                     options: Options = Options()) -> Episode:  # fmt: skip
    """One synthetic episode at 120 Hz, in the contract's frame, with its full on-disk markers."""
    if (kind, task) not in _PLANNERS:
        raise ValueError(f"unknown {kind} task {task!r}; {kind} tasks: {TASKS.get(kind)}")
    rng = _episode_rng(seed, kind, task, index)
    duration = float(rng.uniform(*options.duration_s))
    scene = _Scene(rng, kind, duration)
    scene.info["task"] = task
    _PLANNERS[(kind, task)](scene)
    n = int(round(duration * CAPTURE_RATE_HZ))
    t = np.arange(n) / CAPTURE_RATE_HZ
    rot, shift = _scene_transform(rng, options.random_frame)
    sigma = float(rng.uniform(*options.marker_noise_m))

    def place(points: np.ndarray) -> np.ndarray:
        return (points @ rot.T + shift).astype(np.float32)

    def render(plan: BodyPlan) -> dict[str, np.ndarray]:
        return plan.render(t, rng, sway=float(rng.uniform(*options.sway_m)),
                           hand_wander=float(rng.uniform(*options.hand_wander_m)),
                           gestures_hz=float(rng.uniform(*options.gestures_hz)), gesture_m=options.gesture_m,
                           shifts_hz=float(rng.uniform(*options.shifts_hz)), shift_m=options.shift_m)

    person = render(scene.person)
    dropped: dict[str, list] = {}
    if kind == "HH":
        partner = render(scene.partner)
        p1 = _noisy(place(np.stack([person[m] for m in HH_MARKERS], axis=1)), rng, sigma)
        p2 = _noisy(place(np.stack([partner[m] for m in HH_MARKERS], axis=1)), rng, sigma)
        dropped["Person_1"] = _dropout(p1, rng, options.dropout_prob, range(len(HH_MARKERS)))
        dropped["Person_2"] = _dropout(p2, rng, options.dropout_prob, range(len(HH_MARKERS)))
        p1, p2 = p1.astype(np.float32), p2.astype(np.float32)
        index_of = {m: i for i, m in enumerate(HH_MARKERS)}
        human = p1[:, [index_of[m] for m in HUMAN_JOINTS]]
        partner_human = p2[:, [index_of[m] for m in HUMAN_JOINTS]]
        markers = {"Person_1": p1, "Person_2": p2}
        episode_kw = {"other": partner_human[:, 7:9], "partner_human": partner_human}
        subjects = {"Person_1": scene.subjects[0], "Person_2": scene.subjects[1]}
    else:
        p1 = _noisy(place(np.stack([person[m] for m in HR_PERSON_POINTS], axis=1)), rng, sigma)
        dropped["Person_1"] = _dropout(p1, rng, options.dropout_prob, range(len(HR_PERSON_POINTS)))
        p1 = p1.astype(np.float32)
        q = scene.robot.joint_trajectory(t, rng)
        robot_points = place(scene.robot.points(q))
        teleop = _noisy(teleop_from_robot(robot_points.astype(np.float64), rot @ scene.robot.base_rot, CAPTURE_RATE_HZ, rng), rng, 0.001)
        teleop = teleop.astype(np.float32)
        human = p1[:, [HR_PERSON_POINTS.index(m) for m in HUMAN_JOINTS]]
        markers = {"Person_1": p1, "Robot": robot_points, "Person_2": teleop}
        episode_kw = {"other": robot_points[:, [10, 11]], "teleop": teleop}
        subjects = {"Person_1": scene.subjects[0]}
        scene.info["robot_base_pos"] = scene.robot.base_xyz.tolist()
        scene.info["robot_base_yaw"] = float(scene.robot.base_yaw + np.arctan2(rot[1, 0], rot[0, 0]))
    held = _stall_index(n, rng, options)
    if held is not None:
        human = human[held]
        markers = {k: v[held] for k, v in markers.items()}
        episode_kw = {k: v[held] for k, v in episode_kw.items()}
    info = _transform_info(scene.info, rot, shift)
    info.update(
        {
            "generator": {"seed": seed, "index": index, "marker_noise_m": sigma, "dropouts": dropped,
                          "held_frames": 0 if held is None else int((held != np.arange(n)).sum())},
            "frame": {"rotation": rot.tolist(), "translation": shift.tolist()},
        }
    )
    return Episode(
        human=human,
        kind=kind,
        task=task,
        name=name or f"{task}_{index:04d}",
        rate_hz=float(CAPTURE_RATE_HZ),
        subjects=subjects,
        markers=markers,
        info=info,
        **episode_kw,
    )


def generate_episodes(kind: str = "HH", tasks: str | Iterable[str] | None = None, n_per_task: int = 4,
                      seed: int = 0, options: Options = Options(), start_index: int = 0) -> list[Episode]:  # fmt: skip
    """In-memory episodes: ``n_per_task`` of each task of ``kind`` (all of them by default)."""
    tasks = TASKS[kind] if tasks is None else ([tasks] if isinstance(tasks, str) else list(tasks))
    return [
        generate_episode(kind, task, seed, i, options=options)
        for task in tasks
        for i in range(start_index, start_index + n_per_task)
    ]


def _write_job(job) -> tuple[str, int, float]:
    root, split, kind, task, seed, index, options = job
    episode = generate_episode(kind, task, seed, index, options=options)
    write_episode(Path(root) / split / task / kind / episode.name, episode)
    return split, len(episode), episode.duration_s


def generate_dataset(root, episodes_per_task: int, seed: int = 0, kinds: Sequence[str] = ("HH", "HR"),
                     workers: int | None = None, options: Options = Options()) -> dict:  # fmt: skip
    """Write a CoMaD-layout data set under ``root``: ``{train,test}/{task}/{kind}/{task}_{i:04d}/``.

    Of each task's episodes one tenth go to ``test`` (at least one when there are 3 or more); ``train``
    holds the rest, from which ``windows.split_episodes(..., ratios=(8, 1, 0))`` takes a validation
    part. ``workers`` processes share the work (default: up to the CPU count); results do not depend
    on it. Returns a summary (counts, frames, seconds taken).
    """
    start = time.perf_counter()
    jobs = []
    for kind in kinds:
        for task in TASKS[kind]:
            n_train, n_val, n_test = split_counts(episodes_per_task)
            for i in range(episodes_per_task):
                split = "test" if i >= n_train + n_val else "train"
                jobs.append((str(root), split, kind, task, seed, i, options))
    workers = min(os.cpu_count() or 1, 8) if workers is None else workers
    if workers > 1 and len(jobs) > 4:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            results = list(pool.map(_write_job, jobs, chunksize=max(1, len(jobs) // (4 * workers))))
    else:
        results = [_write_job(job) for job in jobs]
    summary = {"root": str(root), "episodes": len(results), "frames": sum(r[1] for r in results)}
    summary["train"] = sum(1 for r in results if r[0] == "train")
    summary["test"] = sum(1 for r in results if r[0] == "test")
    summary["hours"] = sum(r[2] for r in results) / 3600.0
    summary["seconds"] = time.perf_counter() - start
    return summary
