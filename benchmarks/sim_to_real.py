"""Which change closes how much of the gap between generated and recorded motion: an ablation.

    python benchmarks/sim_to_real.py            # ~40 min on 2 cores; writes benchmarks/results/sim_to_real.{md,json}

Each row trains the bundled conditional model's stages (pre-training -> H-H -> H-R with alignment) at
a small budget with one more change switched on than the row above, and measures the result on the
recorded motion of ``interact.real`` (the CoMaD cabinet snapshot and the held-out mocap clips),
beside zero velocity. The budget is ``make accuracy``'s since ``benchmarks/budget.py`` chose it; these rows
were measured before the robot placement and other later changes, so they compare with each other,
not with the bundled model. ``--quick`` is a smoke run of the same code (seconds, meaningless numbers).
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from interact import accuracy as A, real  # noqa: E402
from interact.checkpoint import load_checkpoint  # noqa: E402
from interact.train import run  # noqa: E402

# the generator as it was before its calibration against the recordings
UNCALIBRATED = {"marker_noise_m": [0.002, 0.004], "stall_prob": 0.0, "hand_wander_m": [0.0, 0.0],
                "gestures_hz": [0.0, 0.0], "shifts_hz": [0.0, 0.0]}
# (label, data overrides, run overrides, model overrides, fit the shrink factors)
ROWS = [
    ("generated data only, uncalibrated generator, no augmentation, no gate",
     {"generator": UNCALIBRATED, "pretrain_mocap_pairs": 0, "mocap_rehearsal": 0},
     {"mirror_augment": False, "stall_augment": 0.0}, {"gate": False}, False),
    ("+ generator calibrated (stalls, jitter, hand and body excursions)",
     {"pretrain_mocap_pairs": 0, "mocap_rehearsal": 0}, {"mirror_augment": False, "stall_augment": 0.0}, {"gate": False}, False),
    ("+ recorded mocap in pre-training and rehearsal", {}, {"mirror_augment": False, "stall_augment": 0.0}, {"gate": False}, False),
    ("+ mirror and stall augmentation", {}, {}, {"gate": False}, False),
    ("+ learned gate", {}, {}, {}, False),
    ("+ shrink factors fitted on the selection clip", {}, {}, {}, True),
]
BUDGET = {"epochs": 3, "max_windows": 6000, "pretrain_max_windows": 10000}
QUICK = {"epochs": 1, "max_windows": 256, "pretrain_max_windows": 256}


def row_config(raw: dict, data: dict, run_over: dict, model: dict, quick: bool):
    raw = copy.deepcopy(raw)
    raw["budget"].update(QUICK if quick else BUDGET)
    raw["data"].update(data)
    if quick:
        raw["data"].update(raw.get("quick", {}).get("data", {}))
        for key in ("pretrain_mocap_pairs", "mocap_rehearsal"):
            if raw["data"].get(key):
                raw["data"][key] = 256
    raw["model"].update(model)
    cfg = A.variant_config(raw, "interact")
    cfg.stages = [s for s in cfg.stages if s.name in ("pretrain", "hh", "hr_align")]
    cfg.robot_away_augment = 0.0  # its own study: python benchmarks/hr_recipe.py placement
    for key, value in run_over.items():
        setattr(cfg, key, value)
    return cfg


def write_table(report: dict, names: list[str], sets: dict, subsets: tuple[str, ...], first_column: str,
                title: str, stem: str, quick: bool, minutes: float, text: str, out: Path, command: str = "") -> None:
    """``<stem>.md`` (or ``<stem>-quick.md``) and its ``.json`` in ``out``: one row per model, the FDE and
    its ratio to zero velocity per subset and set, then the conditioning gain on the first set.
    ``command``: what made it, after ``python benchmarks/`` (default ``<stem>.py``)."""
    command = command or f"{stem}.py"
    stem = f"{stem}-quick" if quick else stem
    columns = [f"{s}, {sub}" if len(subsets) > 1 else s for sub in subsets for s in sets]
    lines = [f"# {title}", "", f"Command: `python benchmarks/{command}{' --quick' if quick else ''}` "
             f"(2-core CPU, {minutes:.0f} min). {text}", "",
             f"| {first_column} | " + " | ".join(columns) + " | conditioning gain (cabinet) |",
             "|---|" + "---:|" * (len(columns) + 1)]
    first = next(iter(sets))
    for name in names:
        cells = []
        for sub in subsets:
            for s in sets:
                r = report[s]["methods"][name][sub]
                cells.append(f"{r['fde_mm']['mean']:.1f} ({r['ratio_to_zero_velocity']:.2f}x)")
        g = report[first]["conditioning_gain_mm"].get(name)
        cells.append(f"{g['mean']:+.1f} ± {g['se']:.1f}" if g else "–")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{stem}.md").write_text("\n".join(lines) + "\n")
    (out / f"{stem}.json").write_text(json.dumps(report, indent=1) + "\n")
    print(out / f"{stem}.md")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--config", default=str(REPO / "configs" / "accuracy.toml"))
    p.add_argument("--out", default=str(REPO / "benchmarks" / "results"))
    p.add_argument("--runs", default=str(REPO / "runs" / "sim_to_real"))
    p.add_argument("--quick", action="store_true")
    args = p.parse_args()
    raw = A.load_config(Path(args.config))
    sets = real.real_sets()
    selection = real.selection_windows()
    t0 = time.perf_counter()
    models, trained = {}, {}
    for i, (label, data, run_over, model_over, shrink) in enumerate(ROWS):
        key = (json.dumps(data, sort_keys=True), json.dumps(run_over, sort_keys=True), json.dumps(model_over, sort_keys=True))
        if key not in trained:
            cfg = row_config(raw, data, run_over, model_over, args.quick)
            trained[key] = run(cfg, Path(args.runs) / f"row{i}", progress=False)["hr_align"]
        model, _ = load_checkpoint(trained[key])
        if shrink:
            real.calibrate_shrink(model, selection)
        models[label] = real.torch_forecaster(model)
    report = real.evaluate(models, sets, conditional=set(models))
    write_table(report, ["zero velocity"] + list(models), sets, ("all", "moving"), "model",
                "From generated to recorded motion: which change moved the error", "sim_to_real", args.quick,
                (time.perf_counter() - t0) / 60,
                f"Each row trains pre-training -> H-H -> H-R with alignment at {json.dumps(QUICK if args.quick else BUDGET)} "
                "(the budget `make accuracy` now has too), one change more than the row above; FDE at 1 s in mm on recorded motion "
                "(`interact/real.py`), the ratio to zero velocity in brackets, and the conditioning gain on the cabinet "
                "windows where the robot moves.", Path(args.out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
