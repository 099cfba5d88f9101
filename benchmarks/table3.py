"""Table III of Reg-PointNet++, reproduced side by side with our model, on the paper's data set.

    python benchmarks/table3.py [--data data/paper] [--runs runs/table3] [--budget 900 | --epochs E] [--threads 2]

1. generates the `paper` data set (9300 train incl. a 10 % validation split carved from it / 2300 test, 512
   points, seed 0) when missing;
2. trains pointnet_mo, pointnet_mt, regpn and regpn_plus with the same seed, batch 32, Adam lr 1e-3 (cosine)
   and an EQUAL WALL-CLOCK TRAINING BUDGET per model (--budget seconds), or with --epochs E the same number of
   epochs each (equal epochs do not depend on the machine's load, which a wall-clock budget on a shared
   machine does; but a PointNet step costs ~0.31 s against ~0.12 s for a half-width PointNet++ step on the
   idle machine, and 270-325 s per pointnet_mo epoch were seen with the machine shared); runs that
   already have a summary.json are reused (benchmarks/runs/train_table3.sh is the budget run in the background);
3. evaluates every model (and regpn_plus with refinement) beside the mean predictor on the test split with the
   METRICS.md definitions (cd on the first --geometry-limit test objects, iou on the first --iou-limit);
4. writes benchmarks/results/table3.json and benchmarks/results/table3.md (the paper's numbers in their own
   column, labelled as the paper's undefined "accuracy"), and copies each run's curves.png beside them.
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import RESULTS, result_path, write_result  # noqa: E402

MODELS = ["pointnet_mo", "pointnet_mt", "regpn", "regpn_plus"]
PAPER = {"pointnet_mo": "76.8 / 74.0 (3000 it.)", "pointnet_mt": "80.0 / 72.8 (2000 it.)",
         "regpn": "82.5 / 79.2 (400 it.)", "regpn_plus": "–"}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default="data/paper")
    ap.add_argument("--runs", default="runs/table3")
    ap.add_argument("--budget", type=float, default=900.0, help="training seconds per model")
    ap.add_argument("--epochs", type=int, default=None,
                    help="equal EPOCHS per model instead of the wall-clock budget (load-independent, deterministic)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--geometry-limit", type=int, default=500)
    ap.add_argument("--iou-limit", type=int, default=100)
    args = ap.parse_args()

    import numpy as np

    from regpn.evaluate import format_table, full_report, mean_predictor
    from regpn.predict import Regressor
    from regpn.synth import SynthConfig, write_dataset
    from regpn.threads import hold_thread_limit
    from regpn.train import TrainConfig, load_split, train

    hold_thread_limit(args.threads, blas=False, openmp=False)  # torch's pool, for the whole run
    data = Path(args.data)
    if not (data / "test.npz").is_file():
        write_dataset(data, SynthConfig(preset="paper", points=512, pool=1536), n_train=9300, n_test=2300,
                      seed=0, workers=2)
    runs = Path(args.runs)
    for m in MODELS:
        if not (runs / m / "summary.json").is_file():
            train(TrainConfig(model=m, data=str(data), out=str(runs / m), epochs=args.epochs or 40, batch=32,
                              lr=1e-3, seed=0, threads=args.threads,
                              time_budget=None if args.epochs else args.budget,
                              resume=(runs / m / "last.safetensors").is_file()))

    test, tr = load_split(data, "test"), load_split(data, "train")
    pts, true = test["points"].numpy(), test["params"].double().numpy()
    preset = None
    rows, extra = {}, {}
    for m in MODELS:
        reg = Regressor.from_checkpoint(runs / m / "best.safetensors")
        preset = reg.preset
        t = time.perf_counter()
        pred = reg.predict(pts)
        rate = len(pts) / (time.perf_counter() - t)
        rows[m] = full_report(pred, true, preset, geometry_limit=args.geometry_limit, iou_limit=args.iou_limit)
        summ = json.loads((runs / m / "summary.json").read_text())
        cfg = json.loads((runs / m / "config.json").read_text())
        extra[m] = {"clouds_per_s": rate, "train_seconds": summ["train_seconds"], "epochs": summ["epochs_run"],
                    "steps": summ["steps"], "samples_per_s": summ["samples_per_second"],
                    "n_parameters": cfg["n_parameters"], "model_config": cfg["model_config"]}
        shutil.copy(runs / m / "curves.png", RESULTS / f"table3_curves_{m}.png")
        if m == "regpn_plus":
            t = time.perf_counter()
            pr = reg.predict(pts[:args.geometry_limit], refine=True)
            extra["regpn_plus + refine"] = {"clouds_per_s": args.geometry_limit / (time.perf_counter() - t)}
            rows["regpn_plus + refine"] = full_report(pr, true[:args.geometry_limit], preset,
                                                      geometry_limit=args.geometry_limit, iou_limit=args.iou_limit)
        print(f"{m}: symmetry {rows[m]['symmetry_acc']:.3f} cd median {rows[m]['cd_median']:.5f}", flush=True)
    rows = {"mean predictor": full_report(mean_predictor(tr["params"].numpy(), len(true)), true, preset,
                                          geometry_limit=args.geometry_limit, iou_limit=args.iou_limit), **rows}
    table = format_table(rows)
    lines = ["# Table III reproduction (paper preset, test split, 2,300 objects)", "",
             (f"Equal training: {args.epochs} epochs per model" if args.epochs else
              f"Equal wall-clock training budget: {args.budget:.0f} s per model")
             + f", {args.threads} CPU threads, batch 32, Adam 1e-3 (cosine), seed 0. cd on the first "
             f"{args.geometry_limit} test objects, iou on the first {args.iou_limit}; "
             "`regpn_plus + refine` is evaluated on the first "
             f"{args.geometry_limit} objects.", "", table, "",
             "| predictor | paper's accuracy train / test % (undefined metric) | epochs | steps | train s | "
             "params | clouds/s |", "|---|---|---|---|---|---|---|"]
    for m in MODELS:
        e = extra[m]
        lines.append(f"| {m} | {PAPER[m]} | {e['epochs']} | {e['steps']} | {e['train_seconds']:.0f} | "
                     f"{e['n_parameters']:,} | {e['clouds_per_s']:.0f} |")
    lines.append(f"| regpn_plus + refine | – | | | | | {extra['regpn_plus + refine']['clouds_per_s']:.0f} |")
    md = "\n".join(lines) + "\n"
    print(md)
    result_path("table3", ".md").write_text(md)
    write_result("table3", {"config": vars(args), "reports": rows, "runs": extra, "paper_table3": PAPER})


if __name__ == "__main__":
    main()
