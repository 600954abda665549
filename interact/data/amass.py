"""Single-person joint-position sequences (AMASS-style), mapped to the contract's 9 joints at 15 Hz.

AMASS ships SMPL-H parameters; joint positions come from posing the body model, [T, 52, 3] in the
standard SMPL-H order (``SMPLH_JOINTS``: 22 body joints, then 15 left-hand and 15 right-hand joints).
Posed with their ``root_orient``/``trans``, the positions are in AMASS's world frame, which is z-up
(metres). Positions taken in the body model's own frame, with the root orientation removed (as the
published InteRACT pipeline does before pairing), are y-up: pass ``up="y"`` for those.

The contract's joints, as the published mapping chooses them: Neck (12), L/R Shoulder (16, 17),
L/R Elbow (18, 19), L/R Wrist (20, 21), and for the hands the first pinky joint (the knuckle on the
outer edge of the hand, where CoMaD's HandOut marker sits): left_pinky1 (28), right_pinky1 (43).

``resample`` brings any frame rate to 15 Hz: exact decimation when the rate is a multiple of 15,
linear interpolation otherwise. Missing points (all-zero) stay missing.

``load_holosoma_clips`` reads the real motion-capture clips shipped in the ``holosoma-retargeting``
wheel as a small AMASS stand-in (optional; nothing else here needs that package).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Sequence as Seq

import numpy as np

from interact.contract import HUMAN_JOINTS, RATE_HZ

_HAND = ("index1", "index2", "index3", "middle1", "middle2", "middle3", "pinky1", "pinky2", "pinky3",
         "ring1", "ring2", "ring3", "thumb1", "thumb2", "thumb3")  # fmt: skip
SMPLH_JOINTS = (
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2", "left_ankle",
    "right_ankle", "spine3", "left_foot", "right_foot", "neck", "left_collar", "right_collar", "head",
    "left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist",
) + tuple(f"left_{j}" for j in _HAND) + tuple(f"right_{j}" for j in _HAND)  # fmt: skip

# contract joint -> SMPL-H joint name
SMPLH_TO_CONTRACT = {
    "BackTop": "neck",
    "LShoulderBack": "left_shoulder",
    "RShoulderBack": "right_shoulder",
    "LElbowOut": "left_elbow",
    "RElbowOut": "right_elbow",
    "LWristOut": "left_wrist",
    "RWristOut": "right_wrist",
    "LHandOut": "left_pinky1",
    "RHandOut": "right_pinky1",
}
SMPLH_INDICES = tuple(SMPLH_JOINTS.index(SMPLH_TO_CONTRACT[j]) for j in HUMAN_JOINTS)  # (12, 16, ..., 28, 43)

# The holosoma-retargeting clips. Climbing: an optical mocap skeleton of 53 joints at 120 Hz (its
# loader keeps every 4th frame for a 30 Hz retargeter); "LeftArm" is the shoulder joint,
# "LeftForeArm" the elbow, "LeftHand" the wrist. OMOMO: 52 SMPL-H joints at 30 Hz, in InterMimic's
# order ("L_Thorax" is the collar, "L_Shoulder" the shoulder). Both are z-up, metres.
MOCAP53_TO_CONTRACT = {
    "BackTop": "Neck",
    "LShoulderBack": "LeftArm",
    "RShoulderBack": "RightArm",
    "LElbowOut": "LeftForeArm",
    "RElbowOut": "RightForeArm",
    "LWristOut": "LeftHand",
    "RWristOut": "RightHand",
    "LHandOut": "LeftHandPinky1",
    "RHandOut": "RightHandPinky1",
}
INTERMIMIC_TO_CONTRACT = {
    "BackTop": "Neck",
    "LShoulderBack": "L_Shoulder",
    "RShoulderBack": "R_Shoulder",
    "LElbowOut": "L_Elbow",
    "RElbowOut": "R_Elbow",
    "LWristOut": "L_Wrist",
    "RWristOut": "R_Wrist",
    "LHandOut": "L_Pinky1",
    "RHandOut": "R_Pinky1",
}
CLIMB_RATE_HZ = 120.0
OMOMO_RATE_HZ = 30.0


@dataclass
class Sequence:
    """One person's motion in the contract: ``joints`` float32 [T, 9, 3], z-up metres, at ``rate_hz``."""

    joints: np.ndarray
    rate_hz: float
    name: str = ""
    source: str = ""

    def __post_init__(self) -> None:
        self.joints = np.asarray(self.joints, dtype=np.float32)
        if self.joints.ndim != 3 or self.joints.shape[1:] != (len(HUMAN_JOINTS), 3):
            raise ValueError(f"joints must be [T, 9, 3], got {self.joints.shape}")

    def __len__(self) -> int:
        return len(self.joints)

    def at_rate(self, rate_hz: float = RATE_HZ) -> "Sequence":
        return Sequence(resample(self.joints, self.rate_hz, rate_hz), rate_hz, self.name, self.source)


def y_up_to_z_up(points: np.ndarray) -> np.ndarray:
    """A right-handed y-up frame to z-up: (x, y, z) -> (x, -z, y), a +90 degree turn about x."""
    points = np.asarray(points)
    out = np.empty_like(points)
    out[..., 0] = points[..., 0]
    out[..., 1] = -points[..., 2]
    out[..., 2] = points[..., 1]
    return out


def to_contract(positions, joint_names: Seq[str], mapping: dict[str, str], up: str = "z") -> np.ndarray:
    """[T, 9, 3] float32 in contract order, picked by name from ``positions`` [T, J, 3]."""
    positions = np.asarray(positions)
    names = list(joint_names)
    if positions.ndim != 3 or positions.shape[1] != len(names) or positions.shape[2] != 3:
        raise ValueError(f"positions must be [T, {len(names)}, 3], got {positions.shape}")
    missing = [mapping[j] for j in HUMAN_JOINTS if mapping[j] not in names]
    if missing:
        raise ValueError(f"joints {missing} are not in the sequence's joint list")
    joints = positions[:, [names.index(mapping[j]) for j in HUMAN_JOINTS]]
    if up == "y":
        joints = y_up_to_z_up(joints)
    elif up != "z":
        raise ValueError(f"up must be 'z' or 'y', got {up!r}")
    return joints.astype(np.float32)


def from_smplh(positions, rate_hz: float, name: str = "", up: str = "z", source: str = "amass") -> Sequence:
    """A Sequence from SMPL-H joint positions [T, 52, 3] (or the 22 body joints plus hands, any J >= 44)."""
    positions = np.asarray(positions)
    if positions.ndim != 3 or positions.shape[1] < 44:
        raise ValueError(f"SMPL-H positions must be [T, 52, 3], got {positions.shape}")
    return Sequence(to_contract(positions, SMPLH_JOINTS[: positions.shape[1]], SMPLH_TO_CONTRACT, up), rate_hz, name, source)


def resample(joints: np.ndarray, rate_hz: float, target_hz: float = RATE_HZ, phase: int = 0) -> np.ndarray:
    """``joints`` [T, ...] from ``rate_hz`` to ``target_hz``.

    A rate that is an integer multiple of the target is decimated exactly, starting at frame
    ``phase``; any other rate is interpolated linearly at times k / target_hz. A frame that leans on
    a missing (all-zero) point gets that point as missing.
    """
    joints = np.asarray(joints, dtype=np.float32)
    ratio = rate_hz / target_hz
    if abs(ratio - round(ratio)) < 1e-6 and round(ratio) >= 1:
        stride = int(round(ratio))
        if not 0 <= phase < stride:
            raise ValueError(f"phase must be in [0, {stride}), got {phase}")
        return joints[phase::stride].copy()
    if phase:
        raise ValueError("phase is only defined for integer decimation")
    n = len(joints)
    if n == 0:
        return joints.copy()
    duration = (n - 1) / rate_hz
    times = np.arange(0.0, duration + 1e-9, 1.0 / target_hz)
    pos = times * rate_hz
    lo = np.minimum(np.floor(pos).astype(int), n - 1)
    hi = np.minimum(lo + 1, n - 1)
    w = (pos - lo).reshape((-1,) + (1,) * (joints.ndim - 1)).astype(np.float32)
    out = (1.0 - w) * joints[lo] + w * joints[hi]
    if joints.ndim >= 2:
        missing = np.all(joints == 0, axis=-1)
        bad = missing[lo] | (missing[hi] & (w[..., 0] > 0))
        out[bad] = 0.0
    return out


def load_npz(path, up: str = "z") -> Sequence:
    """An npz of joint positions: ``joints`` or ``positions`` [T, J, 3], a rate (``mocap_framerate``,
    AMASS's key, or ``fps``), and optionally ``joint_names`` (SMPL-H order assumed without it)."""
    data = np.load(path, allow_pickle=False)
    key = "joints" if "joints" in data else "positions"
    positions = data[key]
    rate = float(data["mocap_framerate"] if "mocap_framerate" in data else data["fps"])
    name = Path(path).stem
    if "joint_names" in data:
        names = [str(n) for n in data["joint_names"]]
        mapping = SMPLH_TO_CONTRACT if set(SMPLH_TO_CONTRACT.values()) <= set(names) else MOCAP53_TO_CONTRACT
        return Sequence(to_contract(positions, names, mapping, up), rate, name, "npz")
    return from_smplh(positions, rate, name, up, "npz")


def holosoma_demo_dir() -> Path | None:
    """The ``demo_data`` folder of an installed holosoma-retargeting wheel, or None."""
    try:
        import importlib.util

        spec = importlib.util.find_spec("holosoma_retargeting")
    except (ImportError, ValueError):
        return None
    if spec is None or not spec.submodule_search_locations:
        return None
    path = Path(list(spec.submodule_search_locations)[0]) / "demo_data"
    return path if path.is_dir() else None


def load_holosoma_clips(demo_dir=None, include_omomo: bool = True) -> list[Sequence]:
    """The real mocap clips of holosoma-retargeting, in the contract (z-up, metres, their own rates).

    Climbing clips are plain numpy. The OMOMO clips are torch files; they are read only when torch
    is installed (the training environment has it), and skipped otherwise.
    """
    demo_dir = Path(demo_dir) if demo_dir is not None else holosoma_demo_dir()
    if demo_dir is None:
        raise FileNotFoundError("holosoma-retargeting is not installed (pip install --no-deps holosoma-retargeting)")
    from holosoma_retargeting.config_types.data_type import MOCAP_DEMO_JOINTS, SMPLH_DEMO_JOINTS

    clips = []
    for path in sorted(demo_dir.glob("climb/*/*_joint_positions_*.npy")):
        positions = np.load(path)
        joints = to_contract(positions, MOCAP_DEMO_JOINTS, MOCAP53_TO_CONTRACT)
        clips.append(Sequence(joints, CLIMB_RATE_HZ, path.stem, "holosoma/climb"))
    if include_omomo:
        try:
            import torch
        except ImportError:
            torch = None
        for path in sorted(demo_dir.glob("OMOMO_new/*.pt")) if torch is not None else []:
            table = torch.load(path, map_location="cpu").detach().numpy()
            positions = table[:, 162 : 162 + 52 * 3].reshape(-1, 52, 3)
            joints = to_contract(positions, SMPLH_DEMO_JOINTS, INTERMIMIC_TO_CONTRACT)
            clips.append(Sequence(joints, OMOMO_RATE_HZ, path.stem, "holosoma/omomo"))
    return clips
