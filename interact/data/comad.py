"""CoMaD on disk: episodes of the Collaborative Manipulation Dataset, converted into the contract.

Layout: ``{train,test}/{task}/{HH,HR}/{episode}/data.json`` (+ ``metadata.json``, ``video.MP4``).
``data.json`` maps a name to a list of frames, each a list of ``[x, y, z]`` points in metres, 120 Hz.

- HH: ``Person_1`` and ``Person_2``, 25 markers each in the alphabetical order of ``mapping.json``
  (``HH_MARKERS`` here; ``comad_mapping.json`` next to this file is a copy of the dataset's map).
  HH is y-up (Motive). The published code brings HR data into the HH frame with
  ``(x, y, z) -> (-x, z, y)``; that map is its own inverse, so the loader applies the same map to HH
  to get z-up: ``z_up = (-x_m, z_m, y_m)`` for a Motive point ``(x_m, y_m, z_m)``. It is a proper
  rotation (determinant +1): 180 degrees about the axis (0, 1, 1)/sqrt(2) of the file's frame.
- HR (z-up already): ``Person_1`` 11 points (``HR_PERSON_POINTS``; the 9 contract joints are indices
  0..6, 9, 10), ``Person_2`` the tele-operator's wrist and hand, ``Robot`` 12 points
  (``ROBOT_POINTS``; the two keypoints of the contract are indices 10 and 11).

Missing markers are stored as exact zeros; loading keeps them as zeros (a zero point maps to zero), so
window filters can find them.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Iterator

import numpy as np

from interact.contract import CAPTURE_RATE_HZ, HUMAN_JOINTS, PARTNER_JOINT_INDICES

try:  # orjson is a runtime dependency of the project; plain json is the fallback
    import orjson
except ImportError:  # pragma: no cover
    orjson = None

KINDS = ("HH", "HR")
SPLITS = ("train", "test")
SCENE_FILE = "scene.json"  # written next to data.json for generated episodes only

# The 25 HH markers, in the order of CoMaD's mapping.json (alphabetical).
HH_MARKERS = (
    "BackLeft", "BackRight", "BackTop", "Chest", "HeadFront", "HeadSide", "HeadTop", "LElbowOut",
    "LHandOut", "LShoulderBack", "LShoulderTop", "LUArmHigh", "LWristIn", "LWristOut", "RElbowOut",
    "RHandOut", "RShoulderBack", "RShoulderTop", "RUArmHigh", "RWristIn", "RWristOut", "WaistLBack",
    "WaistLFront", "WaistRBack", "WaistRFront",
)  # fmt: skip
HH_JOINT_INDICES = tuple(HH_MARKERS.index(name) for name in HUMAN_JOINTS)

# HR Person_1: 11 points; the contract's 9 joints are at HR_JOINT_INDICES.
HR_PERSON_POINTS = HUMAN_JOINTS[:7] + ("WaistLBack", "WaistRBack") + HUMAN_JOINTS[7:]
HR_JOINT_INDICES = (0, 1, 2, 3, 4, 5, 6, 9, 10)

# HR Robot: 12 points; link1 and link2 share an origin, as do link5 and link6; the finger base is
# stored three times. Points 10 and 11 are the contract's two robot keypoints.
ROBOT_POINTS = (
    "link1", "link2", "link3", "link4", "link5", "link6", "link7", "flange",
    "finger_base", "finger_base", "finger_base", "grasp_point",
)  # fmt: skip
ROBOT_KEYPOINT_INDICES = (10, 11)

# HR Person_2: the tele-operator's wrist and hand (about 0.067 m apart).
TELEOP_POINTS = ("wrist", "hand")


def yup_to_zup(points: np.ndarray) -> np.ndarray:
    """Motive y-up -> z-up: (x, y, z) -> (-x, z, y). The map is an involution (also z-up -> y-up)."""
    points = np.asarray(points)
    out = np.empty_like(points)
    out[..., 0] = -points[..., 0]
    out[..., 1] = points[..., 2]
    out[..., 2] = points[..., 1]
    return out


zup_to_yup = yup_to_zup  # the same map: applying it twice is the identity


def mapping_json_path() -> Path:
    """The copy of CoMaD's marker-name-to-index map that ships with this package."""
    return Path(__file__).resolve().with_name("comad_mapping.json")


@dataclass
class Episode:
    """One episode in the contract's frame (z-up, metres), at ``rate_hz``.

    ``human`` is the person being forecast (Person_1); ``other`` is the partner as the model sees it:
    a human partner's LHandOut/RHandOut (HH) or the robot's two keypoints (HR).
    """

    human: np.ndarray  # float32 [T, 9, 3]
    other: np.ndarray  # float32 [T, 2, 3]
    kind: str  # "HH" or "HR"
    task: str
    name: str
    rate_hz: float = float(CAPTURE_RATE_HZ)
    teleop: np.ndarray | None = None  # HR: float32 [T, 2, 3], the tele-operator's wrist and hand
    partner_human: np.ndarray | None = None  # HH: float32 [T, 9, 3], Person_2's 9 joints
    subjects: dict = field(default_factory=dict)  # metadata.json: {"Person_1": id, ...}
    # Full on-disk arrays (z-up) by data.json key, when loaded with keep_markers=True or produced by
    # the generator: HH Person_1/Person_2 [T, 25, 3]; HR Person_1 [T, 11, 3], Robot [T, 12, 3].
    markers: dict | None = None
    # Scene facts of generated episodes (objects, who went where and when), from scene.json; None for
    # recorded data. Not part of CoMaD's format: the loader reads it only if the file is there.
    info: dict | None = None

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"kind must be one of {KINDS}, got {self.kind!r}")
        self.human = np.asarray(self.human, dtype=np.float32)
        self.other = np.asarray(self.other, dtype=np.float32)
        n = len(self.human)
        if self.human.shape[1:] != (len(HUMAN_JOINTS), 3):
            raise ValueError(f"human must be [T, 9, 3], got {self.human.shape}")
        if self.other.shape != (n, 2, 3):
            raise ValueError(f"other must be [{n}, 2, 3], got {self.other.shape}")
        if self.teleop is not None:
            self.teleop = np.asarray(self.teleop, dtype=np.float32)
            if self.teleop.shape != (n, 2, 3):
                raise ValueError(f"teleop must be [{n}, 2, 3], got {self.teleop.shape}")
        if self.partner_human is not None:
            self.partner_human = np.asarray(self.partner_human, dtype=np.float32)
            if self.partner_human.shape != (n, len(HUMAN_JOINTS), 3):
                raise ValueError(f"partner_human must be [{n}, 9, 3], got {self.partner_human.shape}")

    def __len__(self) -> int:
        return len(self.human)

    @property
    def key(self) -> str:
        """A name unique across kinds and tasks: "HR/cabinet/episode_3"."""
        return f"{self.kind}/{self.task}/{self.name}"

    @property
    def duration_s(self) -> float:
        return len(self) / self.rate_hz


# --- reading -------------------------------------------------------------------------------------


def _read_json(path: Path):
    data = path.read_bytes()
    return orjson.loads(data) if orjson is not None else json.loads(data)


def _array(frames, n_points: int, key: str, path: Path) -> np.ndarray:
    array = np.asarray(frames, dtype=np.float64)
    if array.ndim != 3 or array.shape[1:] != (n_points, 3):
        raise ValueError(f"{path}: {key} must be [T, {n_points}, 3], got {array.shape}")
    return array


def _infer_names(episode_dir: Path) -> tuple[str | None, str | None, str]:
    """(task, kind, name) from ``.../{task}/{kind}/{episode}`` or the snapshot's ``.../{task}/{kind}``."""
    if episode_dir.name in KINDS:
        return episode_dir.parent.name, episode_dir.name, f"{episode_dir.parent.name}_{episode_dir.name}"
    if episode_dir.parent.name in KINDS:
        return episode_dir.parent.parent.name, episode_dir.parent.name, episode_dir.name
    return None, None, episode_dir.name


def load_episode(path, task: str | None = None, kind: str | None = None, keep_markers: bool = False) -> Episode:
    """Load one episode (its directory or its data.json) into the contract's frame at 120 Hz.

    ``task`` and ``kind`` default to the names in the path; the kind is also checked against the file
    (a file with a ``Robot`` entry is HR). ``keep_markers`` keeps every on-disk point in ``markers``.
    """
    path = Path(path)
    data_path = path if path.suffix == ".json" else path / "data.json"
    episode_dir = data_path.parent
    path_task, path_kind, name = _infer_names(episode_dir)
    data = _read_json(data_path)
    file_kind = "HR" if "Robot" in data else "HH"
    kind = kind or path_kind or file_kind
    if kind != file_kind:
        raise ValueError(f"{data_path}: asked for kind {kind!r} but the file holds {file_kind} data")
    task = task or path_task
    if not task:
        raise ValueError(f"{data_path}: no task given and none in the path ({{task}}/{{kind}}/{{episode}})")
    meta_path = episode_dir / "metadata.json"
    subjects = _read_json(meta_path) if meta_path.exists() else {}
    scene_path = episode_dir / SCENE_FILE
    info = _read_json(scene_path) if scene_path.exists() else None

    markers: dict[str, np.ndarray] = {}
    if kind == "HH":
        p1 = yup_to_zup(_array(data["Person_1"], len(HH_MARKERS), "Person_1", data_path))
        p2 = yup_to_zup(_array(data["Person_2"], len(HH_MARKERS), "Person_2", data_path))
        n = min(len(p1), len(p2))
        p1, p2 = p1[:n], p2[:n]
        human = p1[:, HH_JOINT_INDICES]
        partner = p2[:, HH_JOINT_INDICES]
        other = partner[:, PARTNER_JOINT_INDICES]
        teleop = None
        markers = {"Person_1": p1, "Person_2": p2}
    else:
        p1 = _array(data["Person_1"], len(HR_PERSON_POINTS), "Person_1", data_path)
        robot = _array(data["Robot"], len(ROBOT_POINTS), "Robot", data_path)
        p2 = _array(data["Person_2"], 2, "Person_2", data_path) if data.get("Person_2") else None
        n = min(len(p1), len(robot), len(p2) if p2 is not None else len(p1))
        p1, robot = p1[:n], robot[:n]
        human = p1[:, HR_JOINT_INDICES]
        other = robot[:, ROBOT_KEYPOINT_INDICES]
        partner = None
        teleop = p2[:n] if p2 is not None else None
        markers = {"Person_1": p1, "Robot": robot}
        if teleop is not None:
            markers["Person_2"] = teleop
    return Episode(
        human=human,
        other=other,
        kind=kind,
        task=task,
        name=name,
        rate_hz=float(CAPTURE_RATE_HZ),
        teleop=teleop,
        partner_human=partner,
        subjects=dict(subjects),
        markers={k: v.astype(np.float32) for k, v in markers.items()} if keep_markers else None,
        info=info,
    )


def list_tasks(root, split: str, kind: str) -> list[str]:
    """Tasks that have ``kind`` episodes under ``root/split``, sorted."""
    split_dir = Path(root) / split
    if not split_dir.is_dir():
        return []
    return sorted(p.name for p in split_dir.iterdir() if (p / kind).is_dir())


def episode_dirs(root, split: str, kind: str, tasks: str | Iterable[str] | None = None) -> list[Path]:
    """Episode directories under ``root/split/{task}/kind``, sorted; only ``tasks`` if given."""
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")
    if isinstance(tasks, str):
        tasks = [tasks]
    available = list_tasks(root, split, kind)
    if not available:
        raise FileNotFoundError(f"no {kind} episodes under {Path(root) / split}")
    wanted = available if tasks is None else list(tasks)
    missing = [t for t in wanted if t not in available]
    if missing:
        raise FileNotFoundError(
            f"no {kind} episodes of task(s) {missing} under {Path(root) / split}; found {available}"
        )
    out = []
    for task in wanted:
        kind_dir = Path(root) / split / task / kind
        out += sorted(p for p in kind_dir.iterdir() if (p / "data.json").is_file())
    return out


def iter_episodes(
    root, split: str, kind: str, tasks: str | Iterable[str] | None = None, keep_markers: bool = False
) -> Iterator[Episode]:
    """Episodes of ``kind`` under ``root/split``, task by task, in sorted order.

    ``tasks`` (a name or a list) restricts the tasks; a requested task that is not there is an error,
    never a silent fall-back to all tasks.
    """
    for episode_dir in episode_dirs(root, split, kind, tasks):
        yield load_episode(episode_dir, task=episode_dir.parent.parent.name, kind=kind, keep_markers=keep_markers)


# --- writing -------------------------------------------------------------------------------------


def _dumps(obj) -> bytes:
    if orjson is not None:
        return orjson.dumps(obj, option=orjson.OPT_SERIALIZE_NUMPY)
    return json.dumps(
        {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in obj.items()}
    ).encode()


def _full(markers: dict | None, key: str, n_frames: int, n_points: int) -> np.ndarray:
    """The full on-disk array for ``key``: from ``markers`` if given, else zeros (missing)."""
    if markers is not None and key in markers:
        array = np.array(markers[key], dtype=np.float32)
        if array.shape != (n_frames, n_points, 3):
            raise ValueError(f"markers[{key!r}] must be [{n_frames}, {n_points}, 3], got {array.shape}")
        return array
    return np.zeros((n_frames, n_points, 3), np.float32)


def episode_to_json(episode: Episode) -> dict[str, np.ndarray]:
    """The data.json content of ``episode`` (in the file's frame), as float32 arrays by key.

    The contract fields always win: they are written into their slots of the full arrays taken from
    ``episode.markers``. Points that neither supplies are written as 0 (the dataset's "missing"); for
    HR without ``markers["Robot"]`` the finger base (indices 8, 9, 10) is filled from the first
    keypoint and the arm links (0..7) are left at 0.
    """
    n = len(episode)
    markers = episode.markers
    if episode.kind == "HH":
        if episode.partner_human is None:
            raise ValueError("an HH episode needs partner_human (Person_2's 9 joints) to be written")
        p1 = _full(markers, "Person_1", n, len(HH_MARKERS))
        p2 = _full(markers, "Person_2", n, len(HH_MARKERS))
        p1[:, HH_JOINT_INDICES] = episode.human
        p2[:, HH_JOINT_INDICES] = episode.partner_human
        return {"Person_1": zup_to_yup(p1), "Person_2": zup_to_yup(p2)}
    p1 = _full(markers, "Person_1", n, len(HR_PERSON_POINTS))
    p1[:, HR_JOINT_INDICES] = episode.human
    robot = _full(markers, "Robot", n, len(ROBOT_POINTS))
    if markers is None or "Robot" not in markers:
        robot[:, 8] = robot[:, 9] = episode.other[:, 0]
    robot[:, ROBOT_KEYPOINT_INDICES] = episode.other
    out = {"Person_1": p1}
    if episode.teleop is not None:
        out["Person_2"] = episode.teleop
    out["Robot"] = robot
    return out


def write_episode(path, episode: Episode) -> Path:
    """Write ``episode`` as ``path/data.json`` + ``path/metadata.json`` in CoMaD's on-disk format.

    The episode must be at the capture rate (120 Hz), as the dataset is. ``episode.info`` (generated
    data) goes to ``scene.json`` beside it. Returns the directory.
    """
    if abs(episode.rate_hz - CAPTURE_RATE_HZ) > 1e-9:
        raise ValueError(f"CoMaD files are {CAPTURE_RATE_HZ} Hz; this episode is {episode.rate_hz} Hz")
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    (path / "data.json").write_bytes(_dumps(episode_to_json(episode)))
    subjects = dict(episode.subjects)
    if not subjects:
        subjects = {"Person_1": 0} if episode.kind == "HR" else {"Person_1": 0, "Person_2": 1}
    (path / "metadata.json").write_bytes(json.dumps(subjects, indent=4).encode())
    if episode.info is not None:
        (path / SCENE_FILE).write_bytes(_dumps(episode.info))
    return path
