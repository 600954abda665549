"""A robot description: one folder the server loads, like a model card.

``<folder>/robot.json`` names the arm's URDF (beside it), the base and flange frames, the actuated
joints in the order clients send them, where the model's two keypoints sit on the flange's approach
axis, and the capsules (a segment in one frame's coordinates plus a radius) that bound each link for
clearance. Joint position limits are the URDF's. Parsing here needs no kinematics library: the frames
and joints are checked against the URDF when ``server.kinematics.ArmKinematics`` builds the arm.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable

DESCRIPTION_FILE = "robot.json"
BUNDLED_DIR = Path(__file__).resolve().parent
NAME_PATTERN = re.compile(r"^[a-z0-9][a-z0-9_.-]{0,63}$")
FIELDS = ("name", "title", "urdf", "base_frame", "flange_frame", "joints", "keypoints", "capsules", "sources")


class DescriptionError(ValueError):
    """A robot folder that cannot be used; the message names the file and the key."""


@dataclass(frozen=True)
class Capsule:
    """A segment ``start``-``end`` (metres, in ``frame``'s coordinates) swept by a sphere of ``radius_m``."""

    link: str  # what clearance reports: the link the capsule belongs to
    frame: str  # the URDF frame the segment is fixed in
    start: tuple[float, float, float]
    end: tuple[float, float, float]
    radius_m: float


@dataclass(frozen=True)
class RobotDescription:
    name: str
    title: str
    folder: Path
    urdf: Path
    base_frame: str
    flange_frame: str
    joints: tuple[str, ...]
    keypoint_names: tuple[str, ...]
    approach_axis: tuple[float, float, float]  # unit vector in the flange frame
    keypoint_offsets_m: tuple[float, ...]
    capsules: tuple[Capsule, ...]
    sources: dict[str, str]

    @property
    def dof(self) -> int:
        return len(self.joints)

    @property
    def links(self) -> list[str]:
        """The capsules' links, each once, in description order."""
        return list(dict.fromkeys(c.link for c in self.capsules))

    def public(self) -> dict[str, Any]:
        """What ``GET /v1/robots`` shows (no file paths)."""
        return {
            "name": self.name,
            "title": self.title,
            "base_frame": self.base_frame,
            "flange_frame": self.flange_frame,
            "joints": list(self.joints),
            "keypoints": {
                "names": list(self.keypoint_names),
                "axis": list(self.approach_axis),
                "offsets_m": list(self.keypoint_offsets_m),
            },
            "capsules": [
                {"link": c.link, "frame": c.frame, "from": list(c.start), "to": list(c.end), "radius_m": c.radius_m}
                for c in self.capsules
            ],
            "sources": dict(self.sources),
        }


def load_description(folder: Path | str) -> RobotDescription:
    """The description in ``folder``; DescriptionError naming what is wrong."""
    folder = Path(folder)
    path = folder / DESCRIPTION_FILE
    try:
        document = json.loads(path.read_text())
    except (OSError, ValueError) as error:
        raise DescriptionError(f"{path}: cannot read: {error}") from None
    where = str(path)

    def need(key: str, kind: type, within: dict = None, at: str = ""):
        source = document if within is None else within
        if key not in source:
            raise DescriptionError(f"{where}: {at}{key} is required")
        value = source[key]
        if not isinstance(value, kind) or isinstance(value, bool):
            raise DescriptionError(f"{where}: {at}{key} must be a {kind.__name__}, got {type(value).__name__}")
        return value

    if not isinstance(document, dict):
        raise DescriptionError(f"{where}: must be a JSON object")
    unknown = sorted(set(document) - set(FIELDS))
    if unknown:
        raise DescriptionError(f"{where}: unknown keys {unknown}; allowed: {', '.join(FIELDS)}")
    name = need("name", str)
    if not NAME_PATTERN.match(name) or name != folder.name:
        raise DescriptionError(f"{where}: name {name!r} must be the folder's name ({folder.name!r}), lowercase")
    urdf = folder / need("urdf", str)
    if urdf.parent.resolve() != folder.resolve() or not urdf.is_file():
        raise DescriptionError(f"{where}: urdf {urdf.name!r} must be a file in the folder")
    joints = tuple(_names(need("joints", list), f"{where}: joints"))
    if not joints:
        raise DescriptionError(f"{where}: joints must name at least one joint")
    keypoints = need("keypoints", dict)
    axis = _vector(need("axis", list, keypoints, "keypoints."), f"{where}: keypoints.axis")
    norm = math.sqrt(sum(a * a for a in axis))
    if not 0.999 < norm < 1.001:
        raise DescriptionError(f"{where}: keypoints.axis must be a unit vector, has norm {norm:.4g}")
    offsets = tuple(_number(x, f"{where}: keypoints.offsets_m") for x in need("offsets_m", list, keypoints, "keypoints."))
    keypoint_names = tuple(_names(need("names", list, keypoints, "keypoints."), f"{where}: keypoints.names"))
    if len(keypoint_names) != len(offsets):
        raise DescriptionError(f"{where}: keypoints.names and keypoints.offsets_m must have the same length")
    capsules = []
    for i, entry in enumerate(need("capsules", list)):
        at = f"capsules[{i}]."
        if not isinstance(entry, dict):
            raise DescriptionError(f"{where}: capsules[{i}] must be an object")
        radius = _number(need("radius_m", (int, float), entry, at), f"{where}: {at}radius_m")
        if radius <= 0:
            raise DescriptionError(f"{where}: {at}radius_m must be positive")
        capsules.append(
            Capsule(
                link=need("link", str, entry, at),
                frame=need("frame", str, entry, at),
                start=_vector(need("from", list, entry, at), f"{where}: {at}from"),
                end=_vector(need("to", list, entry, at), f"{where}: {at}to"),
                radius_m=radius,
            )
        )
    if not capsules:
        raise DescriptionError(f"{where}: capsules must hold at least one capsule")
    sources = document.get("sources", {})
    if not isinstance(sources, dict) or not all(isinstance(v, str) for v in sources.values()):
        raise DescriptionError(f"{where}: sources must map topics to text")
    return RobotDescription(
        name=name,
        title=document.get("title", name) if isinstance(document.get("title", name), str) else name,
        folder=folder,
        urdf=urdf,
        base_frame=need("base_frame", str),
        flange_frame=need("flange_frame", str),
        joints=joints,
        keypoint_names=keypoint_names,
        approach_axis=tuple(a / norm for a in axis),
        keypoint_offsets_m=offsets,
        capsules=tuple(capsules),
        sources=dict(sources),
    )


def discover(folders: Iterable[Path | str]) -> dict[str, RobotDescription]:
    """Every description in ``folders`` (each a description, or a folder of descriptions); a later
    folder's robot replaces an earlier one of the same name."""
    found: dict[str, RobotDescription] = {}
    for folder in folders:
        folder = Path(folder)
        if (folder / DESCRIPTION_FILE).is_file():
            candidates = [folder]
        elif folder.is_dir():
            candidates = sorted(p for p in folder.iterdir() if (p / DESCRIPTION_FILE).is_file())
        else:
            raise DescriptionError(f"{folder}: not a robot description folder nor a folder of them")
        for candidate in candidates:
            description = load_description(candidate)
            found[description.name] = description
    return found


def bundled() -> dict[str, RobotDescription]:
    """The descriptions shipped with the server (Franka Research 3 and Franka Emika Panda)."""
    return discover([BUNDLED_DIR])


def _number(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise DescriptionError(f"{where}: expected a finite number, got {value!r}")
    return float(value)


def _vector(value: list, where: str) -> tuple[float, float, float]:
    if len(value) != 3:
        raise DescriptionError(f"{where}: expected 3 numbers (x, y, z), got {len(value)}")
    return tuple(_number(x, where) for x in value)  # type: ignore[return-value]


def _names(value: list, where: str) -> list[str]:
    if not all(isinstance(x, str) and x for x in value) or len(set(value)) != len(value):
        raise DescriptionError(f"{where}: expected distinct non-empty names")
    return list(value)
