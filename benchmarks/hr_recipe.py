"""The bundled conditional model's recipe, varied one way at a time and measured on recorded motion.

    python benchmarks/hr_recipe.py time_scaling   # ~15 min on 2 cores; writes benchmarks/results/time_scaling.{md,json}
    python benchmarks/hr_recipe.py seeds          # ~15 min; writes benchmarks/results/seeds.{md,json}
    python benchmarks/hr_recipe.py size           # ~15 min; writes benchmarks/results/size.{md,json}
    python benchmarks/hr_recipe.py placement      # ~12 min; writes benchmarks/results/placement.{md,json}
    python benchmarks/hr_recipe.py placement_speed  # ~10 min; writes benchmarks/results/placement_speed.{md,json}
    python benchmarks/hr_recipe.py placement_share  # ~15 min; writes benchmarks/results/placement_share.{md,json}
    python benchmarks/hr_recipe.py stalls         # ~10 min; writes benchmarks/results/stalls.{md,json}

Each row trains InteRACT's ``hr_only`` stage (H-R data and the rehearsed mocap clips, at ``LONGER``,
the budget ``make accuracy`` had when these studies were made; the stage the bundled model came from), fits the shrink factors on the selection
set as ``make accuracy`` does, and measures it on the recorded motion of ``interact.real``: the report
sets, and the selection set itself (named as such: it chose the epoch and the shrink factors, so it
flatters every row alike).

- ``time_scaling``: the training episodes also played faster (``[data] time_scales``,
  ``interact.data.windows.time_scaled``), since generated H-R people travel about half as far in a
  second as recorded ones (``accuracy.md``, "generated vs recorded motion");
- ``placement``: the robot of half the H-R training windows moved farther from the person, since the
  recorded cabinet scene has it about twice as far as the generated ones (``benchmarks/cabinet_probe.py``);
- ``size``: the bundled width and depth (d_model 64, 2 layers) against the paper's (128, 3), chosen
  by recorded error rather than by generated test error;
- ``seeds``: the same recipe with other training seeds (initial weights, batches, augmentation,
  rehearsal draw; the generated episodes stay the same): how much of a figure is the recipe and how
  much the draw.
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

SELECTION = real.selection_name()
# the budget these studies were measured at: make accuracy's until benchmarks/budget.py chose a shorter one
LONGER = {"epochs": 6, "max_windows": 10000, "pretrain_max_windows": 16000}
LONGER_TEXT = ("at the budget `make accuracy` had when these studies were made (6 epochs of at most 10000 windows; "
               "`benchmarks/budget.py` chose a shorter one since)")
TEXT = ("Each row trains InteRACT's `hr_only` stage " + LONGER_TEXT + " ({what}), fits the shrink factors on "
        "the selection set, and is measured on recorded motion: FDE at 1 s in mm, the ratio to zero velocity in "
        "brackets; the conditioning gain on the cabinet windows where the robot moves.")
# half the H-R training windows with the robot up to 1 m farther from the person
PLACEMENT = {"robot_away_augment": 0.5, "robot_away_max_m": 1.0}
# the paper's width and depth (configs/accuracy.toml trains a narrower model to fit the CPU budget)
PAPER_SIZE = {"d_model": 128, "d_inner": 1024, "n_layers": 3, "n_heads": 8, "d_k": 64, "d_v": 64}
# name -> (title, what varies, first column,
#          rows of (label, [data] overrides, seed[, [model] overrides[, run overrides]]))
STUDIES = {
    "time_scaling": ("Time scaling: generated episodes played faster, measured on recorded motion",
                     "with the training episodes also played at the speeds named", "training data",
                     [("no time scaling (the recipe before placement)", {}, 0),
                      ("+ every episode also at 1.25x", {"time_scales": [1.25]}, 0),
                      ("+ every episode also at 1.5x", {"time_scales": [1.5]}, 0)]),
    "seeds": ("The recipe before placement with other seeds, measured on recorded motion",
              "the recipe before placement augmentation joined it; seed 0 was the bundled model's", "training seed",
              [(f"seed {seed}", {}, seed) for seed in (0, 1, 2)]),
    "placement": ("The robot placed farther in training, measured on recorded motion",
                  "with half the H-R windows' robot moved up to the distance named farther from the person "
                  "(`robot_away_augment`, `robot_away_max_m`), since the recorded cabinet scene has it about "
                  "twice as far as the generated ones", "training data",
                  [("no placement augmentation (the recipe before it)", {}, 0),
                   ("+ robot up to 1 m farther", {}, 0, {}, PLACEMENT),
                   ("+ robot up to 1 m farther, seed 1", {}, 1, {}, PLACEMENT),
                   ("+ robot up to 1 m farther, seed 2", {}, 2, {}, PLACEMENT),
                   ("+ robot up to 2 m farther", {}, 0, {}, {**PLACEMENT, "robot_away_max_m": 2.0}),
                   ("+ every H-R window's robot up to 1 m farther", {}, 0, {}, {**PLACEMENT, "robot_away_augment": 1.0})]),
    "placement_speed": ("The robot placed farther and the episodes also played faster, measured on recorded motion",
                        "with half the H-R windows' robot moved up to 1 m farther from the person, and in the last three "
                        "rows every training episode also played at 1.25x (`[data] time_scales`)", "training data",
                        [*[(f"robot up to 1 m farther, seed {seed}", {}, seed, {}, PLACEMENT) for seed in (0, 1, 2)],
                         *[(f"+ every episode also at 1.25x, seed {seed}", {"time_scales": [1.25]}, seed, {}, PLACEMENT)
                           for seed in (0, 1, 2)]]),
    "placement_share": ("How many windows get the robot placed farther, measured on recorded motion",
                        "with the share of H-R windows named having their robot moved up to 1 m farther from the person; "
                        "the bundled recipe moves half of them (`python benchmarks/hr_recipe.py placement`)", "training data",
                        [(f"{share:.0%} of the windows, seed {seed}", {}, seed, {}, {**PLACEMENT, "robot_away_augment": share})
                         for share in (0.25, 0.75) for seed in (0, 1, 2)]),
    "stalls": ("More stalled windows in training, measured on recorded motion",
               "with the robot placed farther as bundled, and the share of training windows whose frames repeat at "
               "random (`stall_augment`) as named: CoMaD's recorder repeats 42% of the cabinet snapshot's samples, "
               "the generated episodes 20%, the mocap clips none (`accuracy.md`, \"generated vs recorded motion\")",
               "training data",
               [(f"{share:.0%} of the windows stalled{' (bundled)' if share == 0.3 else ''}, seed {seed}", {}, seed, {},
                 {**PLACEMENT, **({} if share == 0.3 else {"stall_augment": share})})
                for share in (0.3, 0.6) for seed in (0, 1, 2)]),
    "size": ("The model's size, measured on recorded motion",
             "at the bundled size and at the paper's", "model",
             [("d_model 64, 2 layers (the bundled size)", {}, 0),
              ("d_model 128, 3 layers (the paper's size)", {}, 0, PAPER_SIZE)]),
}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("study", choices=sorted(STUDIES))
    p.add_argument("--config", default=str(REPO / "configs" / "accuracy.toml"))
    p.add_argument("--out", default=str(REPO / "benchmarks" / "results"))
    p.add_argument("--runs", default=str(REPO / "runs" / "hr_recipe"))
    p.add_argument("--quick", action="store_true", help="a smoke run: tiny budget, meaningless numbers")
    args = p.parse_args()
    raw = A.load_config(Path(args.config))
    raw["budget"].update(LONGER)
    if args.quick:
        raw["budget"].update(raw["quick"]["budget"])
        raw["data"].update(raw["quick"]["data"], mocap_rehearsal=256, pretrain_mocap_pairs=256)
    selection = real.selection_windows()
    sets = {**real.real_sets(), SELECTION: selection}
    t0 = time.perf_counter()
    models = {}
    title, what, first_column, rows = STUDIES[args.study]
    for label, data, seed, *more in rows:
        model_over, run_over = (more + [{}, {}])[:2]
        row = copy.deepcopy(raw)
        row["data"].update(data)
        row["model"].update(model_over)
        row["seed"] = seed
        cfg = A.variant_config(row, "interact")
        cfg.robot_away_augment = 0.0  # every row starts from the recipe before placement joined it
        for key, value in run_over.items():
            setattr(cfg, key, value)
        cfg.stages = [s for s in cfg.stages if s.name == "hr_only"]
        changes = {**data, **model_over, **run_over}
        folder = Path(args.runs) / ("-".join(f"{k}{v}" for k, v in sorted(changes.items())) or "recipe") / f"seed{seed}"
        model, _ = load_checkpoint(run(cfg, folder, progress=False)["hr_only"])
        real.calibrate_shrink(model, selection)
        models[label] = real.torch_forecaster(model)
    report = real.evaluate(models, sets, conditional=set(models))
    write_table(report, ["zero velocity"] + list(models), sets, ("all",), first_column, title, args.study,
                args.quick, (time.perf_counter() - t0) / 60, TEXT.format(what=what), Path(args.out),
                command=f"hr_recipe.py {args.study}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
