"""CMU-Mocap scenes in MRT's preprocessed layout: joint picking, units, y-up, pairs and role swap."""

from __future__ import annotations

import numpy as np
import pytest

from interact.data import cmu
from interact.data.amass import y_up_to_z_up


def _people(n_people=3, frames=120, seed=0) -> np.ndarray:
    """Plausible contract-order people [P, T, 9, 3] (z-up metres), moving a little."""
    rng = np.random.default_rng(seed)
    base = np.array([[0, 0, 1.45], [0, 0.17, 1.4], [0, -0.17, 1.4], [0.05, 0.25, 1.15], [0.05, -0.25, 1.15],
                     [0.25, 0.25, 1.0], [0.25, -0.25, 1.0], [0.33, 0.25, 0.98], [0.33, -0.25, 0.98]])  # fmt: skip
    people = []
    for p in range(n_people):
        drift = np.cumsum(rng.normal(0, 0.003, (frames, 1, 3)), axis=0)
        people.append(base[None] + drift + np.array([1.5 * p, 0.3 * p, 0.0]))
    return np.array(people)


def _to_source(people: np.ndarray, names, slots: dict, scale: float) -> np.ndarray:
    """Contract people -> a y-up array of ``names`` points in source units (other points random)."""
    rng = np.random.default_rng(1)
    out = rng.normal(0, 0.5, people.shape[:2] + (len(names), 3))
    for k, name in slots.items():
        out[:, :, names.index(name)] = people[:, :, k]
    yup = y_up_to_z_up(y_up_to_z_up(y_up_to_z_up(out)))  # three quarter turns: z-up -> y-up
    return yup / scale


def test_mrt15_layout_units_and_frame(tmp_path):
    people = _people()
    slots = {0: "lowerneck", 1: "lclavicle", 2: "rclavicle", 3: "lhumerus", 4: "rhumerus", 5: "lwrist", 6: "rwrist"}
    source = _to_source(people, cmu.MRT15_JOINTS, slots, cmu.UNITS["mrt"])
    stack = np.stack([source, source + 0.01]).reshape(2, 3, 120, 45)  # [N, P, T, 45] as MRT saves it
    np.save(tmp_path / "train_3_120_mocap.npy", stack.astype(np.float32))
    scenes = cmu.load_mrt_npy(tmp_path / "train_3_120_mocap.npy")
    assert len(scenes) == 2 and scenes[0].people.shape == (3, 120, 9, 3)
    got = scenes[0].people
    assert np.allclose(got[:, :, :7], people[:, :, :7], atol=1e-5)
    assert np.all(got[:, :, 0, 2] > 1.3)  # z-up
    forearm = np.linalg.norm(got[:, :, 7] - got[:, :, 5], axis=-1)
    assert np.allclose(forearm, cmu.HAND_EXTENSION_M, atol=1e-5)  # hands extrapolated along the forearm
    assert cmu.MRT15_JOINTS[7] == "lowerneck" and cmu.MRT15_JOINTS[-1] == "rwrist"


def test_cmu31_mappings():
    people = _people(n_people=2, frames=60)
    slots = {0: "lowerneck", 1: "lclavicle", 2: "rclavicle", 3: "lhumerus", 4: "rhumerus", 5: "lradius",
             6: "rradius", 7: "lhand", 8: "rhand"}  # fmt: skip
    source = _to_source(people, cmu.CMU31_JOINTS, slots, cmu.UNITS["asf"])
    scene = cmu.scene_from_array(source, rate_hz=120.0, joint_set="cmu31", units="asf")
    assert np.allclose(scene.people, people, atol=1e-5)
    published = cmu.scene_from_array(source, rate_hz=120.0, joint_set="cmu31", units="asf", mapping="published")
    assert np.allclose(published.people[:, :, 3], people[:, :, 5], atol=1e-5)  # radius end in the elbow slot
    with pytest.raises(ValueError):
        cmu.scene_from_array(source[:, :, :10], joint_set="cmu31")


def test_windows_role_swap_and_episode_grouping():
    people = _people(n_people=3, frames=120)
    scene = cmu.Scene(people, rate_hz=30.0, name="s0")
    w = cmu.scene_windows(scene)
    per_stream = 60 - 30 + 1  # 120 frames at 30 Hz -> 60 at 15 Hz, two phases
    assert len(w) == 6 * 2 * per_stream  # 6 ordered pairs of 3 people
    solo = cmu.scene_windows(scene, role_swap=False)
    assert len(solo) == 2 * per_stream
    assert np.allclose(solo.other[0], people[1, 0:60:2, 7:9])
    both = cmu.make_cmu_windows([scene, cmu.Scene(_people(seed=2), 30.0, "s1")])
    assert len(both.episode_names) == 2 and set(np.unique(both.episode)) == {0, 1}
    assert both.task_names == ("cmu_mocap",)
    # the swapped windows forecast the other people
    forecast = {tuple(np.round(w.human[k, 0, 0], 4)) for k in range(len(w))}
    assert len(forecast) > per_stream
