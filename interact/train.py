"""Staged training: pre-train on two-person data, fine-tune on human-human, transfer to human-robot.

A run is a list of stages from a TOML config (``configs/*.toml``). Each stage starts from the weights
of the stage it names, trains on one data source with one partner kind (a human partner or the robot),
and may add the alignment loss of the paper (Eq. 4-5):

    L = lambda_p * MPJPE + lambda_h * (1 - cos(f_R(s_R), f_H(s_H))) + lambda_f * (same for the query layers)

where (s_R, s_H) are paired robot and tele-operator poses. Each stage writes a checkpoint per epoch
(resumable), a JSON-lines log, and a final checkpoint that ``interact export`` turns into a model.

Runs on one process or several under ``torchrun`` (DistributedDataParallel over gloo on CPU): each
rank trains on its shard of every epoch's permutation and gradients are averaged.
"""

from __future__ import annotations

import json
import math
import os
import time
import tomllib
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
import torch.nn.functional as F

from interact import contract as C
from interact.checkpoint import load_state, save_checkpoint
from interact.model import InteRACT, ModelConfig

T = C.HISTORY_FRAMES


@dataclass
class StageConfig:
    name: str
    data: str  # a data source name: see interact.datasets.SOURCES
    partner: str = "human"  # which input layers the other agent uses: "human" or "robot"
    init: str | None = None  # the stage whose final weights this stage starts from
    epochs: int = 30
    lr: float = 3e-4
    weight_decay: float = 1e-5
    batch_size: int = 256
    milestones: list[int] = field(default_factory=lambda: [15, 25])
    gamma: float = 0.1
    align: bool = False
    lambda_p: float = 1.0
    lambda_h: float = 0.1
    lambda_f: float = 0.1
    max_windows: int | None = None  # windows per epoch, drawn afresh each epoch (default: all)
    # keep the epoch with the lowest FDE on the recorded selection set (interact.real), not the last:
    # the training budget chosen on real motion rather than on generated validation data
    select_on_recorded: bool = False


@dataclass
class RunConfig:
    name: str
    model: ModelConfig
    stages: list[StageConfig]
    seed: int = 0
    data: dict = field(default_factory=dict)  # options for the data sources (sizes, seeds)
    rotate_augment: bool = True  # random rotation of each scene about the vertical axis
    mirror_augment: bool = True  # half the scenes mirrored left-right (left and right joints swapped)
    stall_augment: float = 0.3  # share of windows whose frames repeat at random, as recordings stall
    # share of H-R windows whose robot is moved up to robot_away_max_m farther from the person (the
    # recorded CoMaD scene has it about twice as far as the generated ones); off unless asked for
    robot_away_augment: float = 0.0
    robot_away_max_m: float = 1.0
    # torch threads per process: these small models train fastest on one (on a busy 2-core machine,
    # two threads were 10x slower than one); scale out with more torchrun processes instead
    threads: int = 1

    @staticmethod
    def from_toml(path: Path) -> "RunConfig":
        raw = tomllib.loads(Path(path).read_text())
        return RunConfig.from_dict(raw)

    @staticmethod
    def from_dict(raw: dict) -> "RunConfig":
        known = {f.name for f in fields(StageConfig)}
        stages = []
        for s in raw["stages"]:
            unknown = set(s) - known
            if unknown:
                raise ValueError(f"stage {s.get('name')!r}: unknown keys {sorted(unknown)}")
            stages.append(StageConfig(**s))
        # the plain options keep the dataclass's defaults where the config is silent
        options = {k: raw[k] for k in RUN_OPTIONS if k in raw}
        return RunConfig(name=raw["name"], model=ModelConfig(**raw.get("model", {})), stages=stages,
                         data=raw.get("data", {}), **options)

    def to_dict(self) -> dict:
        return {"name": self.name, "model": self.model.to_dict(),
                "stages": [asdict(s) for s in self.stages], "seed": self.seed, "data": self.data,
                "rotate_augment": self.rotate_augment, "threads": self.threads,
                "mirror_augment": self.mirror_augment, "stall_augment": self.stall_augment,
                "robot_away_augment": self.robot_away_augment, "robot_away_max_m": self.robot_away_max_m}


# the RunConfig fields a config gives as plain top-level values
RUN_OPTIONS = ("seed", "rotate_augment", "mirror_augment", "stall_augment", "robot_away_augment",
               "robot_away_max_m", "threads")


# ----------------------------------------------------------------------------------------------
# distributed helpers (no-ops on one process)

def world() -> tuple[int, int]:
    if dist.is_available() and dist.is_initialized():
        return dist.get_rank(), dist.get_world_size()
    return 0, 1


def maybe_init_distributed() -> None:
    if int(os.environ.get("WORLD_SIZE", "1")) > 1 and not dist.is_initialized():
        dist.init_process_group("gloo")


def seed_everything(seed: int) -> None:
    torch.manual_seed(seed)
    np.random.seed(seed)
    torch.use_deterministic_algorithms(True, warn_only=True)


# ----------------------------------------------------------------------------------------------
# the loss

def mpjpe(pred: torch.Tensor, truth: torch.Tensor) -> torch.Tensor:
    """Mean per-joint position error over all frames, metres: [..., F, 9, 3] -> scalar."""
    return (pred - truth).norm(dim=-1).mean()


def rotate_z(batch: dict[str, torch.Tensor], generator: torch.Generator) -> dict[str, torch.Tensor]:
    """Rotate each scene (tele-operator included, so pairs stay paired) about the vertical axis
    through its person's last back-top position."""
    n = batch["human"].shape[0]
    theta = torch.rand(n, generator=generator) * 2 * math.pi
    c, s = torch.cos(theta), torch.sin(theta)
    R = torch.zeros(n, 3, 3)
    R[:, 0, 0], R[:, 0, 1], R[:, 1, 0], R[:, 1, 1], R[:, 2, 2] = c, -s, s, c, 1.0
    pivot = batch["human"][:, T - 1, 0].clone()  # [N, 3]
    pivot[:, 2] = 0.0
    out = {}
    for k, v in batch.items():
        if v.dim() >= 3 and v.shape[-1] == 3:
            shape = v.shape
            flat = v.reshape(n, -1, 3) - pivot[:, None]
            out[k] = (flat @ R.transpose(1, 2) + pivot[:, None]).reshape(shape)
        else:
            out[k] = v
    return out


MIRROR_JOINTS = (0, 2, 1, 4, 3, 6, 5, 8, 7)  # each joint's left-right counterpart


def mirror(batch: dict[str, torch.Tensor], generator: torch.Generator) -> dict[str, torch.Tensor]:
    """Mirror half the scenes through the vertical plane x = pivot_x (y kept, x negated about the
    person's last back-top), swapping the person's left and right joints, and a human partner's two
    hands (a robot's two keypoints lie on one axis, so they keep their order)."""
    n = batch["human"].shape[0]
    flip = torch.rand(n, generator=generator) < 0.5
    if not bool(flip.any()):
        return batch
    pivot_x = batch["human"][:, T - 1, 0, 0]  # [N]
    out = dict(batch)
    for key, v in batch.items():
        if v.dim() < 3 or v.shape[-1] != 3:
            continue
        m = v.clone()
        m[..., 0] = 2 * pivot_x.view(-1, *([1] * (v.dim() - 2))) - v[..., 0]
        if key == "human":
            m = m[:, :, list(MIRROR_JOINTS)]
        elif key == "other" and "other_is_robot" in batch:
            swapped = m[:, :, [1, 0]]
            human_partner = ~batch["other_is_robot"]
            m = torch.where(human_partner.view(-1, 1, 1, 1), swapped, m)
        out[key] = torch.where(flip.view(-1, *([1] * (v.dim() - 1))), m, v)
    return out


def stall(batch: dict[str, torch.Tensor], generator: torch.Generator, share: float) -> dict[str, torch.Tensor]:
    """In ``share`` of the windows, repeat frames at random (each frame held with probability 0.3), the
    way a recording that stalls shows the last pose again and then jumps; every agent alike."""
    human = batch["human"]
    n, L = human.shape[:2]
    chosen = torch.rand(n, generator=generator) < share
    held = (torch.rand(n, L, generator=generator) < 0.3) & chosen[:, None]
    held[:, 0] = False
    steps = torch.arange(L).expand(n, L)
    index = torch.where(held, torch.zeros_like(steps), steps).cummax(dim=1).values  # [N, L]
    out = dict(batch)
    for key, v in batch.items():
        if v.dim() >= 3 and v.shape[1] == L and v.shape[-1] == 3:
            out[key] = torch.gather(v, 1, index.view(n, L, *([1] * (v.dim() - 2))).expand_as(v))
    return out


def robot_away(batch: dict[str, torch.Tensor], generator: torch.Generator, share: float, max_m: float):
    """In ``share`` of the H-R windows, the robot (its whole window) moved a uniform 0 to ``max_m``
    metres farther from the person, horizontally, along the line from the person's last head position
    to the robot's last keypoints; the person's motion stays as it was."""
    if "other_is_robot" not in batch:
        return batch
    other, human = batch["other"], batch["human"]
    n = other.shape[0]
    chosen = (torch.rand(n, generator=generator) < share) & batch["other_is_robot"]
    if not bool(chosen.any()):
        return batch
    away = other[:, T - 1].mean(dim=1) - human[:, T - 1, 0]  # [N, 3]
    away[:, 2] = 0.0
    away = away / away.norm(dim=-1, keepdim=True).clamp_min(1e-6)
    distance = torch.rand(n, generator=generator) * max_m * chosen  # [N], 0 where not chosen
    return {**batch, "other": other + (distance[:, None] * away)[:, None, None, :]}


def augmentation(cfg: RunConfig) -> dict:
    """What the training windows went through on their way in, as a model card states it."""
    return {"rotate_about_vertical": cfg.rotate_augment, "mirror_left_right": cfg.mirror_augment,
            "stalled_frames_share": cfg.stall_augment,
            "robot_moved_away_share": cfg.robot_away_augment, "robot_moved_away_max_m": cfg.robot_away_max_m}


class TrainStep(torch.nn.Module):
    """The whole loss inside one forward, so DistributedDataParallel sees every parameter's use."""

    def __init__(self, model: InteRACT, stage: StageConfig):
        super().__init__()
        self.model, self.stage = model, stage

    def forward(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict[str, float]]:
        st, m = self.stage, self.model
        human, other = batch["human"], batch["other"]  # [B, 30, 9, 3], [B, 30, 2, 3]
        query = other[:, -1:]  # the other agent at t + 1 s: [B, 1, 2, 3]
        pred = m(human[:, :T], other[:, :T], query, partner=st.partner)[:, 0]  # [B, F, 9, 3]
        pred_loss = mpjpe(pred, human[:, T:])
        loss = st.lambda_p * pred_loss
        parts = {"mpjpe": float(pred_loss.detach())}
        if st.align and m.cfg.uses_candidates and "teleop" in batch:  # marginal models have no partner query
            a_h, a_f = self.alignment(batch)
            loss = loss + st.lambda_h * a_h + st.lambda_f * a_f
            parts.update(align_hist=float(a_h.detach()), align_fut=float(a_f.detach()))
        return loss, parts

    def alignment(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """1 - cosine similarity between robot and paired human embeddings (paper Eq. 4).

        The tele-operator stands elsewhere, so their wrist and hand are first moved into the scene
        by the translation that puts their centroid over the window on the robot keypoints'
        centroid; then both are offset and turned into the scene's frame exactly as the model does its inputs.
        """
        m = self.model
        mask = batch["has_teleop"]
        if not bool(mask.any()):
            zero = torch.zeros((), requires_grad=True)
            return zero, zero
        robot = batch["other"][mask]  # [M, 30, 2, 3]
        teleop = batch["teleop"][mask]
        teleop = teleop - teleop.mean((1, 2), keepdim=True) + robot.mean((1, 2), keepdim=True)
        history = batch["human"][mask][:, :T]
        _, origin = m.offsets(history)  # [M, 1, 6]
        R = m.frame(history)  # [M, 3, 3]
        s_r = m.turn(robot.reshape(*robot.shape[:2], C.OTHER_DIM) - origin, R)  # [M, 30, 6]
        s_h = m.turn(teleop.reshape(*teleop.shape[:2], C.OTHER_DIM) - origin, R)
        hist = 1 - F.cosine_similarity(m.embed_history(s_r, "robot"), m.embed_history(s_h, "human"), dim=-1)
        fut = 1 - F.cosine_similarity(m.embed_future(s_r, "robot"), m.embed_future(s_h, "human"), dim=-1)
        return hist.mean(), fut.mean()


def to_batch(windows, idx: np.ndarray) -> dict[str, torch.Tensor]:
    batch = {
        "human": torch.from_numpy(np.ascontiguousarray(windows.human[idx], np.float32)),
        "other": torch.from_numpy(np.ascontiguousarray(windows.other[idx], np.float32)),
    }
    if getattr(windows, "other_is_robot", None) is not None:
        batch["other_is_robot"] = torch.from_numpy(np.asarray(windows.other_is_robot[idx], bool))
    if getattr(windows, "teleop", None) is not None:
        batch["teleop"] = torch.from_numpy(np.ascontiguousarray(windows.teleop[idx], np.float32))
        batch["has_teleop"] = torch.from_numpy(np.asarray(windows.has_teleop[idx], bool))
    return batch


# ----------------------------------------------------------------------------------------------
# one stage

def train_stage(model: InteRACT, stage: StageConfig, windows, out_dir: Path, seed: int,
                rotate_augment: bool = True, progress: bool = True, log=None,
                mirror_augment: bool = False, stall_augment: float = 0.0,
                robot_placement: tuple[float, float] = (0.0, 0.0)) -> InteRACT:  # fmt: skip
    """Train ``model`` in place on ``windows`` for one stage; resumes from the stage's last epoch."""
    rank, size = world()
    out_dir = Path(out_dir)
    # decoupled decay (AdamW): with Adam's L2 form the decay term is rescaled by the adaptive step, and
    # while the zero-initialised head passes no gradient back it would shrink every weight at the full
    # learning rate
    opt = torch.optim.AdamW(model.parameters(), lr=stage.lr, weight_decay=stage.weight_decay)
    sched = torch.optim.lr_scheduler.MultiStepLR(opt, milestones=stage.milestones, gamma=stage.gamma)
    start_epoch = 0
    resume = out_dir / f"{stage.name}.last.pt"
    if resume.exists():
        state = load_state(resume)
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        sched.load_state_dict(state["scheduler"])
        start_epoch = state["epoch"] + 1

    step_module = TrainStep(model, stage)
    if size > 1:
        step_module = torch.nn.parallel.DistributedDataParallel(step_module, find_unused_parameters=True)

    total = len(windows.human)
    n = min(total, stage.max_windows) if stage.max_windows else total  # windows per epoch
    steps_per_epoch = max(1, n // (stage.batch_size * size))
    select = _recorded_selection(stage.partner) if stage.select_on_recorded and rank == 0 else None
    best_path = out_dir / f"{stage.name}.best.pt"
    best = load_state(best_path)["info"]["selection"] if select and start_epoch and best_path.exists() else None
    for epoch in range(start_epoch, stage.epochs):
        model.train()
        rng = np.random.default_rng([seed, epoch])
        perm = rng.permutation(total)[:n][rank::size]  # a fresh random subset each epoch when capped
        gen = torch.Generator().manual_seed(seed * 1000 + epoch * 10 + rank)
        # the robot's placement draws from its own stream, so that switching it on leaves every other
        # draw as it was (a model that ignores the robot trains exactly as without it)
        placement_gen = torch.Generator().manual_seed(seed * 1000 + epoch * 10 + rank + 500_000)
        bar = _progress(steps_per_epoch, f"{stage.name} {epoch + 1}/{stage.epochs}", progress and rank == 0)
        t0, seen = time.perf_counter(), 0
        for step in range(steps_per_epoch):
            idx = np.sort(perm[step * stage.batch_size:(step + 1) * stage.batch_size])
            batch = to_batch(windows, idx)
            if rotate_augment:
                batch = rotate_z(batch, gen)
            if mirror_augment:
                batch = mirror(batch, gen)
            if stall_augment > 0:
                batch = stall(batch, gen, stall_augment)
            if robot_placement[0] > 0:  # (share, farthest metres)
                batch = robot_away(batch, placement_gen, *robot_placement)
            loss, parts = step_module(batch)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            seen += len(idx)
            rate = seen * size / max(time.perf_counter() - t0, 1e-9)
            if bar is not None:
                bar.set_postfix(mpjpe_mm=f"{parts['mpjpe'] * 1000:.1f}", win_s=f"{rate:.0f}")
                bar.update(1)
            if log is not None and rank == 0:
                log({"stage": stage.name, "epoch": epoch, "step": step, "lr": sched.get_last_lr()[0],
                     "loss": float(loss.detach()), **parts, "windows_per_s": rate})
        if bar is not None:
            bar.close()
        sched.step()
        if select is not None:
            fde = select(model)
            if log is not None:
                log({"stage": stage.name, "epoch": epoch, "selection_fde_mm": fde})
            if best is None or fde < best["fde_mm"]:
                best = {"epoch": epoch, "fde_mm": round(fde, 2), "epochs": stage.epochs}
                save_checkpoint(best_path, model, {"selection": best})
        if rank == 0:
            save_checkpoint(resume, model, {}, optimizer=opt, scheduler=sched, epoch=epoch)
    if dist.is_initialized() and stage.select_on_recorded:
        dist.barrier()
    if stage.select_on_recorded and best_path.exists():
        model.load_state_dict(load_state(best_path)["model"])
    return model


def _recorded_selection(partner: str):
    """FDE (mm) on the recorded selection set of interact.real, as a function of the model."""
    from interact import real
    from interact.metrics import per_window_errors

    windows = real.selection_windows()
    truth = np.asarray(windows.human[:, T:])

    def fde(model: InteRACT) -> float:
        pred = real.forecasts(real.torch_forecaster(model, partner), windows)
        model.train()
        return float(per_window_errors(pred, truth)["fde_mm"].mean())

    return fde


def _check_same_run(path: Path, cfg: RunConfig) -> None:
    """Finished stages are reused on a rerun (resume); refuse if they were trained on another model or
    other data, rather than silently mixing two runs. Stage budgets may change (train longer)."""
    if not path.exists():
        return
    before = json.loads(path.read_text())
    now = json.loads(json.dumps(cfg.to_dict()))
    for key in ("model", "data"):
        if before.get(key) != now[key]:
            raise ValueError(f"{path.parent} holds a run with another {key!r} config "
                             f"({before.get(key)} vs {now[key]}); remove it or train into another folder")


def _check_same_stage(final: Path, stage: StageConfig) -> None:
    """A finished stage is reused only if it was trained with this stage's settings."""
    history = load_state(final)["info"].get("training", {}).get("stages", [])
    if not history:
        return
    done, now = history[-1], asdict(stage)
    changed = sorted(k for k in now if k in done and done[k] != now[k])
    if changed:
        raise ValueError(f"stage {stage.name!r} in {final.parent} was trained with other settings "
                         f"({', '.join(f'{k}: {done[k]} -> {now[k]}' for k in changed)}); remove {final.name} "
                         f"to train it again, or train into another folder")


def _progress(total: int, desc: str, enabled: bool):
    if not enabled:
        return None
    try:
        from tqdm import tqdm
    except ImportError:
        return None
    return tqdm(total=total, desc=desc, leave=False, dynamic_ncols=True)


# ----------------------------------------------------------------------------------------------
# a whole run

def run(cfg: RunConfig, out_dir: Path, sources=None, progress: bool = True) -> dict[str, Path]:
    """Train every stage of ``cfg`` in order; returns the final checkpoint of each stage.

    ``sources``: data source name -> Windows (default: built by interact.datasets from cfg.data).
    """
    maybe_init_distributed()
    torch.set_num_threads(cfg.threads)
    rank, _ = world()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if sources is None:
        from interact.datasets import build_sources

        # rank 0 generates any missing data first; the others then read what it wrote
        if rank != 0:
            dist.barrier()
        sources = build_sources(cfg.data, needed={s.data for s in cfg.stages}, seed=cfg.seed)
        if rank == 0 and dist.is_initialized():
            dist.barrier()
    log_path = out_dir / "log.jsonl"

    def log(record: dict) -> None:
        with open(log_path, "a") as f:
            f.write(json.dumps(record) + "\n")

    _check_same_run(out_dir / "config.json", cfg)
    if rank == 0:
        (out_dir / "config.json").write_text(json.dumps(cfg.to_dict(), indent=2))
    finals: dict[str, Path] = {}
    for stage in cfg.stages:
        final = out_dir / f"{stage.name}.pt"
        finals[stage.name] = final
        if final.exists():  # resumable at stage granularity too, if the stage is the same one
            _check_same_stage(final, stage)
            continue
        seed_everything(cfg.seed)
        model = InteRACT(cfg.model)
        history: list[dict] = []
        if stage.init:
            init_state = load_state(finals[stage.init])
            model.load_state_dict(init_state["model"])
            history = list(init_state["info"].get("training", {}).get("stages", []))
        windows = sources[stage.data]
        t0 = time.perf_counter()
        train_stage(model, stage, windows, out_dir, cfg.seed, cfg.rotate_augment, progress, log,
                    mirror_augment=cfg.mirror_augment, stall_augment=cfg.stall_augment,
                    robot_placement=(cfg.robot_away_augment, cfg.robot_away_max_m))
        history.append({**asdict(stage), "windows": int(len(windows.human)),
                        "seconds": round(time.perf_counter() - t0, 1)})
        best = out_dir / f"{stage.name}.best.pt"
        if stage.select_on_recorded and best.exists():
            history[-1]["selected"] = load_state(best)["info"]["selection"]
        if rank == 0:
            from interact.datasets import DataOptions

            described = DataOptions.from_dict(cfg.data).describe() if cfg.data is not None else ""
            info = {"partner": stage.partner,
                    "training": {"run": cfg.name, "seed": cfg.seed, "data": described,
                                 "data_options": cfg.data, "augmentation": augmentation(cfg), "stages": history}}
            save_checkpoint(final, model, info)
        if dist.is_initialized():
            dist.barrier()
    return finals
