"""The accuracy report's verdicts: paired per-window tests, so noise is never reported as a finding."""

import numpy as np
import pytest

pytest.importorskip("torch")

from interact.accuracy import HH_ROWS, HR_ROWS, observations  # noqa: E402


def _results(fde: dict) -> dict:
    """The report structure ``observations`` reads, built from per-window FDEs."""
    out = {}
    for setting, errors in fde.items():
        out[setting] = {"report": {m: {"all": {"all tasks": {"fde_mm": float(e.mean())}}} for m, e in errors.items()},
                        "windows": len(next(iter(errors.values())))}
    return out


def _fde(shift: dict, noise: float, n: int = 400, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    base = rng.gamma(2.0, 50.0, n)  # shared per-window difficulty, as on one test set
    methods = ["zero velocity", "constant velocity"] + [r[0] for r in HH_ROWS + HR_ROWS]
    out = {}
    for setting in ("H-H", "H-R"):
        out[setting] = {m: base + shift.get(m, 0.0) + rng.normal(0, noise, n) for m in dict.fromkeys(methods)}
    return out


def _verdict(lines: list[str], claim: str) -> str:
    line = next(l for l in lines if claim in l)
    return line.split(":")[0].lstrip("- ")


def test_a_small_consistent_gain_holds_under_the_paired_test():
    """2 mm better on every window, while windows differ by ~70 mm among themselves: a real effect."""
    fde = _fde({"Marginal": 2.0, "Marginal + Hist": 2.0}, noise=1.0)
    lines = observations(_results(fde), fde)
    assert _verdict(lines, "O1 (H-H)") == "holds"


def test_noise_is_reported_as_noise_and_a_loss_as_a_loss():
    fde = _fde({"InteRACT": 0.2}, noise=20.0)
    assert _verdict(observations(_results(fde), fde), "O1 (H-H)").startswith("within noise")
    fde = _fde({"InteRACT": 5.0}, noise=1.0)  # InteRACT worse than both marginals
    assert _verdict(observations(_results(fde), fde), "O1 (H-H)") == "does NOT hold"


def test_the_recorded_motion_section_shows_every_model_beside_zero_velocity():
    from interact import real
    from interact.accuracy import recorded_markdown

    def holds(human, robot, candidates):
        return np.repeat(human[:, -1:], 15, 1)[:, None].repeat(candidates.shape[1], 1)

    sets = {"CoMaD cabinet H-R": real.snapshot_windows()}
    report = real.evaluate({"InteRACT + Align": holds}, sets, conditional={"InteRACT + Align"})
    steps = real.evaluate({"pre-training": holds, "+ H-R": holds}, sets)
    text = "\n".join(recorded_markdown(report, steps))
    w = sets["CoMaD cabinet H-R"]
    zv = np.linalg.norm(w.human[:, 14] - w.human[:, -1], axis=-1).mean(-1) * 1000  # FDE of holding still
    figure = f"{zv.mean():.1f} ± {zv.std(ddof=1) / np.sqrt(len(zv)):.1f}"
    assert f"| zero velocity | {figure}" in text
    assert f"| InteRACT + Align | {figure}" in text and "+0.0 ± 0.0 (1.00x)" in text
    moves = report["CoMaD cabinet H-R"]["subsets"]["robot moves"]
    assert f"Conditioning gain on the {moves} windows" in text and "- InteRACT + Align: +0.0 ± 0.0 mm" in text
    assert f"| + H-R | {zv.mean():.1f} (1.00x)" in text
