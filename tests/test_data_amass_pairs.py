"""Single-person sequences (AMASS-style mapping, resampling) and synthetic two-person pairs."""

from __future__ import annotations

import numpy as np
import pytest

from interact.data import amass
from interact.data.amass import SMPLH_INDICES, Sequence, from_smplh, resample, y_up_to_z_up
from interact.data.pairs import MIN_DISTANCE_M, pair_sequences, pair_windows


def test_smplh_indices_are_the_published_ones():
    assert SMPLH_INDICES == (12, 16, 17, 18, 19, 20, 21, 28, 43)
    assert len(amass.SMPLH_JOINTS) == 52
    assert amass.SMPLH_JOINTS[22] == "left_index1" and amass.SMPLH_JOINTS[37] == "right_index1"


def test_from_smplh_picks_and_converts():
    positions = np.random.default_rng(0).standard_normal((10, 52, 3)).astype(np.float32)
    seq = from_smplh(positions, 60.0, "clip")
    assert seq.joints.shape == (10, 9, 3)
    assert np.array_equal(seq.joints[:, 7], positions[:, 28])
    yup = from_smplh(positions, 60.0, up="y")
    assert np.array_equal(yup.joints[:, 0, 2], positions[:, 12, 1])  # y-up height -> z
    up = y_up_to_z_up(np.array([0.0, 1.0, 0.0]))
    assert np.allclose(up, [0, 0, 1])
    assert np.isclose(np.linalg.det(y_up_to_z_up(np.eye(3)).T), 1.0)


def test_resample_integer_and_fractional_rates():
    t120 = np.arange(240) / 120.0
    joints = np.zeros((240, 9, 3), np.float32)
    joints[..., 0] = t120[:, None]
    joints[..., 2] = 1.0
    down = resample(joints, 120.0)
    assert down.shape == (30, 9, 3) and np.allclose(down[:, 0, 0], np.arange(30) / 15.0)
    assert np.allclose(resample(joints, 120.0, phase=3)[:, 0, 0], (3 + 8 * np.arange(30)) / 120.0)
    t50 = np.arange(100) / 50.0  # 50 Hz: not a multiple of 15
    j50 = np.zeros((100, 9, 3), np.float32)
    j50[..., 0] = t50[:, None]
    j50[..., 2] = 1.0
    out = resample(j50, 50.0)
    assert len(out) == 30 and np.allclose(out[:, 0, 0], np.arange(30) / 15.0, atol=1e-6)
    j50[40, 3] = 0.0  # a missing joint stays missing where interpolation leans on it
    out = resample(j50, 50.0)
    hit = np.flatnonzero(np.all(out[:, 3] == 0, axis=-1))
    assert len(hit) >= 1 and all(abs(k / 15.0 * 50.0 - 40) < 1 for k in hit)


def test_npz_loader(tmp_path):
    positions = np.random.default_rng(1).standard_normal((12, 52, 3)).astype(np.float32)
    np.savez(tmp_path / "clip.npz", joints=positions, mocap_framerate=np.array(120.0))
    seq = amass.load_npz(tmp_path / "clip.npz")
    assert seq.rate_hz == 120.0 and seq.name == "clip"
    assert np.array_equal(seq.joints, positions[:, list(SMPLH_INDICES)])


def _walker(n=240, rate=120.0, seed=0, start=(0.0, 0.0)) -> Sequence:
    rng = np.random.default_rng(seed)
    base = np.array([[0, 0, 1.45], [0, 0.17, 1.4], [0, -0.17, 1.4], [0.05, 0.25, 1.15], [0.05, -0.25, 1.15],
                     [0.2, 0.25, 1.0], [0.2, -0.25, 1.0], [0.26, 0.25, 0.98], [0.26, -0.25, 0.98]])  # fmt: skip
    drift = np.cumsum(rng.normal(0, 0.002, (n, 1, 3)), axis=0)
    joints = base[None] + drift + np.array([*start, 0.0])
    return Sequence(joints, rate, f"walker{seed}")


def test_pairs_respect_distance_and_offsets():
    singles = [_walker(seed=k) for k in range(4)]
    windows, placement = pair_sequences(singles, 300, seed=3)
    assert len(windows) == 300
    assert windows.human.shape == (300, 30, 9, 3) and windows.other.shape == (300, 30, 2, 3)
    assert not windows.has_teleop.any() and not windows.other_is_robot.any()
    assert np.all(placement.min_distance >= MIN_DISTANCE_M)
    assert placement.offset.min() >= -1.0 and placement.offset.max() <= 3.0
    assert np.abs(placement.rotation).max() <= np.pi / 2
    assert placement.offset.std(axis=0).min() > 0.5  # offsets really spread over [-1, 3]
    # the recorded offset is where the second person's back top is at "now", relative to the first
    own = np.array([s.joints for s in singles])
    assert not np.allclose(windows.other, own[0][:30, 7:9])
    # the two people come from different sources
    assert np.all(placement.source[:, 0] // 8 != placement.source[:, 1] // 8)
    # every joint of one person is at least 0.5 m from every joint of the other, in every frame
    # (checked here on the hands the model sees)
    gap = np.linalg.norm(windows.human[:, :, :, None] - windows.other[:, :, None, :], axis=-1).min()
    assert gap >= MIN_DISTANCE_M
    assert windows.episode_names == tuple(f"pairs/walker{k}" for k in range(4))


def test_pairs_are_seeded():
    singles = [_walker(seed=k).joints for k in range(3)]
    a = pair_windows(singles, 50, rate_hz=120.0, seed=1)
    b = pair_windows(singles, 50, rate_hz=120.0, seed=1)
    c = pair_windows(singles, 50, rate_hz=120.0, seed=2)
    assert np.array_equal(a.other, b.other) and not np.array_equal(a.other, c.other)


def test_pairs_skip_missing_frames():
    single = _walker(n=800)
    single.joints[100:200, 4] = 0.0  # a dropout: 15 Hz frames 12..25
    other = _walker(n=800, seed=1)
    w = pair_windows([single, other], 200, seed=0)
    assert not np.any(np.all(w.human == 0, axis=-1))
    from_single = w.start[w.episode == 0]
    assert len(from_single) and from_single.min() > 24  # windows of the first single start after the gap
    # a single with no complete window at all still pairs (with itself only if nothing else has windows)
    hopeless = _walker(n=400)
    hopeless.joints[100:300, 4] = 0.0
    w = pair_windows([hopeless, other], 50, seed=0)
    assert set(w.episode.tolist()) == {1}


def test_holosoma_clips_as_amass_stand_in():
    pytest.importorskip("holosoma_retargeting")
    clips = amass.load_holosoma_clips(include_omomo=False)
    assert len(clips) == 5 and all(c.rate_hz == 120.0 for c in clips)
    for clip in clips:
        arm = np.linalg.norm(clip.joints[:, 1] - clip.joints[:, 3], axis=-1).mean()
        assert 0.2 < arm < 0.4  # shoulder-elbow in metres
        assert clip.joints[:, 0, 2].mean() > clip.joints[:, 7:9, 2].mean() - 0.3
    windows = pair_windows(clips, 100, seed=0)
    assert len(windows) == 100
