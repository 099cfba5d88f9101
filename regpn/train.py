"""Training loop for the supershape regressors (any model of the registry).

``regpn train --model NAME --data DIR --epochs E --batch B --lr LR --seed S --threads T --out RUN_DIR``

* progress bar with loss and ETA, validation each epoch, ``last.pt`` each epoch (``--resume`` continues it),
  ``best.pt`` (lowest validation loss), ``curves.png``, ``config.json``, ``history.json``;
* optional wall-clock budget (``--time-budget`` seconds of training steps): the cosine schedule then runs over
  the budget's elapsed fraction and training stops when it is spent (deterministic only without a budget);
* DistributedDataParallel when started by ``torchrun`` (``torchrun --nproc-per-node 2 -m regpn train ...``;
  gloo on CPU, NCCL on GPU): each rank takes its shard of every global batch; rank 0 writes the files;
* :func:`train_profile_head`: the meridian-profile head of M, trained on a trained backbone (``regpn ship``).

Checkpoints hold plain data only and are read weights-only (:mod:`regpn.checkpoint`); every file is written
atomically (:mod:`regpn.fileio`).
"""
from __future__ import annotations

import json
import math
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from .augment import AugmentConfig, augment_batch
from .checkpoint import MODEL_KEYS, load_checkpoint, model_from_checkpoint, save_checkpoint
from .errors import CheckpointError, TrainingInterrupted
from .fileio import atomic_write, write_json
from .models import build_model
from .threads import thread_limit

#: What last.pt holds besides the model (``--resume`` needs all of it).
RESUME_KEYS = (*MODEL_KEYS, "optimizer", "epoch", "step", "history", "train_seconds", "best")


@dataclass
class TrainConfig:
    model: str
    data: str
    out: str
    epochs: int = 30
    batch: int = 32
    lr: float = 1e-3
    weight_decay: float = 0.0
    seed: int = 0
    threads: int = 2
    points: int = 512
    time_budget: float | None = None   # seconds of training (excluding validation), None = no limit
    resume: bool = False
    max_train: int | None = None       # use only the first N training objects (tests, quick probes)
    init: str | None = None            # start from this checkpoint's weights (fine-tuning; new optimizer)
    model_kwargs: dict = field(default_factory=dict)
    extra_data: list[str] = field(default_factory=list)  # more data set folders whose train splits are added
    augment: dict | None = None        # regpn.augment.AugmentConfig fields; None = clean pool draws only


def load_split(data_dir: str | Path, split: str, limit: int | None = None) -> dict[str, torch.Tensor]:
    """Load ``{split}.npz`` written by regpn.synth. Returns tensors: points (N,P,3), params (N,10)[, pool]."""
    path = Path(data_dir) / f"{split}.npz"
    if not path.is_file():
        raise FileNotFoundError(f"data split not found: {path} (run `regpn make-dataset` first)")
    with np.load(path) as z:
        out = {k: torch.from_numpy(np.ascontiguousarray(z[k][:limit])) for k in z.files}
    out["params"] = out["params"].float()
    return out


def batch_points(data: dict[str, torch.Tensor], idx: torch.Tensor, n_points: int,
                 gen: torch.Generator | None) -> torch.Tensor:
    """Points of a batch: a fresh random subset of each object's pool when there is one (and gen is given).

    Shapes: idx (B,) -> (B, n_points, 3) float32.
    """
    if gen is not None and "pool" in data:
        pool = data["pool"][idx]
        sel = torch.rand(pool.shape[:2], generator=gen).argsort(dim=1)[:, :n_points]
        return torch.gather(pool, 1, sel[..., None].expand(-1, -1, 3)).float()
    return data["points"][idx, :n_points].float()


class _InterruptFlag:
    """While active, SIGINT sets ``requested`` instead of raising mid-step (main thread, single process);
    a second SIGINT raises at once."""

    def __init__(self, enabled: bool = True):
        import threading

        self.enabled = enabled and threading.current_thread() is threading.main_thread()
        self.requested = False
        self._old = None

    def __enter__(self):
        import signal

        if self.enabled:
            self._old = signal.signal(signal.SIGINT, self._handle)
        return self

    def _handle(self, signum, frame):
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True

    def __exit__(self, *exc):
        import signal

        if self.enabled and self._old is not None:
            signal.signal(signal.SIGINT, self._old)
        return False


def _concat_splits(a: dict, b: dict, where: str, preset: str) -> dict:
    meta = json.loads((Path(where) / "meta.json").read_text())
    if meta["config"]["preset"] != preset:
        raise ValueError(f"extra data {where} is preset {meta['config']['preset']!r}, not {preset!r}")
    keys = set(a) & set(b)
    if "pool" in a and "pool" in b and a["pool"].shape[1] != b["pool"].shape[1]:
        keys.discard("pool")
    return {k: torch.cat([a[k], b[k]]) for k in keys}


def _dist_info() -> tuple[int, int]:
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        return torch.distributed.get_rank(), torch.distributed.get_world_size()
    return 0, 1


def _max_over_ranks(value: float) -> float:
    t = torch.tensor([value], dtype=torch.float64)
    torch.distributed.all_reduce(t, op=torch.distributed.ReduceOp.MAX)
    return float(t)


def train(cfg: TrainConfig, *, show_progress: bool = True) -> dict:
    """Train one model with ``cfg.threads`` threads; returns the final summary (also ``OUT/summary.json``).

    Under ``torchrun`` (WORLD_SIZE > 1) it joins the process group, and leaves it at the end if it made it.
    """
    distributed = int(os.environ.get("WORLD_SIZE", "1")) > 1
    own_group = distributed and not torch.distributed.is_initialized()
    if own_group:
        torch.distributed.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
    try:
        with thread_limit(cfg.threads):
            return _train(cfg, show_progress, distributed)
    finally:
        if own_group:
            torch.distributed.destroy_process_group()


def _train(cfg: TrainConfig, show_progress: bool, distributed: bool) -> dict:
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    from .params import get_preset

    rank, world = _dist_info()
    out = Path(cfg.out)
    if rank == 0:
        out.mkdir(parents=True, exist_ok=True)

    train_data = load_split(cfg.data, "train", cfg.max_train)
    preset_name = json.loads((Path(cfg.data) / "meta.json").read_text())["config"]["preset"]
    for extra in cfg.extra_data:
        train_data = _concat_splits(train_data, load_split(extra, "train"), extra, preset_name)
    val_data = load_split(cfg.data, "val")
    augment = AugmentConfig.from_dict(cfg.augment)
    if augment is not None and "pool" not in train_data:
        raise ValueError("augmentation draws from each object's point pool: make the data set with --pool")
    preset = get_preset(preset_name)

    torch.manual_seed(cfg.seed)
    model = build_model(cfg.model, preset=preset_name, **cfg.model_kwargs)
    if cfg.init:
        ck0 = load_checkpoint(cfg.init)
        if ck0["model"] != cfg.model:
            raise ValueError(f"--init checkpoint is a {ck0['model']} model, not {cfg.model}")
        model = model_from_checkpoint(ck0, cfg.init)
    net = model
    if distributed:
        net = torch.nn.parallel.DistributedDataParallel(model)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    n_train = len(train_data["params"])
    steps_per_epoch = max(1, n_train // cfg.batch)
    total_steps = cfg.epochs * steps_per_epoch
    history: list[dict] = []
    start_epoch, step, train_seconds = 0, 0, 0.0
    best = math.inf
    ckpt_last = out / "last.pt"
    partial_epoch = None  # state of an epoch cut short by an interrupt (see TrainingInterrupted)
    if cfg.resume and ckpt_last.is_file():
        ck = load_checkpoint(ckpt_last, require=RESUME_KEYS)
        try:
            model.load_state_dict(ck["state_dict"])
            opt.load_state_dict(ck["optimizer"])
        except (RuntimeError, ValueError, KeyError) as exc:  # another model or config wrote it
            raise CheckpointError(ckpt_last, f"does not fit this run's {cfg.model} model "
                                             f"({type(exc).__name__}: {exc})") from None
        start_epoch, step, history = ck["epoch"] + 1, ck["step"], ck["history"]
        # total_steps follows this call's --epochs: resuming with more epochs stretches the cosine
        # (keeping the old total would train the extra epochs at lr 0)
        train_seconds, best = ck["train_seconds"], ck["best"]
        partial_epoch = ck.get("partial_epoch")
    if rank == 0:
        write_json(out / "config.json", {**asdict(cfg), "preset": preset_name, "model_config": model.config,
                                         "n_parameters": sum(p.numel() for p in model.parameters()),
                                         "world_size": world}, indent=2)

    def lr_at(s: int) -> float:
        # cosine over the run: over the steps, or over the wall-clock budget when one is given (the step
        # rate on a shared machine is not stable enough to fit a step count to a budget)
        frac = min(s, total_steps) / max(total_steps, 1)
        if cfg.time_budget is not None:
            frac = max(frac, min(1.0, train_seconds / cfg.time_budget))
        return cfg.lr * 0.5 * (1 + math.cos(math.pi * frac))

    def checkpoint(last_done_epoch: int) -> dict:
        """What last.pt holds (``--resume`` continues after ``last_done_epoch``)."""
        return {"model": cfg.model, "config": model.config, "preset": preset_name,
                "state_dict": model.state_dict(), "optimizer": opt.state_dict(), "epoch": last_done_epoch,
                "step": step, "history": history, "total_steps": total_steps,
                "train_seconds": train_seconds, "best": best, "train_config": asdict(cfg)}

    stop = False
    interrupt = _InterruptFlag(enabled=world == 1)
    prog = Progress(TextColumn("[bold]{task.description}"), BarColumn(), TextColumn("{task.fields[info]}"),
                    TimeElapsedColumn(), TimeRemainingColumn(), disable=not show_progress or rank != 0)
    with prog, interrupt:
        task = prog.add_task(f"{cfg.model}", total=total_steps, completed=step, info="")
        for epoch in range(start_epoch, cfg.epochs):
            gen = torch.Generator().manual_seed(cfg.seed * 100003 + epoch)
            perm = torch.randperm(n_train, generator=gen)
            model.train()
            run_loss, run_n, first_batch = 0.0, 0, 0
            if partial_epoch is not None:  # continue the interrupted epoch where it stopped
                gen.set_state(partial_epoch["generator"])
                perm, first_batch = partial_epoch["perm"], partial_epoch["next_batch"]
                run_loss, run_n = partial_epoch["run_loss"], partial_epoch["run_n"]
                partial_epoch = None
            t_epoch = time.perf_counter()
            # the ranks share the permutation (each takes its shard of the global batch) but not the
            # augmentation draws; one process keeps drawing both from ``gen`` (its earlier runs' streams)
            aug_gen = gen if world == 1 else torch.Generator().manual_seed(
                (cfg.seed * 100003 + epoch) * 1009 + rank)
            for b in range(first_batch, steps_per_epoch):
                if interrupt.requested:  # finish the step in flight, save everything, then stop
                    if rank == 0:
                        save_checkpoint({**checkpoint(epoch - 1), "partial_epoch": {
                            "generator": gen.get_state(), "perm": perm, "next_batch": b,
                            "run_loss": run_loss, "run_n": run_n}}, ckpt_last)
                    raise TrainingInterrupted(ckpt_last, epoch + 1, step)
                t0 = time.perf_counter()
                idx = perm[b * cfg.batch:(b + 1) * cfg.batch]
                idx = idx[rank::world]  # this rank's shard of the global batch
                if augment is not None:  # corrupted input; the geometric loss sees the clean subset
                    x, x_geo = augment_batch(train_data["pool"][idx], cfg.points, augment, aug_gen)
                else:
                    x = x_geo = batch_points(train_data, idx, cfg.points, aug_gen)
                y = train_data["params"][idx]
                for g in opt.param_groups:
                    g["lr"] = lr_at(step)
                outp = net(x)
                loss, parts = model.loss(outp, y, x_geo)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                step += 1
                train_seconds += time.perf_counter() - t0
                if world > 1:  # one clock for all ranks: the same learning rate and the same last step
                    train_seconds = _max_over_ranks(train_seconds)
                run_loss += float(loss.detach()) * len(idx); run_n += len(idx)
                prog.update(task, completed=step,
                            info=f"ep {epoch + 1}/{cfg.epochs} loss {run_loss / max(run_n, 1):.4f}")
                if cfg.time_budget is not None and train_seconds >= cfg.time_budget:
                    stop = True
                    break
            val = _validate(model, val_data, cfg, preset)
            rec = {"epoch": epoch + 1, "step": step, "train_loss": run_loss / max(run_n, 1),
                   "train_seconds": train_seconds, "epoch_seconds": time.perf_counter() - t_epoch,
                   "lr": lr_at(step), **val}
            history.append(rec)
            is_best = val["val_loss"] < best
            best = min(best, val["val_loss"])
            if rank == 0:
                ck = checkpoint(epoch)
                save_checkpoint(ck, ckpt_last)
                if is_best:
                    save_checkpoint({k: ck[k] for k in ("model", "config", "preset", "state_dict", "epoch",
                                                        "step", "history", "train_seconds")}, out / "best.pt")
                write_json(out / "history.json", history)
                plot_curves(history, out / "curves.png", title=cfg.model)
                prog.console.log(f"epoch {epoch + 1}: train {rec['train_loss']:.4f} val {val['val_loss']:.4f} "
                                 f"sym {val['val_symmetry_acc']:.3f} strict {val['val_acc_strict']:.3f} "
                                 f"({rec['epoch_seconds']:.0f} s)")
            if stop:
                break
    summary = {"model": cfg.model, "epochs_run": len(history), "steps": step, "train_seconds": train_seconds,
               "samples_per_second": step * cfg.batch / max(train_seconds, 1e-9), "best_val_loss": best,
               "final": history[-1] if history else None}
    if rank == 0:
        write_json(out / "summary.json", summary, indent=2)
    dump = os.environ.get("REGPN_DUMP_RANK_WEIGHTS")
    if dump:  # lets the DDP test compare the ranks' weights after training
        save_checkpoint(dict(model.state_dict()), Path(dump) / f"rank{rank}.pt")
    if distributed:
        torch.distributed.barrier()
    return summary


@torch.no_grad()
def _validate(model, data, cfg: TrainConfig, preset) -> dict:
    from .evaluate import param_metrics

    model.eval()
    losses, preds = [], []
    n = len(data["params"])
    for i in range(0, n, 256):
        idx = torch.arange(i, min(n, i + 256))
        x = batch_points(data, idx, cfg.points, None)
        out = model(x)
        loss, _ = model.loss(out, data["params"][idx], x)
        losses.append(float(loss) * len(idx))
        preds.append(model.decode(out).double().numpy())
    pm = param_metrics(np.concatenate(preds), data["params"].double().numpy(), preset)
    return {"val_loss": sum(losses) / n, "val_symmetry_acc": pm["symmetry_acc"], "val_acc_strict": pm["acc_strict"],
            "val_acc_loose": pm["acc_loose"]}


def plot_curves(history: list[dict], path: Path, title: str = "") -> None:
    """Train/validation loss and validation accuracies per epoch (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ep = [h["epoch"] for h in history]
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.6))
    ax[0].plot(ep, [h["train_loss"] for h in history], label="train")
    ax[0].plot(ep, [h["val_loss"] for h in history], label="validation")
    ax[0].set_xlabel("epoch"); ax[0].set_ylabel("loss"); ax[0].set_yscale("log"); ax[0].legend()
    for key, lab in (("val_symmetry_acc", "symmetry_acc"), ("val_acc_strict", "acc_strict"),
                     ("val_acc_loose", "acc_loose")):
        ax[1].plot(ep, [h[key] for h in history], label=lab)
    ax[1].set_xlabel("epoch"); ax[1].set_ylabel("validation accuracy"); ax[1].set_ylim(0, 1); ax[1].legend()
    fig.suptitle(title)
    fig.tight_layout()
    try:
        with atomic_write(path) as handle:
            fig.savefig(handle, format="png", dpi=90)
    finally:
        plt.close(fig)


if __name__ == "__main__":  # pragma: no cover - the old torchrun entry point
    import sys

    sys.exit("regpn.train is a library module: run `torchrun --nproc-per-node N -m regpn train ...` "
             "(or `regpn train ...`)")


# -- the meridian-profile head of M (regpn_plus profile_bins), trained on a trained backbone ---------------
@dataclass
class ProfileHeadConfig:
    """Settings of :func:`train_profile_head` (a recipe's ``profile_head`` entry)."""

    bins: int = 32
    hidden: list[int] = field(default_factory=lambda: [128, 128])
    backbone: bool = False      # the head also reads the backbone's M probabilities
    views: int = 2              # draws of each training object (augmented as the backbone's training)
    epochs: int = 30
    batch: int = 256
    lr: float = 1e-3
    weight_decay: float = 1e-4
    seed: int = 0
    threads: int = 2
    points: int = 512
    time_budget: float | None = None  # seconds for the whole head (profiles + fit): the fit gets what the
    #                                   profiles leave, the cosine runs over it, at least one epoch is run


def train_profile_head(backbone: str | Path, data: str | Path, out: str | Path, cfg: ProfileHeadConfig, *,
                       extra_data: list[str] | None = None, augment: dict | None = None,
                       show_progress: bool = True, checkpoint: dict | None = None) -> dict:
    """Train the meridian-profile head of M on a trained ``regpn_plus`` backbone (its other weights fixed).

    ``checkpoint``: the backbone file's contents when the caller has read them already.

    The training clouds are ``cfg.views`` draws of every object of the data sets' train splits (corrupted as
    ``augment`` says, seeded by ``cfg.seed`` and the view), each cloud's profile taken under the backbone's
    own section prediction, as at use; the head is then trained on those profiles (Adam, cosine, cross-entropy
    over the preset's M classes). Validation: the clean val split, M and symmetry accuracy of the backbone's
    M head and of the profile head (and per epoch the head's validation loss; the last epoch is kept).

    Writes ``OUT/profile.pt`` (the whole model: backbone + head, config with ``profile_bins``; train_seconds
    is the backbone's plus the head's) and ``OUT/profile_summary.json``. Returns the summary.
    """
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from .losses import mask_logits, symmetry_cross_entropy
    from .models.regpn_plus import ProfileHead
    from .params import IDX, get_preset
    from .predict import Regressor

    t_start = time.perf_counter()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    ck = load_checkpoint(backbone) if checkpoint is None else checkpoint
    if ck["model"] != "regpn_plus" or ck["config"].get("profile_bins"):
        raise ValueError(f"{backbone}: a regpn_plus backbone without a profile head is needed")
    model = model_from_checkpoint(ck, backbone).float()
    preset_name = ck.get("preset", ck["config"].get("preset", "paper"))
    preset = get_preset(preset_name)
    aug = AugmentConfig.from_dict(augment)
    Mi, mi = IDX["M"], IDX["m"]

    with thread_limit(cfg.threads):
        torch.manual_seed(cfg.seed)
        reg = Regressor(model, preset_name, n_points=cfg.points, threads=cfg.threads)
        train_sets = [load_split(data, "train")] + [load_split(d, "train") for d in extra_data or []]
        val = load_split(data, "val")
        n_total = sum(len(s["params"]) for s in train_sets) * cfg.views + len(val["params"])
        prog = Progress(TextColumn("[bold]{task.description}"), BarColumn(), TextColumn("{task.fields[info]}"),
                        TimeElapsedColumn(), disable=not show_progress)
        feats, labels = [], []
        with prog:
            task = prog.add_task("profiles", total=n_total, info="")
            for k, split in enumerate(train_sets):
                if aug is not None and "pool" not in split:
                    raise ValueError("augmentation draws from each object's point pool: make the data set with --pool")
                for v in range(cfg.views):
                    gen = torch.Generator().manual_seed((cfg.seed * 1009 + k) * 1009 + v)
                    n = len(split["params"])
                    for i in range(0, n, 1024):
                        idx = torch.arange(i, min(n, i + 1024))
                        if aug is not None:
                            x = augment_batch(split["pool"][idx], cfg.points, aug, gen)[0]
                        else:
                            x = batch_points(split, idx, cfg.points, gen)
                        feats.append(_profile_features(reg, x, cfg.bins, cfg.backbone)[0])
                        labels.append(split["params"][idx, Mi].numpy())
                        prog.update(task, advance=len(idx))
            xv = val["points"][:, :cfg.points].float()
            feat_v, pred_v = _profile_features(reg, xv, cfg.bins, cfg.backbone)
            prog.update(task, advance=len(xv))
        feature_seconds = time.perf_counter() - t_start
        P = torch.from_numpy(np.concatenate(feats))
        Y = torch.from_numpy(np.concatenate(labels)).float()
        Pv, Yv = torch.from_numpy(feat_v), val["params"][:, Mi].float()
        true_v = val["params"].double().numpy()

        C = preset.n_symmetry
        head = ProfileHead(cfg.bins, cfg.hidden, C, C if cfg.backbone else 0)
        head.mu.copy_(P.mean(0))
        head.sd.copy_(P.std(0).clamp_min(1e-6))
        support = model.support_M
        opt = torch.optim.Adam(head.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
        steps_per_epoch = max(1, len(P) // cfg.batch)
        total = cfg.epochs * steps_per_epoch
        gen = torch.Generator().manual_seed(cfg.seed)
        history, step = [], 0
        t_fit = time.perf_counter()
        fit_budget = None if cfg.time_budget is None else max(cfg.time_budget - feature_seconds, 1e-3)
        for epoch in range(cfg.epochs):
            head.train()
            perm = torch.randperm(len(P), generator=gen)
            run = 0.0
            for b in range(steps_per_epoch):
                j = perm[b * cfg.batch:(b + 1) * cfg.batch]
                frac = step / total
                if fit_budget is not None:
                    frac = max(frac, min(1.0, (time.perf_counter() - t_fit) / fit_budget))
                for g in opt.param_groups:
                    g["lr"] = cfg.lr * 0.5 * (1 + math.cos(math.pi * frac))
                loss = symmetry_cross_entropy(head(P[j]), Y[j], support)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                step += 1
                run += float(loss.detach())
            head.eval()
            with torch.no_grad():
                logits = head(Pv)
                val_loss = float(symmetry_cross_entropy(logits, Yv, support))
                pred_M = (mask_logits(logits, support).argmax(-1) + 1).double().numpy()
            history.append({"epoch": epoch + 1, "train_loss": run / steps_per_epoch, "val_loss": val_loss,
                            "val_M_acc": float((pred_M == true_v[:, Mi]).mean())})
            if fit_budget is not None and time.perf_counter() - t_fit >= fit_budget:
                break
        fit_seconds = time.perf_counter() - t_fit
    m_ok = pred_v[:, mi] == true_v[:, mi]
    backbone_M = pred_v[:, Mi] == true_v[:, Mi]
    head_M = pred_M == true_v[:, Mi]
    head_seconds = time.perf_counter() - t_start
    summary = {"backbone": str(backbone), "config": asdict(cfg), "augment": augment,
               "train_clouds": int(len(P)), "val_clouds": int(len(Pv)),
               "feature_seconds": feature_seconds, "fit_seconds": fit_seconds, "head_seconds": head_seconds,
               "val_backbone_M_acc": float(backbone_M.mean()), "val_backbone_symmetry_acc": float((m_ok & backbone_M).mean()),
               "val_head_M_acc": float(head_M.mean()), "val_head_symmetry_acc": float((m_ok & head_M).mean()),
               "history": history}
    full = build_model("regpn_plus", **{**ck["config"], "profile_bins": cfg.bins, "profile_hidden": cfg.hidden,
                                        "profile_backbone": cfg.backbone})
    state = {**{k: v.float() if v.is_floating_point() else v for k, v in ck["state_dict"].items()},
             **{f"profile_head.{k}": v for k, v in head.state_dict().items()}}
    full.load_state_dict(state)
    own = ck.get("meta") or {}  # shipped weights keep their training record there
    save_checkpoint({"model": "regpn_plus", "config": full.config, "preset": preset_name,
                     "state_dict": full.state_dict(), "epoch": ck.get("epoch", own.get("epoch", 0) - 1),
                     "step": ck.get("step", own.get("steps")), "history": ck.get("history", []),
                     "profile_head": {k: v for k, v in summary.items() if k not in ("history", "backbone")},
                     "train_seconds": float(ck.get("train_seconds", own.get("train_seconds")) or 0.0) + head_seconds},
                    out / "profile.pt")
    write_json(out / "profile_summary.json", summary, indent=2)
    return summary


def _profile_features(reg, x: torch.Tensor, bins: int, backbone: bool) -> tuple[np.ndarray, np.ndarray]:
    """The profile head's inputs for clouds under a backbone-only :class:`regpn.predict.Regressor`, in its
    chunks and threads, and the backbone's parameters.

    Shapes: x (B, N, 3) -> (B, bins [+ C]) float32, (B, 10) float64
    """
    from .losses import mask_logits
    from .predict import _map_threads
    from .profile import meridian_profile

    model = reg.model

    def run(xc: torch.Tensor):
        with torch.inference_mode():
            out = model(xc)
            pred = model.decode(out).double().numpy()
            f = meridian_profile(xc.numpy(), pred, bins)
            if backbone:
                f = np.concatenate([f, mask_logits(out["M_logits"], model.support_M).softmax(-1).numpy()], axis=1)
            return f.astype(np.float32), pred

    x = x.float().contiguous()
    chunks = [x[i:i + reg.chunk] for i in range(0, len(x), reg.chunk)]
    res = _map_threads(run, chunks, reg.threads or torch.get_num_threads())
    return np.concatenate([f for f, _ in res]), np.concatenate([p for _, p in res])
