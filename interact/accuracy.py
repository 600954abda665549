"""The accuracy benchmark: train every variant through the paper's stages and tabulate FDE/ADE.

    make accuracy        # = python -m interact.cli accuracy --out benchmarks/results

One config (``configs/accuracy.toml``) gives the model size, the data and the per-stage budget. Three
runs, one per architecture, share the stage plan

    pretrain (synthetic pairs) -> hh (H-H fine-tune) -> hr (H-R transfer) [-> hr_align]

plus the ablations of the paper: ``hr_only`` (H-R data only: "Only FineTuned" for the marginal model,
"no H-H pre-training" for InteRACT) and ``hh_scratch`` (H-H without the synthetic pre-training).
The table in ``accuracy.md`` answers the paper's observations O1-O4 on this data, with standard
errors, next to zero- and constant-velocity baselines.
"""

from __future__ import annotations

import copy
import json
import time
import tomllib
from pathlib import Path

import numpy as np

from interact.checkpoint import load_checkpoint
from interact.datasets import DataOptions, build_sources
from interact.evaluate import T, errors_by_method, predict, table
from interact.metrics import per_window_errors
from interact.train import RUN_OPTIONS, RunConfig, StageConfig, run

# (label, run, stage) of every model in each table, in display order
HH_ROWS = [
    ("Marginal", "marginal", "hh"),
    ("Marginal + Hist", "marginal_hist", "hh"),
    ("InteRACT", "interact", "hh"),
    ("InteRACT, no synthetic pre-training", "interact", "hh_scratch"),
]
HR_ROWS = [
    ("Only FineTuned", "marginal", "hr_only"),
    ("Marginal", "marginal", "hr"),
    ("Marginal + Hist", "marginal_hist", "hr"),
    ("InteRACT", "interact", "hr"),
    ("InteRACT + Align", "interact", "hr_align"),
    ("InteRACT, no H-H pre-training", "interact", "hr_only"),
]


def stage_plan(variant: str, budget: dict) -> list[StageConfig]:
    """The stages of one architecture's run; epochs and sizes from the config's [budget]."""
    common = dict(batch_size=budget["batch_size"], max_windows=budget.get("max_windows"))
    ep = budget["epochs"]
    common.update(milestones=[max(1, int(ep * 0.75))], gamma=0.3)
    scratch, tune = budget.get("lr", 3e-4), budget.get("lr_finetune", 2e-4)
    stages = [
        StageConfig(name="pretrain", data="pretrain", partner="human", epochs=ep, lr=scratch,
                    **{**common, "max_windows": budget.get("pretrain_max_windows", common["max_windows"])}),
        StageConfig(name="hh", data="hh", partner="human", init="pretrain", epochs=ep, lr=tune, **common),
        StageConfig(name="hr", data="hr", partner="robot", init="hh", epochs=ep, lr=tune, select_on_recorded=True,
                    **common),
        StageConfig(name="hr_only", data="hr", partner="robot", epochs=ep, lr=scratch, select_on_recorded=True, **common),
    ]
    if variant == "interact":
        stages.append(StageConfig(name="hr_align", data="hr", partner="robot", init="hh", epochs=ep, lr=tune,
                                  align=True, select_on_recorded=True, **common))
        stages.append(StageConfig(name="hh_scratch", data="hh", partner="human", epochs=ep, lr=scratch, **common))
    return stages


def _stage_seconds(checkpoint: Path) -> float:
    from interact.checkpoint import load_state

    stages = load_state(checkpoint)["info"].get("training", {}).get("stages", [])
    return float(stages[-1].get("seconds", 0.0)) if stages else 0.0


def load_config(path: Path, quick: bool = False) -> dict:
    raw = tomllib.loads(Path(path).read_text())
    if quick:
        raw = copy.deepcopy(raw)
        raw["budget"].update(raw.get("quick", {}).get("budget", {}))
        raw["data"].update(raw.get("quick", {}).get("data", {}))
    return raw


VARIANTS = ("interact", "marginal", "marginal_hist")
HIDDEN = " (partner's future hidden)"


def variant_config(raw: dict, variant: str) -> RunConfig:
    """One architecture's run: the config's model, data and run options (seed, augmentation)."""
    cfg = RunConfig.from_dict({
        **{k: raw[k] for k in RUN_OPTIONS if k in raw}, "name": f"accuracy-{variant}",
        "model": {**raw.get("model", {}), "variant": variant}, "data": raw["data"], "stages": [],
    })
    cfg.stages = stage_plan(variant, raw["budget"])
    return cfg


def _train_variant(args) -> tuple[str, dict[str, Path]]:
    raw, variant, out, progress = args
    return variant, run(variant_config(raw, variant), out / variant, progress=progress)


def train_all(raw: dict, out: Path, progress: bool = True) -> dict[str, dict[str, Path]]:
    """One run per architecture; ``parallel`` processes (one torch thread each) share the work."""
    from interact.datasets import build_sources

    # generate any missing data once, before the runs read it
    needed = {s.data for v in VARIANTS for s in stage_plan(v, raw["budget"])} | {"hh_test", "hr_test"}
    build_sources(raw["data"], needed, seed=raw.get("seed", 0))
    jobs = [(raw, v, out, progress and raw.get("parallel", 1) == 1) for v in VARIANTS]
    if raw.get("parallel", 1) > 1:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(raw["parallel"], mp_context=mp.get_context("spawn")) as pool:
            return dict(pool.map(_train_variant, jobs))
    return dict(_train_variant(job) for job in jobs)


def evaluate_all(finals, raw: dict) -> tuple[dict, dict]:
    """The report per setting, and each method's per-window FDE [N] (mm) for paired comparisons."""
    tests = build_sources(raw["data"], {"hh_test", "hr_test"}, seed=raw.get("seed", 0))
    results, fde = {}, {}
    for setting, rows, partner in (("H-H", HH_ROWS, "human"), ("H-R", HR_ROWS, "robot")):
        windows = tests["hh_test" if setting == "H-H" else "hr_test"]
        preds, hidden = {}, {}
        for label, variant, stage in rows:
            model, _ = load_checkpoint(finals[variant][stage])
            preds[label] = predict(model, windows, partner)
            if variant == "interact":
                hidden[label] = predict(model, windows, partner, hide_future=True)
        errors = errors_by_method(preds, windows)
        results[setting] = {"report": table(preds, windows, errors), "windows": len(windows.human)}
        truth = np.asarray(windows.human[:, T:])
        fde[setting] = {name: e["fde_mm"] for name, e in errors.items()}
        fde[setting].update({f"{name}{HIDDEN}": per_window_errors(p, truth)["fde_mm"] for name, p in hidden.items()})
        results[setting]["future_hidden"] = {
            name: {"fde_mm": float(fde[setting][f"{name}{HIDDEN}"].mean()), "fde_mm_true_future": float(fde[setting][name].mean())}
            for name in hidden
        }
    return results, fde


# the models that are bundled (make export): of each architecture's H-R stages, the one with the lowest
# error on the recorded selection set as it is shipped (its shrink factors fitted on that set)
BUNDLED = {"InteRACT, bundled": ("interact", ("hr_align", "hr", "hr_only")),
           "Marginal, bundled": ("marginal", ("hr", "hr_only"))}
# the paper's recipe for the conditional model, step by step, each measured on recorded motion
STEPS = [("pre-training (generated + recorded pairs)", "interact", "pretrain"), ("+ H-H fine-tuning", "interact", "hh"),
         ("+ H-R transfer with alignment", "interact", "hr_align")]


def calibrated(checkpoint: Path) -> Path:
    """``X.pt`` with its shrink factors fitted on the selection set, as ``X.calibrated.pt`` (once)."""
    from interact import real
    from interact.checkpoint import save_checkpoint

    out = checkpoint.with_suffix(".calibrated.pt")
    if out.exists() and out.stat().st_mtime >= checkpoint.stat().st_mtime:
        return out
    model, info = load_checkpoint(checkpoint)
    selection = real.selection_windows()
    factors = real.calibrate_shrink(model, selection, partner=info.get("partner", "robot"))
    clips = real.selection_name() if real.SELECT_TAIL else ", ".join(real.MOCAP_ROLES["select"])
    info["calibration"] = {"data": "holosoma-retargeting " + clips +
                           f" ({len(selection)} windows at 15 Hz, a still robot)",
                           "shrink": [round(float(f), 3) for f in factors]}
    save_checkpoint(out, model, info)
    return out


def selection_scores(checkpoints: dict[str, Path], stages: tuple[str, ...]) -> dict[str, float]:
    """Each stage's FDE (mm) on the selection set as it would be shipped: its selected epoch, with its
    shrink factors fitted on that set."""
    from interact import real

    selection = real.selection_windows()
    truth = np.asarray(selection.human[:, T:])
    scores = {}
    for stage in stages:
        model, info = load_checkpoint(calibrated(checkpoints[stage]))
        pred = real.forecasts(real.torch_forecaster(model, info.get("partner", "robot")), selection)
        scores[stage] = round(float(per_window_errors(pred, truth)["fde_mm"].mean()), 2)
    return scores


def bundled(finals, variant: str, stages: tuple[str, ...]) -> Path:
    """``{variant}/bundled.pt``: the stage of ``stages`` that scores lowest on the selection set as
    shipped (``selection_scores``), calibrated, with the choice recorded in its info."""
    from interact.checkpoint import save_checkpoint

    scores = selection_scores(finals[variant], stages)
    best = min(scores, key=scores.get)
    model, info = load_checkpoint(calibrated(finals[variant][best]))
    info["calibration"] = {**info["calibration"], "stage": best, "selection_fde_mm_by_stage": scores}
    out = finals[variant][best].parent / "bundled.pt"
    save_checkpoint(out, model, info)
    return out


def evaluate_recorded(finals) -> tuple[dict, dict]:
    """Every H-R model, the bundled ones calibrated, and the bundled model's steps, on recorded motion."""
    from interact import real

    sets = real.real_sets()
    models, conditional = {}, set()
    for label, variant, stage in HR_ROWS:
        models[label] = real.torch_forecaster(load_checkpoint(finals[variant][stage])[0])
        if variant == "interact":
            conditional.add(label)
    for label, (variant, stages) in BUNDLED.items():
        models[label] = real.torch_forecaster(load_checkpoint(bundled(finals, variant, stages))[0])
        if variant == "interact":
            conditional.add(label)
    report = real.evaluate(models, sets, conditional)
    steps = {}
    for label, variant, stage in STEPS:
        model, info = load_checkpoint(finals[variant][stage])
        steps[label] = real.torch_forecaster(model, info.get("partner", "robot"))
    steps["+ shrink fitted on the selection clip"] = real.torch_forecaster(
        load_checkpoint(calibrated(finals["interact"]["hr_align"]))[0])
    return report, real.evaluate(steps, sets)


def recorded_markdown(report: dict, steps: dict) -> list[str]:
    from interact import real

    lines = ["## On recorded motion", "",
             "The yardstick for every model decision. The sets (see `interact/real.py`): the CoMaD cabinet H-R "
             "snapshot (a real person beside a real FR3, 3 s at 120 Hz, every window of all 8 decimation phases) "
             "and the held-out motion-capture clips of holosoma-retargeting (" +
             ", ".join(real.MOCAP_ROLES["report"]) + "; one person, the marginal task, a still robot 1.2 m in "
             "front for the models that take one). Neither was used to train or select anything. The shrink "
             "factors of the calibrated models were fitted, and the shipped stages chosen, on the " +
             real.selection_name() + "; the pre-training clips are " +
             (f"the first {1 - real.SELECT_TAIL:.0%} of " if real.SELECT_TAIL else "") +
             ", ".join(real.MOCAP_ROLES["train"]) + ". "
             "*vs zero velocity*: the paired per-window difference in FDE (mm, ± its standard error; negative is "
             "better) and the ratio of mean FDEs. Windows overlap (stride 1/15 s, 8 phases), so the standard errors "
             "treat strongly correlated windows as independent and understate the uncertainty.", ""]
    lines += real.markdown(report)
    lines += ["### Which step moved the error on recorded motion", "",
              "The paper's recipe for the conditional model after each training step (FDE, mm; ratio to zero "
              "velocity); `benchmarks/results/sim_to_real.md` has the ablation of the changes to data and model:", "",
              "| step | " + " | ".join(f"{n}, all" for n in steps) + " | " + " | ".join(f"{n}, moving" for n in steps) + " |",
              "|---|" + "---:|" * (2 * len(steps))]
    names = [n for n in next(iter(steps.values()))["methods"] if n not in ("zero velocity", "constant velocity")]
    for row in ["zero velocity"] + names:
        cells = []
        for sub in ("all", "moving"):
            for entry in steps.values():
                r = entry["methods"][row][sub]
                cells.append(f"{r['fde_mm']['mean']:.1f} ({r['ratio_to_zero_velocity']:.2f}x)")
        lines.append(f"| {row} | " + " | ".join(cells) + " |")
    return lines + [""]


def motion_statistics(raw: dict) -> list[str]:
    """Generated vs recorded motion, side by side (the generator's calibration)."""
    from interact import real
    from interact.data import motion_stats as S
    from interact.data.comad import load_episode
    from interact.data.generate import generate_episodes

    ep = load_episode(real.SNAPSHOT)
    sets = {"CoMaD cabinet H-R (recorded)": S.pooled([S.sequence_stats(ep.human, ep.rate_hz, ep.other)])}
    if real.mocap_available():
        clips = real.amass.load_holosoma_clips()
        for source, label in (("holosoma/climb", "mocap climbing (recorded)"), ("holosoma/omomo", "mocap OMOMO (recorded)")):
            sets[label] = S.pooled([S.sequence_stats(c.joints, c.rate_hz) for c in clips if c.source == source])
    seed = int(raw["data"].get("generator_seed", 0))
    for kind in ("HR", "HH"):
        eps = generate_episodes(kind, n_per_task=6, seed=seed)
        sets[f"generated {kind[0]}-{kind[1]}"] = S.pooled(
            [S.sequence_stats(e.human, e.rate_hz, e.other if kind == "HR" else None) for e in eps])
    return ["## Generated vs recorded motion", "",
            "What the generator (`interact.data.generate`, 6 episodes per task) is calibrated against: the "
            "statistics of `interact.data.motion_stats` on the recordings. Held samples are the recorder's, not the "
            "person's: CoMaD's recordings repeat whole frames for 0.13-0.17 s and then jump, and the generator "
            "now stalls the same way. Known gap: in the CoMaD snapshot the person stands about twice as far from "
            "the robot's gripper as in the generated scenes.", ""] + S.compare(sets) + [""]


def fmt(s: dict, key: str) -> str:
    return f"{s[key]:.1f} ± {s[key + '_se']:.1f}" if np.isfinite(s[key]) else "–"


def markdown(results: dict, fde: dict, raw: dict, seconds: float, command: str,
             stage_seconds: dict | None = None, recorded: dict | None = None) -> str:
    stage_seconds = stage_seconds or {}
    opts = DataOptions.from_dict(raw["data"])
    lines = [
        "# Accuracy: the paper's observations on the generated data",
        "",
        f"Command: `{command}` (2-core CPU; {len(stage_seconds)} stage trainings took "
        f"{sum(stage_seconds.values()) / 60:.0f} process-minutes, {raw.get('parallel', 1)} at a "
        f"time; this run of the command {seconds / 60:.0f} min, finished stages are reused).  ",
        f"Data: {opts.describe()}.  ",
        f"Model: {json.dumps(raw.get('model', {}))}; budget per stage: {json.dumps(raw['budget'])}.  ",
        "Errors in mm, mean ± standard error over test windows. FDE: all 9 joints at 1 s; wrist FDE: wrists "
        "and hands at 1 s; ADE: all joints over the 15 forecast frames. *moving*: the person's wrists/hands "
        "travel more than 10 cm over the horizon; *partner acts*: moving, and the partner's keypoints also "
        "travel more than 10 cm.",
        "",
    ]
    for setting, res in results.items():
        report = res["report"]
        lines += [f"## {setting} ({res['windows']} test windows)", "",
                  "| method | FDE | wrist FDE | ADE | FDE moving | FDE partner acts | windows (moving / acts) |",
                  "|---|---|---|---|---|---|---|"]
        for method, subsets in report.items():
            a, m, p = (subsets[k]["all tasks"] for k in ("all", "moving", "partner_acts"))
            lines.append(f"| {method} | {fmt(a, 'fde_mm')} | {fmt(a, 'fde_wrist_mm')} | {fmt(a, 'ade_mm')} | "
                         f"{fmt(m, 'fde_mm')} | {fmt(p, 'fde_mm')} | {m['windows']} / {p['windows']} |")
        tasks = [t for t in next(iter(report.values()))["all"] if t != "all tasks"]
        lines += ["", f"FDE per task ({setting}, all windows):", "",
                  "| method | " + " | ".join(tasks) + " |", "|---|" + "---|" * len(tasks)]
        for method, subsets in report.items():
            lines.append(f"| {method} | " + " | ".join(fmt(subsets["all"][t], "fde_mm") for t in tasks) + " |")
        lines.append("")
    lines += conditioning(results, fde)
    if recorded:
        lines += recorded_markdown(recorded["report"], recorded["steps"])
        lines += recorded["statistics"]
    lines += observations(results, fde)
    lines += ["", "## Reading this table", ""] + reading(results)
    return "\n".join(lines) + "\n"


def conditioning(results: dict, fde: dict) -> list[str]:
    """Each conditional model with its query replaced by the partner's last observed pose."""
    lines = ["## Does the model use the partner's next action?", "",
             "Each InteRACT model again, its query replaced by the partner's last observed keypoints (the "
             "partner \"stays\"), so that it knows nothing of the partner's next action. *gain*: FDE with the "
             "future hidden minus FDE with the true future, paired over the same windows (± its standard error).",
             "", "| setting | method | FDE, true future | FDE, future hidden | gain |", "|---|---|---|---|---|"]
    for setting, res in results.items():
        for name in res.get("future_hidden", {}):
            d = fde[setting][f"{name}{HIDDEN}"] - fde[setting][name]
            se = d.std(ddof=1) / np.sqrt(len(d))
            lines.append(f"| {setting} | {name} | {fde[setting][name].mean():.1f} | "
                         f"{fde[setting][name + HIDDEN].mean():.1f} | {d.mean():+.1f} ± {se:.1f} |")
    return lines + [""]


def reading(results: dict) -> list[str]:
    """What the table says in words: how far the best model is from the non-learned baselines."""
    out = []
    for setting, best in (("H-H", "InteRACT"), ("H-R", "InteRACT + Align")):
        rows = results[setting]["report"]
        b, z = rows[best]["all"]["all tasks"]["fde_mm"], rows["zero velocity"]["all"]["all tasks"]["fde_mm"]
        bm, zm = rows[best]["moving"]["all tasks"]["fde_mm"], rows["zero velocity"]["moving"]["all tasks"]["fde_mm"]
        out.append(f"- {setting}: {best} forecasts {100 * (1 - b / z):.0f}% lower FDE than zero velocity on all "
                   f"windows ({b:.1f} vs {z:.1f} mm), {100 * (1 - bm / zm):.0f}% on moving ones "
                   f"({bm:.1f} vs {zm:.1f} mm).")
    for setting, res in results.items():
        for name, row in res.get("future_hidden", {}).items():
            gain = row["fde_mm"] - row["fde_mm_true_future"]
            if gain < 1.0:
                out.append(f"- {setting}, {name}: hiding the partner's next action changes its FDE by {gain:+.1f} mm: "
                           "the model does not use the conditioning it was given.")
    out.append("- The data are generated stand-ins (see the Data line above), not CoMaD: they say whether the "
               "pipeline reproduces the paper's effects where the effects exist by construction, not what the "
               "numbers on CoMaD would be. `configs/paper.toml` has the paper's full schedule.")
    return out


def observations(results: dict, fde: dict) -> list[str]:
    """The paper's claims, each checked against this table.

    Methods are compared on the same test windows, so the test is paired: a claim holds where the
    mean per-window FDE difference is larger than twice its standard error, fails where it is that
    much the other way, and is reported as within noise otherwise.
    """
    def stat(setting, method):
        s = results[setting]["report"][method]["all"]["all tasks"]
        return setting, method, s["fde_mm"]

    def check(claim: str, better: tuple, worse: list[tuple]) -> str:
        setting, method, b = better
        others = [stat(*w) for w in worse]
        margins = []
        for _, other, _ in others:
            d = fde[setting][other] - fde[setting][method]  # [N], positive: ``better`` is better
            se = d.std(ddof=1) / np.sqrt(len(d))
            margins.append(d.mean() / max(2 * se, 1e-9))
        numbers = f"{b:.1f} vs " + " and ".join(f"{o:.1f}" for _, _, o in others) + " mm"
        if all(m > 1 for m in margins):
            verdict = "holds"
        elif any(m < -1 for m in margins):
            verdict = "does NOT hold"
        else:
            verdict = "within noise (paired difference under 2 standard errors)"
        return f"- {verdict}: {claim} ({numbers})"

    hh, hr = "H-H", "H-R"
    out = ["## The paper's observations, checked", ""]
    for setting in (hh, hr):
        out.append(check(f"O1 ({setting}): InteRACT beats Marginal and Marginal + Hist", stat(setting, "InteRACT"),
                         [(setting, "Marginal"), (setting, "Marginal + Hist")]))
    out.append(check("O2: the alignment loss lowers H-R FDE further", stat(hr, "InteRACT + Align"),
                     [(hr, "InteRACT")]))
    out.append(check("O3: H-H pre-training is critical for the H-R transfer", stat(hr, "InteRACT"),
                     [(hr, "InteRACT, no H-H pre-training")]))
    out.append(check("Only FineTuned is the worst learned model in H-R",
                     max((stat(hr, k) for k in ("Marginal", "Marginal + Hist", "InteRACT", "InteRACT + Align")),
                         key=lambda v: v[2]), [(hr, "Only FineTuned")]))
    out.append(check("O4: synthetic two-person pre-training helps", stat(hh, "InteRACT"),
                     [(hh, "InteRACT, no synthetic pre-training")]))
    for setting in (hh, hr):
        best = "InteRACT + Align" if setting == hr else "InteRACT"
        out.append(check(f"the conditional model beats both non-learned baselines ({setting})", stat(setting, best),
                         [(setting, "zero velocity"), (setting, "constant velocity")]))
    return out


def plot(results: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(13, 4.8))
    for ax, (setting, res) in zip(axes, results.items()):
        report = res["report"]
        methods = list(report)
        tasks = ["all tasks"] + [t for t in report[methods[0]]["all"] if t != "all tasks"]
        width = 0.8 / len(methods)
        for j, method in enumerate(methods):
            vals = [report[method]["all"][t]["fde_mm"] for t in tasks]
            errs = [report[method]["all"][t]["fde_mm_se"] for t in tasks]
            ax.bar(np.arange(len(tasks)) + j * width, vals, width, yerr=errs, label=method, capsize=2)
        ax.set_xticks(np.arange(len(tasks)) + 0.4 - width / 2, tasks)
        ax.set_ylabel("FDE at 1 s (mm)")
        ax.set_title(f"{setting}: FDE per variant and task")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(out: Path, config: Path, quick: bool = False) -> int:
    t0 = time.perf_counter()
    raw = load_config(config, quick)
    runs = Path(raw.get("runs_dir", "runs/accuracy" + ("-quick" if quick else "")))
    finals = train_all(raw, runs)
    results, fde = evaluate_all(finals, raw)
    from interact import real

    recorded = None
    if real.mocap_available():
        report, steps = evaluate_recorded(finals)
        recorded = {"report": report, "steps": steps, "statistics": motion_statistics(raw)}
    stage_seconds = {f"{variant}/{stage}": _stage_seconds(path)
                     for variant, stages in finals.items() for stage, path in stages.items()}
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    stem = "accuracy-quick" if quick else "accuracy"
    command = "make accuracy" if not quick else "python -m interact.cli accuracy --quick"
    (out / f"{stem}.md").write_text(markdown(results, fde, raw, time.perf_counter() - t0, command, stage_seconds,
                                             recorded))
    (out / f"{stem}.json").write_text(json.dumps({**results, "stage_seconds": stage_seconds,
                                                  "recorded": recorded}, indent=1) + "\n")
    plot(results, out / f"{stem}.png")
    print(out / f"{stem}.md")
    return 0
