"""``regpn`` command line: make-dataset, train, evaluate, predict, export-weights, ship.

Errors are one line on stderr, no traceback: a bad input or checkpoint (ValueError, including
:class:`regpn.errors.CheckpointError`; FileNotFoundError) exits 2, Ctrl-C exits 130 (during training
after saving a resumable checkpoint), usage errors exit 2 as click reports them.
"""
from __future__ import annotations

import functools
import json
import sys
from dataclasses import asdict
from pathlib import Path
from typing import NoReturn, Optional

import typer
from rich.console import Console
from rich.markup import escape

from .threads import thread_limit

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="Reg-PointNet++ supershape regression: synthetic data, training, evaluation, prediction.")
console = Console(stderr=True)


def command(name: str):
    """``app.command(name)``, with a Ctrl-C inside the command reported as one line and exit 130 (click
    would turn it into "Aborted!" and exit 1, or a silent exit 130, depending on its version)."""

    def register(fn):
        @functools.wraps(fn)
        def run(*args, **kwargs):
            try:
                return fn(*args, **kwargs)
            except KeyboardInterrupt:
                _exit("interrupted", 130)

        return app.command(name)(run)

    return register


@command("make-dataset")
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


@command("train")
def train_cmd(
    model: str = typer.Option("regpn_plus", help="model name from the registry"),
    data: Path = typer.Option(..., help="data set folder from make-dataset"),
    out: Path = typer.Option(..., "--out", help="run folder (checkpoints, curves.png, config.json)"),
    epochs: int = typer.Option(30), batch: int = typer.Option(32), lr: float = typer.Option(1e-3),
    weight_decay: float = typer.Option(0.0), seed: int = typer.Option(0),
    threads: int = typer.Option(2, help="torch threads (set explicitly: contention slows FPS loops)"),
    time_budget: Optional[float] = typer.Option(None, help="wall-clock training budget in seconds"),
    resume: bool = typer.Option(False, help="continue from OUT/last.safetensors"),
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


@command("evaluate")
def evaluate_cmd(
    checkpoint: Path = typer.Option(..., help="checkpoint (.safetensors)"),
    data: Path = typer.Option(..., help="data set folder"),
    split: str = typer.Option("test"),
    refine: bool = typer.Option(False, help="also evaluate with geometric refinement"),
    geometry_limit: int = typer.Option(500, help="objects used for cd (first N of the split)"),
    iou_limit: int = typer.Option(200, help="objects used for iou (first N)"),
    threads: int = typer.Option(2),
    out: Optional[Path] = typer.Option(None, help="write the JSON report here"),
):
    """Every regression metric (parameter errors and accuracies, cd, iou) for the model (and refined), beside
    the mean-predictor baseline."""
    from .evaluate import format_table
    from .fileio import write_json
    from .predict import Regressor

    with thread_limit(threads):
        rows = _evaluate(Regressor.from_checkpoint(checkpoint), data, split, refine, geometry_limit, iou_limit)
    print(format_table(rows))
    if out:
        write_json(out, {"checkpoint": str(checkpoint), "data": str(data), "split": split, "reports": rows})


def _evaluate(reg, data: Path, split: str, refine: bool, geometry_limit: int, iou_limit: int) -> dict:
    from .evaluate import full_report, mean_predictor
    from .train import load_split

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
    return rows


@command("predict")
def predict_cmd(
    cloud: Path = typer.Argument(..., help="point cloud (.ply, .xyz, .npy), in the supershape's frame"),
    checkpoint: Optional[Path] = typer.Option(None, help="checkpoint; default: the shipped weights"),
    refine: bool = typer.Option(False, help="geometric refinement over several (m, M) pairs"),
    png: Optional[Path] = typer.Option(None, help="picture: input points (red) vs predicted surface (green)"),
    threads: int = typer.Option(2),
):
    """Predict the 10 supershape parameters of one cloud."""
    from .params import PARAM_NAMES
    from .predict import Regressor, load_default

    pts = _read_points(cloud)
    with thread_limit(threads):
        reg = Regressor.from_checkpoint(checkpoint) if checkpoint else load_default()
        p = reg.predict(pts, refine=refine)
    print(json.dumps({k: round(float(v), 6) for k, v in zip(PARAM_NAMES, p)}))
    if png:
        plot_prediction(pts, p, png)


@command("export-weights")
def export_weights(
    checkpoint: Path = typer.Option(..., help="training checkpoint (best.safetensors)"),
    out: Path = typer.Option(..., "--out", help="e.g. regpn/weights/default.safetensors"),
    report: Optional[Path] = typer.Option(None, help="evaluation JSON to embed in the .json beside the weights"),
    half: bool = typer.Option(True, help="store float16 weights (loaded back as float32)"),
):
    """Strip a checkpoint to what inference needs (model name, config, weights) and write <out> + <out>.json."""
    from .weights_io import export_checkpoint

    meta = export_checkpoint(checkpoint, out, report=report, half=half)
    _report_export(out, meta)


@command("ship")
def ship_cmd(
    recipe: str = typer.Option("default", help="recipe name (regpn.recipes): default, industrial"),
    work_dir: Path = typer.Option(Path("."), help="folder for the data sets (WORK/data) and the run (WORK/runs)"),
    out_dir: Optional[Path] = typer.Option(None, help="where NAME.safetensors + NAME.json go; default: regpn/weights"),
    scale: float = typer.Option(1.0, help="shrink the recipe (objects, time budget, epochs), e.g. 0.001 for a "
                                          "seconds-long end-to-end check; needs --out-dir"),
    workers: int = typer.Option(2, help="data generation processes"),
    backbone: Optional[Path] = typer.Option(None, help="trained weights to keep as the backbone instead of "
                                                       "training it (the recipe's profile head is trained on them)"),
):
    """The shipped weights from nothing: make the recipe's missing data sets, train (a re-run resumes),
    train the recipe's profile head, export with version, date, commit and recipe metadata."""
    from .checkpoint import SUFFIX, WEIGHTS_DIR
    from .ship import ship

    meta = ship(recipe, work_dir=work_dir, out_dir=out_dir, scale=scale, workers=workers, backbone=backbone)
    _report_export((out_dir or WEIGHTS_DIR) / f"{meta['recipe']}{SUFFIX}", meta)


def _report_export(out: Path, meta: dict) -> None:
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
    from .fileio import atomic_write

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
    try:
        with atomic_write(path) as handle:
            fig.savefig(handle, format=path.suffix.lstrip(".").lower() or "png", dpi=90)
    finally:
        plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    """The ``regpn`` entry point: runs the command, turns failures into one line and an exit code."""
    from .errors import TrainingInterrupted

    try:
        app(args=argv)
    except TrainingInterrupted as exc:  # says where the resumable checkpoint is
        _exit(f"interrupted: {exc}", 130, error=False)
    except KeyboardInterrupt:  # outside a command (inside one: see `command`)
        _exit("interrupted", 130)
    except (FileNotFoundError, ValueError) as exc:
        _exit(str(exc), 2)


def _exit(message: str, code: int, *, error: bool = True) -> NoReturn:
    """One line on stderr (whitespace collapsed, never wrapped, no markup from the message), then exit."""
    line = escape(" ".join(message.split()))
    console.print(f"[red]error:[/red] {line}" if error else line, soft_wrap=True, highlight=False)
    sys.exit(code)


if __name__ == "__main__":  # pragma: no cover
    main()
