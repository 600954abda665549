"""Recorded motion as the yardstick: the real sets, the paired comparison, and the shrink fit."""

import dataclasses

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from interact import contract as C  # noqa: E402
from interact import real  # noqa: E402
from interact.export import export  # noqa: E402
from interact.metrics import per_window_errors  # noqa: E402
from interact.model import InteRACT, ModelConfig  # noqa: E402

T = C.HISTORY_FRAMES


@pytest.fixture(scope="module")
def snapshot():
    return real.snapshot_windows()


def test_the_snapshot_gives_every_window_of_every_phase(snapshot):
    assert len(snapshot) == 128 and sorted(set(snapshot.phase.tolist())) == list(range(8))
    assert snapshot.other_is_robot.all()


@pytest.mark.parametrize("tail", [0.0, 0.25])
def test_the_mocap_roles_share_no_frame_and_together_hold_every_frame_of_every_clip(tail, monkeypatch):
    pytest.importorskip("holosoma_retargeting")
    monkeypatch.setattr(real, "SELECT_TAIL", tail)
    clips = {c.name: c.joints for c in real.amass.load_holosoma_clips()}
    roles = {role: real.mocap_clips(role) for role in real.MOCAP_ROLES}
    assert {c.name for c in roles["report"]} == {n for n in clips if n.startswith(real.MOCAP_ROLES["report"])}
    # every frame of a clip outside the report set is in training or in selection, never in both
    climbing_train = real.MOCAP_ROLES["train"][:3]
    for name, joints in clips.items():
        if name.startswith(real.MOCAP_ROLES["report"]):
            assert not any(c.name.startswith(name) for c in roles["train"] + roles["select"])
            continue
        parts = [c.joints for c in roles["train"] + roles["select"] if c.name.startswith(name)]
        assert np.array_equal(np.concatenate(parts), joints), name
        assert len(parts) == (2 if tail and name.startswith(climbing_train) else 1), name
    # the selection windows follow the setting: one clip, or one window source per climbing session
    assert len(set(real.selection_windows().episode.tolist())) == len(roles["select"]) == (4 if tail else 1)


def test_zero_velocity_is_paired_against_itself_and_the_table_matches_a_direct_computation(snapshot):
    rep = real.evaluate({}, {"cabinet": snapshot})["cabinet"]
    zv = rep["methods"]["zero velocity"]["all"]
    history, future = snapshot.human[:, :T], snapshot.human[:, T:]
    direct = per_window_errors(np.repeat(history[:, -1:], 15, 1), future)["fde_mm"]
    assert zv["fde_mm"]["mean"] == pytest.approx(direct.mean())
    assert zv["vs_zero_velocity_mm"]["mean"] == 0.0
    moving, still = rep["subsets"]["moving"], rep["subsets"]["still"]
    assert moving + still == 128 and moving > 100  # the recorded person moves in almost every window


def test_a_conditional_forecaster_that_follows_the_robot_shows_a_gain_and_one_that_ignores_it_none(snapshot):
    def ignores(human, robot, candidates):
        return np.repeat(human[:, -1:], 15, 1)[:, None].repeat(candidates.shape[1], 1)

    def follows(human, robot, candidates):
        # moves every joint by where the robot goes, a caricature of reacting to it
        step = candidates[:, :, :1] - robot[:, -1:, :1]  # [N, K, 1, 3]
        out = np.repeat(human[:, -1:], 15, 1)[:, None].repeat(candidates.shape[1], 1)
        return out + step[:, :, None] * np.linspace(0, 1, 15)[None, None, :, None, None]

    rep = real.evaluate({"ignores": ignores, "follows": follows}, {"cabinet": snapshot},
                        conditional={"ignores", "follows"})["cabinet"]
    assert rep["conditioning_gain_mm"]["ignores"]["mean"] == 0.0
    assert rep["conditioning_gain_mm"]["follows"]["mean"] != 0.0
    assert rep["subsets"]["robot moves"] > 0


def test_the_fitted_shrink_is_never_worse_than_holding_the_last_pose_and_finds_a_known_factor():
    rng = np.random.default_rng(0)
    truth = rng.normal(0, 0.1, (200, 15, 9, 3))
    factors = real.fit_shrink(2.0 * truth, truth)  # the motion is twice the truth: 0.5 fits
    assert np.allclose(factors, 0.5)
    noise = rng.normal(0, 0.1, truth.shape)  # motion unrelated to the truth: 0 (hold) is best
    factors = real.fit_shrink(noise, truth)
    fitted = np.linalg.norm(factors[None, :, None, None] * noise - truth, axis=-1).mean()
    held = np.linalg.norm(truth, axis=-1).mean()
    assert fitted <= held and factors.max() <= 0.1


def test_calibrated_factors_travel_in_the_checkpoint_and_the_exported_graph(snapshot, tmp_path):
    torch.manual_seed(0)
    model = InteRACT(ModelConfig(d_model=32, d_inner=64, n_layers=1, n_heads=2, d_k=16, d_v=16))
    torch.nn.init.normal_(model.head_out.weight, std=0.05)  # a model that predicts some motion
    factors = real.calibrate_shrink(model, snapshot.subset(np.arange(40)))
    assert np.allclose(model.shrink.numpy(), factors) and factors.shape == (15,)
    from interact.checkpoint import load_checkpoint, save_checkpoint

    save_checkpoint(tmp_path / "m.pt", model, {"partner": "robot"})
    again, _ = load_checkpoint(tmp_path / "m.pt")
    assert torch.equal(again.shrink, model.shrink)
    folder = export(tmp_path / "m.pt", tmp_path / "store", "m", 1)
    window = snapshot.subset(np.arange(8))
    from_graph = real.forecasts(real.onnx_forecaster(folder / "model.onnx"), window)
    from_torch = real.forecasts(real.torch_forecaster(again), window)
    assert np.abs(from_graph - from_torch).max() < 1e-4


def test_the_still_robot_of_single_person_clips_stands_in_front_and_does_not_move(snapshot):
    robot = real.static_robot(snapshot.human)
    assert np.ptp(robot, axis=1).max() == 0.0  # the same keypoints in every frame
    gap = np.linalg.norm(robot[:, 0, 0, :2] - snapshot.human[:, T - 1, 0, :2], axis=-1)
    assert np.allclose(gap, 1.2, atol=1e-5)
    assert np.allclose(robot[:, 0, 0] - robot[:, 0, 1], [0, 0, 0.14], atol=1e-6)


def test_the_bundled_stage_is_the_one_that_scores_lowest_on_the_selection_clip_as_shipped(tmp_path):
    """make accuracy ships, of a run's stages, the one whose calibrated model (shrink fitted on the
    selection clip) has the lowest FDE there, and the shipped checkpoint scores what its info says."""
    from interact import accuracy
    from interact.checkpoint import load_checkpoint, save_checkpoint

    stages = {}
    for i, name in enumerate(("a", "b", "c")):
        torch.manual_seed(i)
        model = InteRACT(ModelConfig(d_model=16, d_inner=32, n_layers=1, n_heads=2, d_k=8, d_v=8))
        torch.nn.init.normal_(model.head_out.weight, std=0.05 * (i + 1))  # three models that move differently
        stages[name] = tmp_path / "run" / f"{name}.pt"
        save_checkpoint(stages[name], model, {"partner": "robot"})
    scores = accuracy.selection_scores(stages, ("a", "b", "c"))
    assert len(set(scores.values())) == 3
    shipped = accuracy.bundled({"interact": stages}, "interact", ("a", "b", "c"))
    model, info = load_checkpoint(shipped)
    assert info["calibration"]["stage"] == min(scores, key=scores.get)
    assert info["calibration"]["selection_fde_mm_by_stage"] == scores
    selection = real.selection_windows()
    pred = real.forecasts(real.torch_forecaster(model), selection)
    fde = per_window_errors(pred, np.asarray(selection.human[:, T:]))["fde_mm"].mean()
    assert fde == pytest.approx(min(scores.values()), abs=0.01)


def test_a_moved_robot_keeps_its_place_now_and_takes_a_donor_robots_motion_and_the_person_is_untouched(snapshot):
    still = dataclasses.replace(snapshot, other=real.static_robot(np.asarray(snapshot.human)))
    moved = real.robot_moving(still, snapshot, np.random.default_rng(0))
    assert np.array_equal(moved.human, still.human)
    now = moved.other[:, T - 1].mean(axis=1)
    assert np.allclose(now, still.other[:, T - 1].mean(axis=1), atol=1e-5)  # where it stands now is kept
    travel = np.linalg.norm(moved.other[:, -1] - moved.other[:, 0], axis=-1).max(axis=-1)
    assert (travel > real.ROBOT_MOVES_M).all()  # every donor is a window whose robot moves
    # farther: the whole window moves away from the person, horizontally, by the distance asked
    farther = real.robot_moved(snapshot, 0.5)
    before = np.linalg.norm((snapshot.other - snapshot.human[:, :, :1])[..., :2], axis=-1).mean()
    after = np.linalg.norm((farther.other - snapshot.human[:, :, :1])[..., :2], axis=-1).mean()
    assert after == pytest.approx(before + 0.5, abs=0.05)
    assert np.allclose(farther.other[..., 2], snapshot.other[..., 2])


def test_rehearsed_mocap_windows_get_a_moving_robot_in_the_share_asked(snapshot):
    pytest.importorskip("holosoma_retargeting")
    from interact import datasets

    still = datasets._rehearsal("hr", 400, seed=0)
    half = datasets._rehearsal("hr", 400, seed=0, donors=snapshot, moving=0.5)
    assert np.array_equal(still.human, half.human)  # the same recorded windows, only the robot differs
    travel = np.linalg.norm(half.other[:, -1] - half.other[:, 0], axis=-1).max(axis=-1)
    assert np.abs(np.linalg.norm(still.other[:, -1] - still.other[:, 0], axis=-1)).max() == 0.0
    assert 0.4 < (travel > real.ROBOT_MOVES_M).mean() < 0.6
