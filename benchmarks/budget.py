"""The training budget, measured on recorded motion: the bundled recipe's stages at two budgets.

    python benchmarks/budget.py                      # ~40 min on 2 cores; writes benchmarks/results/budget.{md,json}
    python benchmarks/budget.py --train-only --budgets longer --seeds 1   # one run (several side by side)
    python benchmarks/budget.py --select-tail 0.25   # the same with a selection set of every climbing
                                                     # session (interact.real.SELECT_TAIL); budget-select-tail.md
    python benchmarks/budget.py --budgets bundled --data rehearsal_robot_moving=0.5 --name rehearsal-robot
                                                     # the recipe with a [data] change; rehearsal-robot.md

Every run trains the conditional model's stages as ``make accuracy`` does (pre-training -> H-H ->
H-R with and without alignment, and H-R from scratch), with the bundled recipe (placement included),
at the budget named:

- ``bundled``: ``configs/accuracy.toml``'s (3 epochs of at most 6000 windows, 10000 in pre-training);
- ``longer``: the budget bundled before it, 6 epochs of at most 10000 windows (16000 in pre-training).

Each run then picks its model as ``make accuracy`` picks the bundled one (``accuracy.bundled``): of
the H-R stages, the one that scores lowest on the selection set as shipped, its shrink factors fitted
on that set. The table has every H-R stage of every run, so the choice can be checked against the
report sets.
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
from benchmarks.hr_recipe import LONGER  # noqa: E402
from benchmarks.sim_to_real import write_table  # noqa: E402

BUDGETS = {"bundled": {}, "longer": LONGER}
QUICK = {"epochs": 1, "max_windows": 256, "pretrain_max_windows": 256}
STAGES = ("pretrain", "hh", "hr", "hr_align", "hr_only")
CHOICES = A.BUNDLED["InteRACT, bundled"][1]  # the H-R stages the bundled model is chosen from
def train(raw: dict, budget: str, seed: int, runs: Path, quick: bool) -> dict[str, Path]:
    row = copy.deepcopy(raw)
    row["budget"].update(QUICK if quick else BUDGETS[budget])
    row["seed"] = seed
    cfg = A.variant_config(row, "interact")
    cfg.stages = [s for s in cfg.stages if s.name in STAGES]
    return run(cfg, runs / budget / f"seed{seed}", progress=False)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--config", default=str(REPO / "configs" / "accuracy.toml"))
    p.add_argument("--out", default=str(REPO / "benchmarks" / "results"))
    p.add_argument("--runs", default=None, help="default: runs/<name>")
    p.add_argument("--name", default=None, help="the results' stem and runs folder (default: budget, or "
                   "budget-select-tail with --select-tail)")
    p.add_argument("--data", action="append", default=[], metavar="KEY=VALUE",
                   help="a [data] setting changed from configs/accuracy.toml (VALUE as JSON); repeatable")
    p.add_argument("--model", action="append", default=[], metavar="KEY=VALUE",
                   help="a [model] setting changed from configs/accuracy.toml (VALUE as JSON); repeatable")
    p.add_argument("--budgets", default="bundled,longer")
    p.add_argument("--seeds", default="0,1,2")
    p.add_argument("--train-only", action="store_true", help="train the runs named, measure nothing")
    p.add_argument("--quick", action="store_true", help="a smoke run: tiny budget, meaningless numbers")
    p.add_argument("--select-tail", type=float, default=0.0,
                   help="the share of every climbing training clip moved into the selection set (SELECT_TAIL)")
    args = p.parse_args()
    real.SELECT_TAIL = args.select_tail  # before any clip is read: training and selection both follow it
    stem = args.name or ("budget-select-tail" if args.select_tail else "budget")
    raw = A.load_config(Path(args.config), quick=args.quick)
    overrides = {}
    for section, items in (("data", args.data), ("model", args.model)):
        changed = {key: json.loads(value) for key, _, value in (item.partition("=") for item in items)}
        raw[section].update(changed)
        overrides.update(changed)
    runs = Path(args.runs or REPO / "runs" / stem)
    t0 = time.perf_counter()
    plan = [(b, int(s)) for b in args.budgets.split(",") for s in args.seeds.split(",")]
    finals = {(b, s): train(raw, b, s, runs, args.quick) for b, s in plan}
    if args.train_only:
        return 0
    sets = {**real.real_sets(), real.selection_name(): real.selection_windows()}
    models = {}
    for (budget, seed), stages in finals.items():
        scores = A.selection_scores(stages, CHOICES)
        chosen = min(scores, key=scores.get)
        for stage in CHOICES:
            model, _ = load_checkpoint(A.calibrated(stages[stage]))  # fitted once, by selection_scores
            mark = " (chosen)" if stage == chosen else ""
            models[f"{budget} budget, seed {seed}, {stage}{mark}"] = real.torch_forecaster(model)
    report = real.evaluate(models, sets, conditional=set(models))
    budgets = "; ".join(f"{b}: {BUDGETS[b] or 'as configs/accuracy.toml'}" for b in BUDGETS)
    text = ("Each row is one H-R stage of a run of the bundled recipe at the budget named "
            f"({budgets}), its shrink factors fitted on the selection set; *chosen*: the stage that scores lowest "
            "on the selection set as shipped, as `make accuracy` chooses the bundled model. FDE at 1 s "
            "in mm on recorded motion, the ratio to zero velocity in brackets; the conditioning gain on the "
            "cabinet windows where the robot moves.")
    title = "The training budget, measured on recorded motion"
    if args.select_tail:
        title += f", selected on every climbing session (the last {args.select_tail:.0%} of each training clip)"
    if overrides:
        title += ", with " + ", ".join(f"`{k} = {json.dumps(v)}`" for k, v in overrides.items())
    write_table(report, ["zero velocity"] + list(models), sets, ("all",), "run and stage",
                title, stem, args.quick, (time.perf_counter() - t0) / 60, text, Path(args.out),
                " ".join(["budget.py", *sys.argv[1:]]) if len(sys.argv) > 1 else "")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
