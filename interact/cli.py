"""``interact``: train, evaluate and export models (the training side's command line)."""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def cmd_train(args) -> int:
    from interact.train import RunConfig, run

    cfg = RunConfig.from_toml(args.config)
    if args.variant:
        cfg.model = replace(cfg.model, variant=args.variant)
        cfg.name = f"{cfg.name}-{args.variant}"
    finals = run(cfg, Path(args.out or REPO / "runs" / cfg.name), progress=not args.quiet)
    for stage, path in finals.items():
        print(f"{stage}: {path}")
    return 0


def cmd_export(args) -> int:
    from interact.export import export

    info = {}
    if args.metrics:
        info["metrics"] = json.loads(Path(args.metrics).read_text())
    folder = export(Path(args.checkpoint), Path(args.store), args.name, args.version,
                    description=args.description or "", extra=info)
    print(folder)
    return 0


def cmd_evaluate(args) -> int:
    from interact.evaluate import evaluate_checkpoint

    options = {}
    if args.config:
        import tomllib

        options = tomllib.loads(Path(args.config).read_text()).get("data", {})
    report = evaluate_checkpoint(Path(args.checkpoint), args.data, seed=args.seed, options=options)
    if args.card:
        report = card_metrics(report, args.data)
    text = json.dumps(report, indent=2)
    if args.out:
        Path(args.out).write_text(text + "\n")
    print(text)
    return 0


def card_metrics(report: dict, data: str) -> dict:
    """FDE/ADE on all tasks per subset, FDE per task, for the model and the two baselines."""
    out = {"test_set": f"{data}_test", "units": "mm", "methods": {}}
    for method, subsets in report.items():
        row = {}
        for subset, tasks in subsets.items():
            row[subset] = {k: round(v, 2) if isinstance(v, float) else v for k, v in tasks["all tasks"].items()}
        row["fde_mm_per_task"] = {t: round(s["fde_mm"], 2) for t, s in subsets["all"].items() if t != "all tasks"}
        out["methods"][method] = row
    return out


def cmd_accuracy(args) -> int:
    from interact.accuracy import main as accuracy_main

    return accuracy_main(Path(args.out), Path(args.config), quick=args.quick)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="interact", description=__doc__)
    sub = p.add_subparsers(dest="cmd", required=True)

    t = sub.add_parser("train", help="train the stages of a TOML run config")
    t.add_argument("config", type=Path)
    t.add_argument("--out", type=Path, default=None, help="run folder (default runs/<name>)")
    t.add_argument("--variant", default=None, help="override the config's model variant")
    t.add_argument("--quiet", action="store_true", help="no progress bars")
    t.set_defaults(fn=cmd_train)

    e = sub.add_parser("export", help="write model_store/<name>/<version>/model.onnx + model.json")
    e.add_argument("--checkpoint", required=True)
    e.add_argument("--store", default=str(REPO / "model_store"))
    e.add_argument("--name", required=True)
    e.add_argument("--version", type=int, required=True)
    e.add_argument("--description", default="")
    e.add_argument("--metrics", default=None, help="a JSON file of evaluation results for the card")
    e.set_defaults(fn=cmd_export)

    v = sub.add_parser("evaluate", help="FDE/ADE of a checkpoint on a data source's test split")
    v.add_argument("--checkpoint", required=True)
    v.add_argument("--data", default="hr", help="data source: hh or hr")
    v.add_argument("--seed", type=int, default=0)
    v.add_argument("--config", default=None, help="a run config whose [data] table to use")
    v.add_argument("--card", action="store_true", help="the compact form written into model cards")
    v.add_argument("--out", default=None)
    v.set_defaults(fn=cmd_evaluate)

    a = sub.add_parser("accuracy", help="train and evaluate every variant; write the accuracy table")
    a.add_argument("--out", default=str(REPO / "benchmarks" / "results"))
    a.add_argument("--config", default=str(REPO / "configs" / "accuracy.toml"))
    a.add_argument("--quick", action="store_true", help="a tiny budget, for a smoke run")
    a.set_defaults(fn=cmd_accuracy)

    args = p.parse_args(argv)
    return args.fn(args)


if __name__ == "__main__":
    sys.exit(main())
