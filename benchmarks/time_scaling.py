"""Does playing the generated episodes faster help on recorded motion? The time-scaling ablation.

    python benchmarks/time_scaling.py           # ~25 min on 2 cores; writes benchmarks/results/time_scaling.{md,json}

Generated H-R people travel about half as far in a second as recorded ones (``accuracy.md``, "generated
vs recorded motion"), so each row trains the bundled conditional model's stage (``hr_only``: H-R data
and the rehearsed mocap clips, the ``make accuracy`` budget) with the training episodes also played at
the given speeds (``[data] time_scales``, ``interact.data.windows.time_scaled``), fits the shrink
factors on the selection clip as ``make accuracy`` does, and measures it on the recorded motion of
``interact.real``: the report sets, and the selection clip itself (named as such: it chose the epoch
and the shrink factors, so it flatters every row alike).
"""

from __future__ import annotations

import argparse
import copy
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from interact import accuracy as A, real  # noqa: E402
from interact.checkpoint import load_checkpoint  # noqa: E402
from interact.train import run  # noqa: E402
from benchmarks.sim_to_real import write_table  # noqa: E402

ROWS = [("no time scaling (the bundled recipe)", []), ("+ every episode also at 1.25x", [1.25]),
        ("+ every episode also at 1.5x", [1.5])]
SELECTION = "selection clip (mocap_climb_seq_3)"
TITLE = "Time scaling: generated episodes played faster, measured on recorded motion"
TEXT = ("Each row trains InteRACT's `hr_only` stage at the `make accuracy` budget with the training episodes also "
        "played at the speeds named, fits the shrink factors on the selection clip, and is measured on recorded "
        "motion: FDE at 1 s in mm, the ratio to zero velocity in brackets; the conditioning gain on the cabinet "
        "windows where the robot moves.")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--config", default=str(REPO / "configs" / "accuracy.toml"))
    p.add_argument("--out", default=str(REPO / "benchmarks" / "results"))
    p.add_argument("--runs", default=str(REPO / "runs" / "time_scaling"))
    p.add_argument("--quick", action="store_true", help="a smoke run: tiny budget, meaningless numbers")
    args = p.parse_args()
    raw = A.load_config(Path(args.config))
    if args.quick:
        raw["budget"].update(raw["quick"]["budget"])
        raw["data"].update(raw["quick"]["data"], mocap_rehearsal=256, pretrain_mocap_pairs=256)
    selection = real.sequence_windows(real.mocap_clips("select"))
    sets = {**real.real_sets(), SELECTION: selection}
    t0 = time.perf_counter()
    models = {}
    for i, (label, speeds) in enumerate(ROWS):
        row = copy.deepcopy(raw)
        row["data"]["time_scales"] = speeds
        cfg = A.variant_config(row, "interact")
        cfg.stages = [s for s in cfg.stages if s.name == "hr_only"]
        model, _ = load_checkpoint(run(cfg, Path(args.runs) / f"row{i}", progress=False)["hr_only"])
        real.calibrate_shrink(model, selection)
        models[label] = real.torch_forecaster(model)
    report = real.evaluate(models, sets, conditional=set(models))
    write_table(report, ["zero velocity"] + list(models), sets, ("all",), "training data", TITLE, "time_scaling",
                args.quick, (time.perf_counter() - t0) / 60, TEXT, Path(args.out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
