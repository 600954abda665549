"""CMU-Mocap two- and three-person scenes (as prepared for multi-person forecasting), in the contract.

Facts about the sources, from the MRT code (jiashunwang/MRT, ``mocap/``) and InteRACT's CMU loader:

- Joint positions come from the ASF/AMC skeletons with an AMC parser in which each bone's point is its
  *distal end* (``coordinate = parent + length * direction``). The 31 points, in file order, are
  ``CMU31_JOINTS``; "lclavicle" is therefore the shoulder, "lhumerus" the elbow, "lradius" the wrist,
  "lwrist" the end of the short wrist bone, "lhand" the knuckles.
- MRT's preprocessed arrays (``train_3_120_mocap.npy``, ``test_3_120_mocap.npy``) are
  [N, 3 people, 120 frames, 45]: 4 s at 30 fps, 15 points x 3, the points ``MRT15_JOINTS`` (indices
  0, 1, 2, 3, 6, 7, 8, 14, 16, 17, 18, 20, 24, 25, 27 of the 31), scaled from ASF units by 0.06
  (0.1 * 1.8 / 3), which is close to metres: the exact factor is 2.54 / 100 / 0.45 = 0.05644, so
  MRT's values are 6.3% large (``units="mrt"`` corrects that). Frames are y-up (ASF's world); scenes
  are recentred on the ground plane.
- MRT's 15 points have no hand: the contract's hands are extrapolated 0.08 m past the "lwrist"
  point along the forearm (elbow -> wrist). Documented as an approximation, used only for MRT arrays.
- InteRACT's CMU mapping picks lowerneck, l/r clavicle, l/r radius, l/r wrist, l/r hand from the 31
  points (``mapping="published"``). With distal-end points that puts the wrist in the elbow slot; the
  default mapping (``"anatomical"``) takes the humerus end as the elbow, the radius end as the wrist
  and the hand end as the hand.

Scenes become windows for every ordered pair of people (the person forecast, and the other whose
hands are the other agent), which is the role-swap augmentation; ``role_swap=False`` keeps only
person 0 forecast against person 1.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import permutations
from pathlib import Path

import numpy as np

from interact.contract import HUMAN_JOINTS, PARTNER_JOINT_INDICES, RATE_HZ
from interact.data.amass import resample, y_up_to_z_up
from interact.data.comad import Episode
from interact.data.windows import Windows, concat, episode_windows

CMU31_JOINTS = (
    "root", "lhipjoint", "lfemur", "ltibia", "lfoot", "ltoes", "rhipjoint", "rfemur", "rtibia", "rfoot",
    "rtoes", "lowerback", "upperback", "thorax", "lowerneck", "upperneck", "head", "lclavicle",
    "lhumerus", "lradius", "lwrist", "lhand", "lfingers", "lthumb", "rclavicle", "rhumerus", "rradius",
    "rwrist", "rhand", "rfingers", "rthumb",
)  # fmt: skip
MRT15_INDICES = (0, 1, 2, 3, 6, 7, 8, 14, 16, 17, 18, 20, 24, 25, 27)
MRT15_JOINTS = tuple(CMU31_JOINTS[i] for i in MRT15_INDICES)

MAPPINGS = {
    "anatomical": ("lowerneck", "lclavicle", "rclavicle", "lhumerus", "rhumerus", "lradius", "rradius", "lhand", "rhand"),
    "published": ("lowerneck", "lclavicle", "rclavicle", "lradius", "rradius", "lwrist", "rwrist", "lhand", "rhand"),
}
MRT15_MAPPING = ("lowerneck", "lclavicle", "rclavicle", "lhumerus", "rhumerus", "lwrist", "rwrist", None, None)
HAND_EXTENSION_M = 0.08  # MRT15: hand = wrist + this along the forearm

ASF_UNIT_M = 2.54 / 100 / 0.45  # one ASF length unit of the CMU skeletons, in metres
MRT_SCALE = 0.1 * 1.8 / 3  # what MRT multiplied ASF units by
UNITS = {"m": 1.0, "asf": ASF_UNIT_M, "mrt": ASF_UNIT_M / MRT_SCALE}
MRT_RATE_HZ = 30.0


@dataclass
class Scene:
    """Several people at once: ``people`` float32 [P, T, 9, 3] (contract order, z-up metres)."""

    people: np.ndarray
    rate_hz: float
    name: str = ""

    def __post_init__(self) -> None:
        self.people = np.asarray(self.people, np.float32)
        if self.people.ndim != 4 or self.people.shape[2:] != (len(HUMAN_JOINTS), 3):
            raise ValueError(f"people must be [P, T, 9, 3], got {self.people.shape}")


def _to_contract(points: np.ndarray, joint_set: str, mapping: str) -> np.ndarray:
    """[..., J, 3] in the source's joint set -> [..., 9, 3] in contract order."""
    if joint_set == "cmu31":
        names = CMU31_JOINTS
        if mapping not in MAPPINGS:
            raise ValueError(f"mapping must be one of {sorted(MAPPINGS)}, got {mapping!r}")
        return points[..., [names.index(n) for n in MAPPINGS[mapping]], :]
    if joint_set == "mrt15":
        names = MRT15_JOINTS
        out = np.empty(points.shape[:-2] + (len(HUMAN_JOINTS), 3), points.dtype)
        for k, name in enumerate(MRT15_MAPPING):
            if name is not None:
                out[..., k, :] = points[..., names.index(name), :]
        for hand, wrist, elbow in ((7, 5, 3), (8, 6, 4)):
            forearm = out[..., wrist, :] - out[..., elbow, :]
            length = np.maximum(np.linalg.norm(forearm, axis=-1, keepdims=True), 1e-6)
            out[..., hand, :] = out[..., wrist, :] + HAND_EXTENSION_M * forearm / length
        return out
    raise ValueError(f"joint_set must be 'cmu31' or 'mrt15', got {joint_set!r}")


def scene_from_array(array, rate_hz: float = MRT_RATE_HZ, joint_set: str = "mrt15", units: str = "mrt",
                     up: str = "y", mapping: str = "anatomical", name: str = "") -> Scene:  # fmt: skip
    """One scene from [P, T, J, 3] or [P, T, J * 3] points of ``joint_set`` ("mrt15" or "cmu31")."""
    array = np.asarray(array, np.float64)
    n_joints = len(MRT15_JOINTS) if joint_set == "mrt15" else len(CMU31_JOINTS)
    if array.ndim == 3 and array.shape[-1] == n_joints * 3:
        array = array.reshape(array.shape[0], array.shape[1], n_joints, 3)
    if array.ndim != 4 or array.shape[2:] != (n_joints, 3):
        raise ValueError(f"expected [P, T, {n_joints}, 3] or [P, T, {n_joints * 3}] for {joint_set}, got {array.shape}")
    if units not in UNITS:
        raise ValueError(f"units must be one of {sorted(UNITS)}, got {units!r}")
    points = array * UNITS[units]
    if up == "y":
        points = y_up_to_z_up(points)
    elif up != "z":
        raise ValueError(f"up must be 'y' or 'z', got {up!r}")
    return Scene(_to_contract(points, joint_set, mapping), rate_hz, name)


def load_mrt_npy(path, rate_hz: float = MRT_RATE_HZ, joint_set: str = "mrt15", units: str = "mrt",
                 up: str = "y", mapping: str = "anatomical") -> list[Scene]:  # fmt: skip
    """Scenes from an MRT-style npy: [N, P, T, J*3] or [N, P, T, J, 3] (N scenes), or one [P, T, J(, 3)]."""
    array = np.load(path, allow_pickle=False)
    stem = Path(path).stem
    if array.ndim == 5 or (array.ndim == 4 and array.shape[-1] != 3):
        return [scene_from_array(a, rate_hz, joint_set, units, up, mapping, f"{stem}_{k}") for k, a in enumerate(array)]
    return [scene_from_array(array, rate_hz, joint_set, units, up, mapping, stem)]


def scene_windows(scene: Scene, role_swap: bool = True, task: str = "cmu_mocap") -> Windows:
    """Windows at 15 Hz for each ordered pair of people (just (0, 1) without ``role_swap``)."""
    pairs = list(permutations(range(len(scene.people)), 2)) if role_swap else [(0, 1)]
    stride = scene.rate_hz / RATE_HZ
    integer = abs(stride - round(stride)) < 1e-6
    phases = range(int(round(stride))) if integer else [0]
    parts = []
    for phase in phases:
        people = np.stack([resample(p, scene.rate_hz, RATE_HZ, phase=phase if integer else 0) for p in scene.people])
        for i, j in pairs:
            episode = Episode(
                human=people[i], other=people[j][:, PARTNER_JOINT_INDICES], kind="HH", task=task,
                name=f"{scene.name}:{i}", rate_hz=RATE_HZ, partner_human=people[j],
            )  # fmt: skip
            w = episode_windows(episode)
            w.phase[:] = phase
            parts.append(w)
    return concat(parts)


def make_cmu_windows(scenes, role_swap: bool = True, task: str = "cmu_mocap") -> Windows:
    """Windows of many scenes. A scene's windows all carry the scene's name, so splits stay by scene."""
    out = concat([scene_windows(s, role_swap, task) for s in scenes])
    # one episode per scene, whichever person is forecast
    scene_of = [name.rsplit(":", 1)[0] for name in out.episode_names]
    names = tuple(dict.fromkeys(scene_of))
    remap = np.array([names.index(s) for s in scene_of], np.int32)
    out.episode = remap[out.episode] if len(out) else out.episode
    out.episode_names = names
    return out
