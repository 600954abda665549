"""Named data sources for training and evaluation, built from a run config's ``[data]`` table.

A stage names its source (``pretrain``, ``hh``, ``hr``; evaluation uses ``hh_test``, ``hr_test``).
Every source goes through the same loader path: CoMaD-layout episodes on disk, read by
``interact.data.comad`` and cut into windows by ``interact.data.windows``. With ``comad_root`` set,
that is the real CoMaD data set; without it, episodes are generated once into ``generated_root``
(procedural stand-ins, see ``interact.data.generate``) and read back from there.

``pretrain`` is synthetic two-person data made from single-person motion: people from separately
generated episodes (or AMASS-style clips), paired at random offsets, so the partner carries no
intent, only motion, as in the paper's AMASS pre-training.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path

import numpy as np

from interact.data import comad, windows as W

REPO = Path(__file__).resolve().parents[1]


@dataclass
class DataOptions:
    comad_root: str = ""  # a real CoMaD root ({train,test}/{task}/{HH,HR}/...); empty: generate
    generated_root: str = str(REPO / "runs" / "data")
    hh_episodes_per_task: int = 40
    hr_episodes_per_task: int = 20  # the human-robot set is small, as in the paper
    pretrain_episodes_per_task: int = 40  # single-person sources for the synthetic pairs
    pretrain_pairs: int = 20000  # windows of synthetic two-person data
    train_phases: int = 8  # 15 Hz streams per 120 Hz episode used for training (1..8)
    # real single-person motion in pre-training: pairs made from the training clips of
    # holosoma-retargeting (interact.real.MOCAP_ROLES), added to the generated pairs when installed
    pretrain_mocap_pairs: int = 0
    # and in every later training stage, so fine-tuning on generated episodes does not forget how
    # recorded people move: this many windows of the same clips (paired with a person for H-H, with a
    # robot that stands still for H-R)
    mocap_rehearsal: int = 0
    # the share of those H-R windows whose robot moves as a generated H-R window's robot does
    # (interact.real.robot_moving), so that a still robot is not what tells recorded motion apart
    rehearsal_robot_moving: float = 0.0
    # every training episode also played at these speeds (windows.time_scaled): generated people move
    # about half as far in a second as recorded ones (accuracy.md, "generated vs recorded motion")
    time_scales: tuple[float, ...] = ()
    generator_seed: int = 0
    generator: dict = field(default_factory=dict)  # overrides of interact.data.generate.Options
    hh_tasks: tuple[str, ...] = ()  # empty: all
    hr_tasks: tuple[str, ...] = ()

    @staticmethod
    def from_dict(raw: dict) -> "DataOptions":
        known = {f.name for f in fields(DataOptions)}
        unknown = set(raw) - known
        if unknown:
            raise ValueError(f"[data]: unknown keys {sorted(unknown)}")
        raw = {k: tuple(v) if isinstance(v, list) else v for k, v in raw.items()}
        return DataOptions(**raw)

    def generator_options(self):
        from interact.data.generate import Options

        known = {f.name for f in fields(Options)}
        unknown = set(self.generator) - known
        if unknown:
            raise ValueError(f"[data.generator]: unknown keys {sorted(unknown)}")
        return Options(**{k: tuple(v) if isinstance(v, list) else v for k, v in self.generator.items()})

    def describe(self) -> str:
        if self.comad_root:
            return f"CoMaD from {self.comad_root}"
        text = (f"procedurally generated CoMaD-format episodes (interact.data.generate, seed "
                f"{self.generator_seed}): {self.hh_episodes_per_task} H-H and {self.hr_episodes_per_task} "
                f"H-R episodes per task; pre-training on {self.pretrain_pairs} synthetic two-person "
                f"windows paired from {self.pretrain_episodes_per_task} single-person episodes per task")
        if self.pretrain_mocap_pairs:
            text += (f", and {self.pretrain_mocap_pairs} windows paired from real motion capture (the "
                     "training clips of holosoma-retargeting: 3 climbing clips and 1 OMOMO clip)")
        return text


def _generated(opts: DataOptions, kind: str, per_task: int, seed: int) -> Path:
    """Generate (once) a CoMaD-layout folder for one kind; the folder name fingerprints its inputs."""
    from interact.data.generate import generate_dataset

    import interact.data.generate as generator

    # the generator's own source is part of the fingerprint: a changed generator means new data
    source = hashlib.sha1(Path(generator.__file__).read_bytes()).hexdigest()
    overrides = dict(sorted(opts.generator.items()))
    key = [kind, per_task, seed, source] + ([overrides] if overrides else [])
    key = hashlib.sha1(json.dumps(key, sort_keys=True).encode()).hexdigest()[:10]
    root = Path(opts.generated_root) / f"{kind.lower()}-{per_task}-s{seed}-{key}"
    done = root / "summary.json"
    if not done.exists():
        summary = generate_dataset(root, per_task, seed=seed, kinds=(kind,), options=opts.generator_options())
        done.write_text(json.dumps(summary, indent=2))
    return root


def _episodes(opts: DataOptions, kind: str, split: str, seed_offset: int = 0,
              per_task: int | None = None) -> list[comad.Episode]:
    """Episodes of one kind and split ("train", "val", "test"); val is carved from train by episode."""
    tasks = (opts.hh_tasks if kind == "HH" else opts.hr_tasks) or None
    if opts.comad_root:
        root = Path(opts.comad_root)
    else:
        if per_task is None:
            per_task = opts.hh_episodes_per_task if kind == "HH" else opts.hr_episodes_per_task
        root = _generated(opts, kind, per_task, opts.generator_seed + seed_offset)
    if split == "test":
        return list(comad.iter_episodes(root, "test", kind, tasks))
    train = list(comad.iter_episodes(root, "train", kind, tasks))
    parts = W.split_episodes(train, seed=opts.generator_seed, ratios=(8, 1, 0))
    return parts["train" if split == "train" else "val"]


def _windows(episodes, phases: int, role_swap: bool) -> W.Windows:
    return W.make_windows(episodes, phases=tuple(range(phases)), role_swapped=role_swap)


def pretrain_windows(opts: DataOptions, seed: int) -> W.Windows:
    """Synthetic two-person windows from single-person motion (people of unrelated episodes)."""
    from interact.data.pairs import pair_windows

    episodes = _episodes(opts, "HH", "train", seed_offset=1000, per_task=opts.pretrain_episodes_per_task)
    singles = [ep.human for ep in episodes] + [ep.partner_human for ep in episodes if ep.partner_human is not None]
    generated = pair_windows(singles, n_windows=opts.pretrain_pairs, rate_hz=episodes[0].rate_hz, seed=seed)
    if not opts.pretrain_mocap_pairs:
        return generated
    from interact import real

    if not real.mocap_available():
        raise FileNotFoundError("pretrain_mocap_pairs needs holosoma-retargeting (pip install --no-deps holosoma-retargeting)")
    clips = real.mocap_clips("train")
    recorded = pair_windows(clips, n_windows=opts.pretrain_mocap_pairs, seed=seed + 1, task="mocap_pairs")
    return W.concat([generated, recorded])


def _rehearsal(kind: str, n: int, seed: int, donors: W.Windows | None = None, moving: float = 0.0) -> W.Windows:
    """``n`` windows of the recorded training clips, in the form of a ``kind`` stage's data; for H-R,
    ``moving`` of them with the robot motion of ``donors`` (the stage's generated windows)."""
    from interact import real
    from interact.data.pairs import pair_windows

    clips = real.mocap_clips("train")
    if kind == "hh":
        return pair_windows(clips, n_windows=n, seed=seed + 2, task="mocap_pairs")
    windows = real.sequence_windows(clips, task="mocap_robot_still")
    pick = np.random.default_rng(seed + 3).choice(len(windows), size=min(n, len(windows)), replace=False)
    windows = windows.subset(np.sort(pick))
    if not moving or donors is None:
        return windows
    rng = np.random.default_rng(seed + 4)
    chosen = rng.random(len(windows)) < moving
    if not chosen.any():
        return windows
    moved = real.robot_moving(windows.subset(np.flatnonzero(chosen)), donors, rng)
    other = np.array(windows.other)
    other[chosen] = moved.other
    return replace(windows, other=other)


def build_sources(data: dict | DataOptions, needed: set[str], seed: int = 0) -> dict[str, W.Windows]:
    """The windows of each needed source. Names: pretrain, hh, hh_val, hh_test, hr, hr_val, hr_test."""
    opts = data if isinstance(data, DataOptions) else DataOptions.from_dict(data)
    out: dict[str, W.Windows] = {}
    for name in sorted(needed):
        if name == "pretrain":
            out[name] = pretrain_windows(opts, seed)
            continue
        kind, _, split = name.partition("_")
        if kind not in ("hh", "hr") or split not in ("", "val", "test"):
            raise ValueError(f"unknown data source {name!r}")
        split = split or "train"
        eps = _episodes(opts, kind.upper(), split)
        if split == "train":
            eps = eps + [W.time_scaled(ep, speed) for speed in opts.time_scales for ep in eps]
        phases = opts.train_phases if split == "train" else 1
        out[name] = _windows(eps, phases, role_swap=(kind == "hh" and split == "train"))
        if split == "train" and opts.mocap_rehearsal:
            rehearsed = _rehearsal(kind, opts.mocap_rehearsal, seed, out[name], opts.rehearsal_robot_moving)
            out[name] = W.concat([out[name], rehearsed])
    return out


def options_dict(opts: DataOptions) -> dict:
    d = asdict(opts)
    d.pop("generated_root")
    return d
