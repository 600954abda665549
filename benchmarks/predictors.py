"""Which data outside the report recordings ranks models as the report recordings do.

    python benchmarks/predictors.py   # ~5 min on 2 cores after the budget.py runs named in RUNS;
                                      # writes benchmarks/results/predictors.{md,json}

Every choice ``make accuracy`` makes (the epoch, the stage, the shrink factors) is made on data that
is not reported: the selection clip. That is only worth doing if a model that scores better there
also scores better on the recordings it is reported on. This measures that on the models the budget
study trained (``benchmarks/budget.py``, with the selection clip and with ``--select-tail 0.25``:
two budgets, three seeds, three H-R stages, each calibrated as it would be shipped; and its runs of
the bundled budget with a moving robot in rehearsal and with ``revert``), against every
candidate signal the project has without the report recordings: the selection clip, the selection
set of every climbing session, the generated H-R validation split, and that split with the robot
0.8 m farther away (the recorded cabinet scene has it about twice as far as the generated ones).
Each is a ratio to zero velocity's FDE at 1 s; the table gives its Spearman rank correlation with
the ratio on each report set, over all models and within each group of nine (one budget, one
recipe or selection scheme), where the budget does not drive it. A group's nine are three seeds of three
stages, two of which (H-R transfer with and without alignment) score almost alike, so a group's
correlation rests on about six distinct models. The models selected on the selection clip trained on
the clips whose tails make up the second signal, so that column flatters them.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from interact import accuracy as A, datasets, real  # noqa: E402
from interact.checkpoint import load_checkpoint  # noqa: E402
from interact.metrics import per_window_errors, zero_velocity  # noqa: E402

T = real.T
RUNS = {"as bundled": REPO / "runs" / "budget", "selected on every climbing session": REPO / "runs" / "budget-select-tail",
        "a moving robot in rehearsal": REPO / "runs" / "rehearsal-robot", "revert": REPO / "runs" / "revert"}
BUDGETS = ("bundled", "longer")
STAGES = ("hr", "hr_align", "hr_only")
REPORT = {"CoMaD cabinet H-R": "cabinet", "mocap, held-out clips": "held-out mocap"}
FARTHER_M = 0.8


def ratio(forecast, windows) -> float:
    """Mean FDE at 1 s over zero velocity's, on the same windows."""
    truth = np.asarray(windows.human[:, T:])
    fde = per_window_errors(real.forecasts(forecast, windows), truth)["fde_mm"]
    still = zero_velocity(np.asarray(windows.human[:, :T]))
    return float(fde.mean() / per_window_errors(still, truth)["fde_mm"].mean())


def rank_correlation(a, b) -> float:
    ra, rb = np.argsort(np.argsort(a)), np.argsort(np.argsort(b))
    return float(np.corrcoef(ra, rb)[0, 1])


def signals(raw: dict) -> dict:
    hr_val = datasets.build_sources(datasets.DataOptions.from_dict(raw["data"]), {"hr_val"})["hr_val"]
    out = {}
    shipped = real.SELECT_TAIL
    for tail in (0.0, 0.25):  # the selection clip, and the selection set of every climbing session
        real.SELECT_TAIL = tail
        out[real.selection_name()] = real.selection_windows()
    real.SELECT_TAIL = shipped
    return {**out, "generated H-R validation": hr_val,
            f"generated H-R validation, robot {FARTHER_M:g} m farther": real.robot_moved(hr_val, FARTHER_M)}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--config", default=str(REPO / "configs" / "accuracy.toml"))
    p.add_argument("--out", default=str(REPO / "benchmarks" / "results"))
    args = p.parse_args()
    t0 = time.perf_counter()
    raw = A.load_config(Path(args.config))
    report_sets = {REPORT[k]: w for k, w in real.real_sets().items()}
    candidates = signals(raw)
    models = []
    for scheme, root in RUNS.items():
        for budget in BUDGETS:
            for seed in range(3):
                for stage in STAGES:
                    checkpoint = root / budget / f"seed{seed}" / f"{stage}.calibrated.pt"
                    if not checkpoint.exists():
                        continue
                    forecast = real.torch_forecaster(load_checkpoint(checkpoint)[0])
                    row = {"scheme": scheme, "budget": budget, "seed": seed, "stage": stage}
                    row.update({k: ratio(forecast, w) for k, w in {**report_sets, **candidates}.items()})
                    models.append(row)
    if len(models) < 4:
        raise SystemExit("run benchmarks/budget.py (and with --select-tail 0.25) first: too few models")
    groups = {"all models": models}
    for scheme in RUNS:
        for budget in BUDGETS:
            rows = [m for m in models if m["scheme"] == scheme and m["budget"] == budget]
            if len(rows) > 2:
                groups[f"{budget} budget, {scheme}"] = rows
    lines = ["# Which data outside the report recordings ranks models as they do", "",
             f"Command: `python benchmarks/predictors.py` (2-core CPU, {(time.perf_counter() - t0) / 60:.0f} min). "
             f"{len(models)} models: the H-R stages of `benchmarks/budget.py`'s runs (two budgets, three seeds, "
             "selected on the selection clip and on every climbing session; and of the bundled budget with a moving robot in "
             "rehearsal and with `revert`), each calibrated as shipped; a group of nine "
             "rests on about six distinct models (the H-R transfer with and without alignment score almost alike). Spearman "
             "rank correlation between a model's ratio to zero velocity on the signal and on the report set "
             "(+1: the signal ranks the models as the report set does; 0: no better than chance).", ""]
    for target in report_sets:
        lines += [f"## {target}", "", "| signal | " + " | ".join(f"{g} ({len(r)})" for g, r in groups.items()) + " |",
                  "|---|" + "---:|" * len(groups)]
        for signal in candidates:
            cells = [f"{rank_correlation([m[signal] for m in r], [m[target] for m in r]):+.2f}" for r in groups.values()]
            lines.append(f"| {signal} | " + " | ".join(cells) + " |")
        other = next(t for t in report_sets if t != target)
        cells = [f"{rank_correlation([m[other] for m in r], [m[target] for m in r]):+.2f}" for r in groups.values()]
        lines += [f"| {other} (the other report set) | " + " | ".join(cells) + " |", ""]
    lines += ["## Every model", "", "| model | " + " | ".join(list(report_sets) + list(candidates)) + " |",
              "|---|" + "---:|" * (len(report_sets) + len(candidates))]
    for m in models:
        name = f"{m['budget']} budget, {m['scheme']}, seed {m['seed']}, {m['stage']}"
        lines.append(f"| {name} | " + " | ".join(f"{m[k]:.3f}" for k in list(report_sets) + list(candidates)) + " |")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "predictors.md").write_text("\n".join(lines) + "\n")
    (out / "predictors.json").write_text(json.dumps(models, indent=1) + "\n")
    print(out / "predictors.md")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
