"""Training: every stage runs through the real data path, resumes, aligns, and runs distributed."""

import json
import os
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from interact.checkpoint import load_checkpoint, load_state  # noqa: E402
from interact.datasets import build_sources  # noqa: E402
from interact.train import RunConfig, StageConfig, TrainStep, run  # noqa: E402

from tests.helpers import REPO  # noqa: E402

TINY = REPO / "configs" / "tiny.toml"


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    cfg = RunConfig.from_toml(TINY)
    cfg.data["generated_root"] = str(tmp_path_factory.mktemp("data"))
    return cfg


@pytest.fixture(scope="module")
def sources(tiny):
    return build_sources(tiny.data, {"pretrain", "hh", "hr"}, seed=tiny.seed)


@pytest.fixture(scope="module")
def trained(tiny, sources, tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    return run(tiny, out, sources=sources, progress=False), out


def test_every_stage_writes_a_checkpoint_with_its_history(trained):
    finals, out = trained
    assert list(finals) == ["pretrain", "hh", "hr"]
    model, info = load_checkpoint(finals["hr"])
    assert info["partner"] == "robot"
    stages = info["training"]["stages"]
    assert [s["name"] for s in stages] == ["pretrain", "hh", "hr"]
    assert stages[-1]["align"] is True and stages[-1]["windows"] > 0
    # the card states how the windows were augmented, as configured
    tiny = RunConfig.from_toml(TINY)
    assert info["training"]["augmentation"]["robot_moved_away_share"] == tiny.robot_away_augment
    assert info["training"]["augmentation"]["mirror_left_right"] == tiny.mirror_augment
    log = [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines()]
    assert {r["stage"] for r in log} == {"pretrain", "hh", "hr"}
    assert all("mpjpe" in r and "windows_per_s" in r for r in log)
    assert any("align_hist" in r for r in log if r["stage"] == "hr")


def test_stages_start_from_the_previous_one(trained):
    finals, _ = trained
    hh = load_state(finals["hh"])["model"]
    hr = load_state(finals["hr"])["model"]
    pre = load_state(finals["pretrain"])["model"]
    # the H-R stage trains the robot layers; the human-partner layers keep the H-H weights
    # except where the alignment loss moves them
    assert not torch.equal(hh["embed_other.robot.weight"], hr["embed_other.robot.weight"])
    assert not torch.equal(pre["embed_human.weight"], hh["embed_human.weight"])


def test_training_reduces_the_loss(tiny, sources, tmp_path):
    """On a fixed small set of moving windows the loss falls well below where it starts (zero velocity)."""
    from interact.evaluate import subsets

    moving = np.flatnonzero(subsets(sources["hr"])["moving"])
    assert len(moving) >= 32
    few = sources["hr"].subset(moving[:64])
    stage = StageConfig(name="fit", data="hr", partner="robot", epochs=100, lr=2e-3, batch_size=32,
                        milestones=[100])
    cfg = replace(tiny, stages=[stage], rotate_augment=False)
    run(cfg, tmp_path, sources={"hr": few}, progress=False)
    log = [json.loads(line) for line in (tmp_path / "log.jsonl").read_text().splitlines()]
    first = np.mean([r["mpjpe"] for r in log if r["epoch"] == 0])
    last = np.mean([r["mpjpe"] for r in log if r["epoch"] >= 95])
    assert last < 0.6 * first, (first, last)


def test_weight_decay_does_not_wipe_out_the_network(tiny, sources, tmp_path):
    """The output head starts at zero, so at first no gradient reaches the encoders; regularisation
    must then leave them alone (decoupled decay), not shrink them at the learning rate."""
    from interact.model import InteRACT
    from interact.train import train_stage

    torch.manual_seed(0)
    model = InteRACT(tiny.model)
    before = model.embed_local.weight.detach().norm().item()
    stage = StageConfig(name="wd", data="hh", partner="human", epochs=1, lr=1e-2, weight_decay=0.1,
                        batch_size=16, max_windows=16 * 25, milestones=[10])
    train_stage(model, stage, sources["hh"], tmp_path, seed=0, progress=False)
    after = model.embed_local.weight.detach().norm().item()
    assert after > 0.7 * before, (before, after)


def test_resume_continues_from_the_last_epoch(tiny, sources, tmp_path):
    stage = StageConfig(name="s", data="hh", partner="human", epochs=1, batch_size=64, max_windows=64)
    run(replace(tiny, stages=[stage]), tmp_path, sources=sources, progress=False)
    (tmp_path / "s.pt").unlink()  # the stage is not final: it resumes from s.last.pt
    stage2 = replace(stage, epochs=2)
    run(replace(tiny, stages=[stage2]), tmp_path, sources=sources, progress=False)
    epochs = [json.loads(line)["epoch"] for line in (tmp_path / "log.jsonl").read_text().splitlines()]
    assert sorted(set(epochs)) == [0, 1] and epochs.count(0) == epochs.count(1)


def test_a_rerun_with_another_model_is_refused(tiny, sources, tmp_path):
    """Reusing finished stages of a run with another architecture would mix two models."""
    stage = StageConfig(name="s", data="hh", partner="human", epochs=1, batch_size=64, max_windows=64)
    run(replace(tiny, stages=[stage]), tmp_path, sources=sources, progress=False)
    wider = replace(tiny, model=replace(tiny.model, d_model=tiny.model.d_model * 2), stages=[stage])
    with pytest.raises(ValueError, match="another 'model' config"):
        run(wider, tmp_path, sources=sources, progress=False)


def test_a_finished_stage_with_other_settings_is_refused(tiny, sources, tmp_path):
    stage = StageConfig(name="s", data="hh", partner="human", epochs=1, batch_size=64, max_windows=64)
    run(replace(tiny, stages=[stage]), tmp_path, sources=sources, progress=False)
    run(replace(tiny, stages=[stage]), tmp_path, sources=sources, progress=False)  # the same: reused
    with pytest.raises(ValueError, match=r"lr: 0.0003 -> 0.001"):
        run(replace(tiny, stages=[replace(stage, lr=1e-3)]), tmp_path, sources=sources, progress=False)


def test_alignment_loss_pulls_paired_embeddings_together(tiny, sources):
    torch.manual_seed(0)
    from interact.model import InteRACT

    model = InteRACT(tiny.model)
    stage = StageConfig(name="a", data="hr", partner="robot", align=True, lambda_p=0.0)
    step = TrainStep(model, stage)
    w = sources["hr"]
    idx = np.arange(min(64, len(w.human)))
    from interact.train import to_batch

    batch = to_batch(w, idx)
    assert batch["has_teleop"].any()
    opt = torch.optim.Adam(model.parameters(), lr=1e-2)
    with torch.no_grad():
        before = step.alignment(batch)
    for _ in range(30):
        loss, _ = step(batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        after = step.alignment(batch)
    assert float(after[0]) < 0.5 * float(before[0]) and float(after[1]) < 0.5 * float(before[1])


def test_two_process_data_parallel_agree(tmp_path, tiny):
    """torchrun with two gloo processes: both ranks end with the same weights."""
    script = tmp_path / "ddp_run.py"
    script.write_text(
        "import sys, torch, torch.distributed as dist\n"
        "from dataclasses import replace\n"
        "import interact.train as T\n"
        "cfg = T.RunConfig.from_toml(sys.argv[1])\n"
        "cfg.data['generated_root'] = sys.argv[3]\n"
        "stage = T.StageConfig(name='ddp', data='hh', partner='human', epochs=1, batch_size=16, max_windows=96)\n"
        "seen = {}\n"
        "orig = T.train_stage\n"
        "def spy(model, *a, **k):\n"
        "    m = orig(model, *a, **k)\n"
        "    seen['w'] = torch.cat([p.detach().flatten() for p in m.parameters()])\n"
        "    return m\n"
        "T.train_stage = spy\n"
        "T.run(replace(cfg, stages=[stage]), sys.argv[2], progress=False)\n"
        "w = seen['w']\n"
        "gathered = [torch.zeros_like(w) for _ in range(dist.get_world_size())]\n"
        "dist.all_gather(gathered, w)\n"
        "if dist.get_rank() == 0:\n"
        "    print('MAXDIFF', float((gathered[0] - gathered[1]).abs().max()), 'NORM', float(w.norm()))\n"
        "    torch.save(w, sys.argv[2] + '/weights.pt')\n"
        "dist.barrier()  # both ranks tear down together (a rank leaving early can abort in gloo)\n"
        "dist.destroy_process_group()\n"
    )
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(REPO)}
    out = subprocess.run(
        [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
         str(script), str(TINY), str(tmp_path / "run"), tiny.data["generated_root"]],
        capture_output=True, text=True, timeout=300, env=env, cwd=REPO,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    line = [l for l in out.stdout.splitlines() if l.startswith("MAXDIFF")][0]
    maxdiff, norm = float(line.split()[1]), float(line.split()[3])
    assert maxdiff < 1e-6 and norm > 0
    # and training moved the weights away from the initialisation
    from interact.model import InteRACT

    torch.manual_seed(tiny.seed)
    init = torch.cat([p.detach().flatten() for p in InteRACT(tiny.model).parameters()])
    final = torch.load(tmp_path / "run" / "weights.pt")
    assert float((final - init).abs().max()) > 1e-4  # a few Adam steps of about the learning rate


def _scene_batch(n=64, seed=0):
    g = torch.Generator().manual_seed(seed)
    human = torch.randn(n, 30, 9, 3, generator=g)
    other = torch.randn(n, 30, 2, 3, generator=g)
    return {"human": human, "other": other, "teleop": torch.randn(n, 30, 2, 3, generator=g),
            "has_teleop": torch.ones(n, dtype=torch.bool), "other_is_robot": torch.arange(n) % 2 == 0}


def test_mirroring_swaps_left_and_right_and_keeps_every_distance():
    from interact.train import MIRROR_JOINTS, mirror

    batch = _scene_batch()
    out = mirror(batch, torch.Generator().manual_seed(1))
    flipped = ~torch.isclose(out["human"], batch["human"]).all(dim=(1, 2, 3))
    assert 10 < int(flipped.sum()) < 54  # about half the scenes
    h, m = batch["human"][flipped], out["human"][flipped]
    # the mirror of the left shoulder is where the right one was, reflected in x
    pivot = h[:, 14:15, 0, 0]  # [n, 1]: the person's last back-top x
    assert torch.allclose(m[..., 1, 1:], h[..., 2, 1:])
    assert torch.allclose(m[..., 1, 0] + h[..., 2, 0], 2 * pivot.expand(-1, 30))
    d = lambda x: torch.cdist(x.reshape(-1, 9, 3), x.reshape(-1, 9, 3))  # noqa: E731
    assert torch.allclose(d(m)[:, list(MIRROR_JOINTS)][:, :, list(MIRROR_JOINTS)], d(h), atol=1e-5)
    robot = batch["other_is_robot"] & flipped
    partner = ~batch["other_is_robot"] & flipped
    # a robot's keypoints keep their order, a human partner's two hands swap
    assert torch.allclose(out["other"][robot][..., 0, 1], batch["other"][robot][..., 0, 1])
    assert torch.allclose(out["other"][partner][..., 0, 1], batch["other"][partner][..., 1, 1])
    assert torch.equal(out["human"][~flipped], batch["human"][~flipped])


def test_stalls_only_repeat_earlier_frames_and_hit_every_agent_alike():
    from interact.train import stall

    batch = _scene_batch()
    out = stall(batch, torch.Generator().manual_seed(2), share=0.5)
    h, o = out["human"], out["other"]
    same_h = (h[:, 1:] == h[:, :-1]).all(dim=(2, 3))
    same_o = (o[:, 1:] == o[:, :-1]).all(dim=(2, 3))
    assert torch.equal(same_h, same_o) and 0 < int(same_h.any(1).sum()) < 64
    assert torch.equal(h[:, 0], batch["human"][:, 0])
    # every frame shown is one of the window's recorded frames, never a later one
    for i in range(4):
        for t in range(30):
            match = [s for s in range(30) if torch.equal(h[i, t], batch["human"][i, s])]
            assert match and match[0] <= t
    assert torch.equal(stall(batch, torch.Generator().manual_seed(2), share=0.0)["human"], batch["human"])


def test_moving_the_robot_away_keeps_the_person_and_only_moves_chosen_robots_horizontally_away():
    from interact.train import robot_away

    batch = _scene_batch()
    out = robot_away(batch, torch.Generator().manual_seed(3), share=0.5, max_m=1.0)
    assert torch.equal(out["human"], batch["human"]) and torch.equal(out["teleop"], batch["teleop"])
    shift = out["other"] - batch["other"]  # [N, 30, 2, 3]
    assert torch.allclose(shift, shift[:, :1, :1].expand_as(shift), atol=1e-5)  # one offset for the whole window
    offset = shift[:, 0, 0]  # [N, 3]
    moved = offset.norm(dim=-1) > 0
    assert not moved[~batch["other_is_robot"]].any()  # a human partner never moves
    assert 5 < int(moved.sum()) < 32 and (offset.norm(dim=-1) <= 1.0 + 1e-6).all() and (offset[:, 2].abs() < 1e-6).all()
    away = batch["other"][:, 14].mean(dim=1) - batch["human"][:, 14, 0]
    away[:, 2] = 0
    before = away.norm(dim=-1)
    after = (away + offset).norm(dim=-1)
    assert torch.allclose(after[moved], before[moved] + offset[moved].norm(dim=-1), atol=1e-5)  # straight away
    assert torch.equal(robot_away(batch, torch.Generator().manual_seed(3), 0.0, 1.0)["other"], batch["other"])


def test_the_robot_placement_leaves_a_model_that_ignores_the_robot_training_as_without_it(tiny, sources, tmp_path):
    """Its draws have their own stream: switching it on changes what a conditional model sees, and
    nothing else (the Marginal model, which never sees the robot, ends with the same weights)."""
    stage = StageConfig(name="hr", data="hr", partner="robot", epochs=1, lr=3e-3, batch_size=32, max_windows=128)
    weights = {}
    for variant in ("marginal", "interact"):
        for share in (0.0, 0.5):
            cfg = replace(tiny, model=replace(tiny.model, variant=variant), stages=[stage], robot_away_augment=share)
            final = run(cfg, tmp_path / f"{variant}-{share}", sources=sources, progress=False)["hr"]
            weights[variant, share] = load_state(final)["model"]
    same = lambda a, b: all(torch.equal(a[k], b[k]) for k in a)  # noqa: E731
    assert same(weights["marginal", 0.0], weights["marginal", 0.5])
    assert not same(weights["interact", 0.0], weights["interact", 0.5])


def test_a_stage_selected_on_recorded_motion_keeps_its_best_epoch(tiny, sources, tmp_path):
    pytest.importorskip("holosoma_retargeting")
    stage = StageConfig(name="sel", data="hr", partner="robot", epochs=3, lr=3e-3, batch_size=64, max_windows=256,
                        select_on_recorded=True)
    finals = run(replace(tiny, stages=[stage]), tmp_path, sources=sources, progress=False)
    scores = {r["epoch"]: r["selection_fde_mm"] for r in map(json.loads, (tmp_path / "log.jsonl").read_text().splitlines())
              if "selection_fde_mm" in r}
    assert sorted(scores) == [0, 1, 2]
    model, info = load_checkpoint(finals["sel"])
    chosen = info["training"]["stages"][-1]["selected"]
    assert chosen["epoch"] == min(scores, key=scores.get)
    from interact.train import _recorded_selection

    # the stage's final weights are the chosen epoch's: they score what was logged for it
    assert _recorded_selection("robot")(model) == pytest.approx(scores[chosen["epoch"]], abs=0.01)
