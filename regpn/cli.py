"""``regpn`` command line: make-dataset, train, evaluate, predict."""
from __future__ import annotations

import json
import sys
from dataclasses import asdict
from pathlib import Path
from typing import Optional

import typer
from rich.console import Console

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="Reg-PointNet++ supershape regression: synthetic data, training, evaluation, prediction.")
console = Console(stderr=True)


@app.command("make-dataset")
def make_dataset(
    out: Path = typer.Option(..., "--out", help="output folder"),
    preset: str = typer.Option("paper", help="parameter preset: paper, wide, industrial"),
    train: int = typer.Option(9300, help="training objects (the validation split is carved from these)"),
    test: int = typer.Option(2300, help="test objects (disjoint seed stream)"),
    points: int = typer.Option(512, help="points per object"),
    pool: int = typer.Option(0, help="extra points per training object for fresh re-sampling each epoch"),
    val_fraction: float = typer.Option(0.1, help="fraction of --train kept for validation"),
    noise: float = typer.Option(0.0, help="Gaussian noise sigma, fraction of the bbox diagonal"),
    outliers: float = typer.Option(0.0, help="fraction of points replaced by outliers"),
    partial: float = typer.Option(0.0, help="fraction of the surface removed behind a random plane"),
    nonuniform: float = typer.Option(0.0, help="density gradient strength"),
    rotate: bool = typer.Option(False, help="random rotation per object"),
    scale: bool = typer.Option(False, help="random uniform scale per object"),
    seed: int = typer.Option(0, help="random seed"),
    workers: int = typer.Option(2, help="worker processes"),
    ply: bool = typer.Option(True, help="write one ASCII PLY per object (the paper's format)"),
):
    """Generate a synthetic supershape data set (PLY files + labels + a compact .npz cache per split)."""
    from .synth import SynthConfig, write_dataset

    cfg = SynthConfig(preset=preset, points=points, pool=pool, noise=noise, outliers=outliers, partial=partial,
                      nonuniform=nonuniform, rotate=rotate, scale=scale)
    meta = write_dataset(out, cfg, n_train=train, n_test=test, val_fraction=val_fraction, seed=seed,
                         workers=workers, write_ply=ply)
    n = sum(meta["sizes"].values())
    console.print(f"wrote {n} objects to {out} in {meta['seconds']:.1f} s ({n / meta['seconds']:.0f} objects/s)")


@app.command("train")
def train_cmd(
    model: str = typer.Option("regpn_plus", help="model name from the registry"),
    data: Path = typer.Option(..., help="data set folder from make-dataset"),
    out: Path = typer.Option(..., "--out", help="run folder (checkpoints, curves.png, config.json)"),
    epochs: int = typer.Option(30), batch: int = typer.Option(32), lr: float = typer.Option(1e-3),
    weight_decay: float = typer.Option(0.0), seed: int = typer.Option(0),
    threads: int = typer.Option(2, help="torch threads (set explicitly: contention slows FPS loops)"),
    time_budget: Optional[float] = typer.Option(None, help="wall-clock training budget in seconds"),
    resume: bool = typer.Option(False, help="continue from OUT/last.pt"),
    max_train: Optional[int] = typer.Option(None, help="use only the first N training objects"),
    points: int = typer.Option(512, help="points per training cloud (drawn from the pool when there is one)"),
    init: Optional[Path] = typer.Option(None, help="start from this checkpoint's weights (fine-tune)"),
    model_kwargs: str = typer.Option("{}", help="JSON dict of model constructor arguments"),
    extra_data: list[Path] = typer.Option([], help="more data set folders whose train splits are added"),
    augment: bool = typer.Option(False, help="scan-like corruptions drawn from the pools (regpn.augment)"),
    augment_json: str = typer.Option("{}", help="JSON dict of AugmentConfig fields (implies --augment)"),
):
    """Train a model; checkpoint every epoch, keep the best, plot curves."""
    from .train import TrainConfig, train

    cfg = TrainConfig(model=model, data=str(data), out=str(out), epochs=epochs, batch=batch, lr=lr,
                      weight_decay=weight_decay, seed=seed, threads=threads, time_budget=time_budget,
                      resume=resume, max_train=max_train, points=points, model_kwargs=json.loads(model_kwargs),
                      init=str(init) if init else None, extra_data=[str(p) for p in extra_data],
                      augment=_augment_dict(augment, augment_json))
    summary = train(cfg)
    console.print(json.dumps({k: v for k, v in summary.items() if k != "final"}, indent=1))


def _augment_dict(flag: bool, text: str) -> dict | None:
    from .augment import AugmentConfig

    given = json.loads(text)
    if not flag and not given:
        return None
    try:
        return asdict(AugmentConfig(**given))
    except TypeError as e:
        raise typer.BadParameter(f"--augment-json: {e}") from None


@app.command("evaluate")
def evaluate_cmd(
    checkpoint: Path = typer.Option(..., help="checkpoint (.pt)"),
    data: Path = typer.Option(..., help="data set folder"),
    split: str = typer.Option("test"),
    refine: bool = typer.Option(False, help="also evaluate with geometric refinement"),
    geometry_limit: int = typer.Option(500, help="objects used for cd (first N of the split)"),
    iou_limit: int = typer.Option(200, help="objects used for iou (first N)"),
    threads: int = typer.Option(2),
    out: Optional[Path] = typer.Option(None, help="write the JSON report here"),
):
    """Every METRICS.md metric for the model (and refined) beside the mean-predictor baseline."""
    import torch

    from .evaluate import format_table, full_report, mean_predictor
    from .predict import Regressor
    from .train import load_split

    torch.set_num_threads(threads)
    reg = Regressor.from_checkpoint(checkpoint)
    test = load_split(data, split)
    train = load_split(data, "train")
    pts, true = test["points"].numpy(), test["params"].double().numpy()
    rows = {"mean predictor": full_report(mean_predictor(train["params"].numpy(), len(true)), true, reg.preset,
                                          geometry_limit=geometry_limit, iou_limit=iou_limit)}
    rows["network"] = full_report(reg.predict(pts), true, reg.preset, geometry_limit=geometry_limit,
                                  iou_limit=iou_limit)
    if refine:
        rows["network + refine"] = full_report(reg.predict(pts, refine=True), true, reg.preset,
                                               geometry_limit=geometry_limit, iou_limit=iou_limit)
    print(format_table(rows))
    if out:
        out.write_text(json.dumps({"checkpoint": str(checkpoint), "data": str(data), "split": split,
                                   "reports": rows}, indent=1) + "\n")


@app.command("predict")
def predict_cmd(
    cloud: Path = typer.Argument(..., help="point cloud (.ply, .xyz, .npy), in the supershape's frame"),
    checkpoint: Optional[Path] = typer.Option(None, help="checkpoint; default: the shipped weights"),
    refine: bool = typer.Option(False, help="geometric refinement over several (m, M) pairs"),
    png: Optional[Path] = typer.Option(None, help="picture: input points (red) vs predicted surface (green)"),
    threads: int = typer.Option(2),
):
    """Predict the 10 supershape parameters of one cloud."""
    import torch

    from .params import PARAM_NAMES
    from .predict import Regressor, load_default

    torch.set_num_threads(threads)
    pts = _read_points(cloud)
    reg = Regressor.from_checkpoint(checkpoint) if checkpoint else load_default()
    p = reg.predict(pts, refine=refine)
    print(json.dumps({k: round(float(v), 6) for k, v in zip(PARAM_NAMES, p)}))
    if png:
        plot_prediction(pts, p, png)


@app.command("export-weights")
def export_weights(
    checkpoint: Path = typer.Option(..., help="training checkpoint (best.pt)"),
    out: Path = typer.Option(..., "--out", help="e.g. regpn/weights/default.pt"),
    report: Optional[Path] = typer.Option(None, help="evaluation JSON to embed in the .json beside the weights"),
    half: bool = typer.Option(True, help="store float16 weights (loaded back as float32)"),
):
    """Strip a checkpoint to what inference needs (model name, config, weights) and write <out> + <out>.json."""
    from .weights_io import export_checkpoint

    meta = export_checkpoint(checkpoint, out, report=report, half=half)
    console.print(f"wrote {out} ({out.stat().st_size / 1e6:.2f} MB) and {out.with_suffix('.json')}: "
                  f"{meta['model']}, trained {meta['train_seconds']:.0f} s")


def _read_points(path: Path):
    import numpy as np

    if not path.is_file():
        raise typer.BadParameter(f"file not found: {path}")
    if path.suffix == ".npy":
        return np.load(path)[:, :3]
    import open3d as o3d

    pc = o3d.io.read_point_cloud(str(path))
    pts = np.asarray(pc.points)
    if len(pts) == 0:
        raise typer.BadParameter(f"no points read from {path}")
    return pts


def plot_prediction(points, params, path: Path) -> None:
    """Input points (red) against the predicted surface (green), as in the paper's Fig. 8."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from . import supershape as ss

    v, f = ss.mesh(params, 64, 32)
    fig = plt.figure(figsize=(9, 4.5))
    for k, (el, az) in enumerate([(20, 30), (20, 120)]):
        ax = fig.add_subplot(1, 2, k + 1, projection="3d")
        ax.plot_trisurf(v[:, 0], v[:, 1], v[:, 2], triangles=f, color=(0.2, 0.8, 0.2, 0.35), linewidth=0)
        ax.scatter(points[:, 0], points[:, 1], points[:, 2], s=2, c="red")
        lim = np.abs(np.concatenate([v, points])).max()
        ax.set_xlim(-lim, lim); ax.set_ylim(-lim, lim); ax.set_zlim(-lim, lim)
        ax.view_init(el, az)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def main() -> None:
    from .train import TrainingInterrupted

    try:
        app()
    except (FileNotFoundError, ValueError) as exc:
        console.print(f"[red]error:[/red] {exc}")
        sys.exit(2)
    except TrainingInterrupted as exc:  # says where the resumable checkpoint is
        console.print(f"interrupted: {exc}")
        sys.exit(130)


if __name__ == "__main__":  # pragma: no cover
    main()
