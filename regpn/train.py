"""Training loop for the supershape regressors (any model of the registry).

``regpn train --model NAME --data DIR --epochs E --batch B --lr LR --seed S --threads T --out RUN_DIR``

* progress bar with loss and ETA, validation each epoch, ``last.safetensors`` each epoch (``--resume`` continues it),
  ``best.safetensors`` (lowest validation loss), ``curves.png``, ``config.json``, ``history.json``;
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
from .checkpoint import MODEL_KEYS, load_checkpoint, save_checkpoint
from .errors import CheckpointError, TrainingInterrupted
from .fileio import atomic_write, write_json
from .models import build_model, model_from_checkpoint
from .threads import thread_limit

#: What last.safetensors holds besides the model (``--resume`` needs all of it).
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

    run = _Run(cfg, distributed)
    interrupt = _InterruptFlag(enabled=run.world == 1)
    prog = Progress(TextColumn("[bold]{task.description}"), BarColumn(), TextColumn("{task.fields[info]}"),
                    TimeElapsedColumn(), TimeRemainingColumn(), disable=not show_progress or run.rank != 0)
    with prog, interrupt:
        task = prog.add_task(f"{cfg.model}", total=run.total_steps, completed=run.step, info="")
        for epoch in range(run.start_epoch, cfg.epochs):
            stop = run.train_epoch(epoch, lambda info: prog.update(task, completed=run.step, info=info), interrupt)
            run.end_epoch(epoch, prog.console.log)
            if stop:
                break
    return run.finish(distributed)


class _Run:
    """One training run of :func:`train`: its data, model, optimiser and counters, and the steps of an epoch.

    Resuming (``cfg.resume`` with ``OUT/last.safetensors``) restores everything an uninterrupted run would have
    at that point (weights, optimiser, epoch, step, history, clock, best loss, an interrupted epoch's draws).
    """

    def __init__(self, cfg: TrainConfig, distributed: bool):
        self.cfg = cfg
        self.rank, self.world = _dist_info()
        self.out = Path(cfg.out)
        if self.rank == 0:
            self.out.mkdir(parents=True, exist_ok=True)
        self._load_data()
        torch.manual_seed(cfg.seed)
        self.model = self._build_model()
        self.net = torch.nn.parallel.DistributedDataParallel(self.model) if distributed else self.model
        self.opt = torch.optim.Adam(self.model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
        self.n_train = len(self.train_data["params"])
        self.steps_per_epoch = max(1, self.n_train // cfg.batch)
        self.total_steps = cfg.epochs * self.steps_per_epoch
        self.history: list[dict] = []
        self.start_epoch, self.step, self.train_seconds, self.best = 0, 0, 0.0, math.inf
        self.ckpt_last = self.out / "last.safetensors"
        self.partial_epoch = None  # state of an epoch cut short by an interrupt (see TrainingInterrupted)
        self.last_record: dict = {}
        if cfg.resume and self.ckpt_last.is_file():
            self._resume()
        if self.rank == 0:
            write_json(self.out / "config.json", {
                **asdict(cfg), "preset": self.preset_name, "model_config": self.model.config,
                "n_parameters": sum(p.numel() for p in self.model.parameters()), "world_size": self.world}, indent=2)

    def _load_data(self) -> None:
        from .params import get_preset

        cfg = self.cfg
        self.train_data = load_split(cfg.data, "train", cfg.max_train)
        self.preset_name = json.loads((Path(cfg.data) / "meta.json").read_text())["config"]["preset"]
        for extra in cfg.extra_data:
            self.train_data = _concat_splits(self.train_data, load_split(extra, "train"), extra, self.preset_name)
        self.val_data = load_split(cfg.data, "val")
        self.augment = AugmentConfig.from_dict(cfg.augment)
        if self.augment is not None and "pool" not in self.train_data:
            raise ValueError("augmentation draws from each object's point pool: make the data set with --pool")
        self.preset = get_preset(self.preset_name)

    def _build_model(self):
        cfg = self.cfg
        model = build_model(cfg.model, preset=self.preset_name, **cfg.model_kwargs)
        if cfg.init:
            ck0 = load_checkpoint(cfg.init)
            if ck0["model"] != cfg.model:
                raise ValueError(f"--init checkpoint is a {ck0['model']} model, not {cfg.model}")
            model = model_from_checkpoint(ck0, cfg.init)
        return model

    def _resume(self) -> None:
        ck = load_checkpoint(self.ckpt_last, require=RESUME_KEYS)
        try:
            self.model.load_state_dict(ck["state_dict"])
            self.opt.load_state_dict(ck["optimizer"])
        except (RuntimeError, ValueError, KeyError) as exc:  # another model or config wrote it
            raise CheckpointError(self.ckpt_last, f"does not fit this run's {self.cfg.model} model "
                                                  f"({type(exc).__name__}: {exc})") from None
        self.start_epoch, self.step, self.history = ck["epoch"] + 1, ck["step"], ck["history"]
        # total_steps follows this call's --epochs: resuming with more epochs stretches the cosine
        # (keeping the old total would train the extra epochs at lr 0)
        self.train_seconds, self.best = ck["train_seconds"], ck["best"]
        self.partial_epoch = ck.get("partial_epoch")

    def lr_at(self, s: int) -> float:
        """Cosine over the run: over the steps, or over the wall-clock budget when one is given (the step
        rate on a shared machine is not stable enough to fit a step count to a budget)."""
        cfg = self.cfg
        frac = min(s, self.total_steps) / max(self.total_steps, 1)
        if cfg.time_budget is not None:
            frac = max(frac, min(1.0, self.train_seconds / cfg.time_budget))
        return cfg.lr * 0.5 * (1 + math.cos(math.pi * frac))

    def checkpoint(self, last_done_epoch: int) -> dict:
        """What last.safetensors holds (``--resume`` continues after ``last_done_epoch``)."""
        return {"model": self.cfg.model, "config": self.model.config, "preset": self.preset_name,
                "state_dict": self.model.state_dict(), "optimizer": self.opt.state_dict(), "epoch": last_done_epoch,
                "step": self.step, "history": self.history, "total_steps": self.total_steps,
                "train_seconds": self.train_seconds, "best": self.best, "train_config": asdict(self.cfg)}

    def train_epoch(self, epoch: int, progress, interrupt: _InterruptFlag) -> bool:
        """The training steps of ``epoch`` (the rest of it, when resuming an interrupted one); ``progress(info)``
        after each step. Returns True when the time budget ran out. Raises TrainingInterrupted on SIGINT, after
        the step in flight and a checkpoint from which ``--resume`` continues exactly."""
        cfg, rank, world = self.cfg, self.rank, self.world
        gen = torch.Generator().manual_seed(cfg.seed * 100003 + epoch)
        perm = torch.randperm(self.n_train, generator=gen)
        self.model.train()
        run_loss, run_n, first_batch = 0.0, 0, 0
        if self.partial_epoch is not None:  # continue the interrupted epoch where it stopped
            part, self.partial_epoch = self.partial_epoch, None
            gen.set_state(part["generator"])
            perm, first_batch, run_loss, run_n = part["perm"], part["next_batch"], part["run_loss"], part["run_n"]
        self.t_epoch = time.perf_counter()
        # the ranks share the permutation (each takes its shard of the global batch) but not the
        # augmentation draws; one process keeps drawing both from ``gen`` (its earlier runs' streams)
        aug_gen = gen if world == 1 else torch.Generator().manual_seed((cfg.seed * 100003 + epoch) * 1009 + rank)
        stop = False
        for b in range(first_batch, self.steps_per_epoch):
            if interrupt.requested:  # finish the step in flight, save everything, then stop
                if rank == 0:
                    save_checkpoint({**self.checkpoint(epoch - 1), "partial_epoch": {
                        "generator": gen.get_state(), "perm": perm, "next_batch": b,
                        "run_loss": run_loss, "run_n": run_n}}, self.ckpt_last)
                raise TrainingInterrupted(self.ckpt_last, epoch + 1, self.step)
            idx = perm[b * cfg.batch:(b + 1) * cfg.batch][rank::world]  # this rank's shard of the global batch
            run_loss += self._step(idx, aug_gen) * len(idx)
            run_n += len(idx)
            progress(f"ep {epoch + 1}/{cfg.epochs} loss {run_loss / max(run_n, 1):.4f}")
            if cfg.time_budget is not None and self.train_seconds >= cfg.time_budget:
                stop = True
                break
        self.epoch_loss = run_loss / max(run_n, 1)
        return stop

    def _step(self, idx: torch.Tensor, gen: torch.Generator) -> float:
        """One optimiser step on the objects ``idx``; returns its loss."""
        t0 = time.perf_counter()
        if self.augment is not None:  # corrupted input; the geometric loss sees the clean subset
            x, x_geo = augment_batch(self.train_data["pool"][idx], self.cfg.points, self.augment, gen)
        else:
            x = x_geo = batch_points(self.train_data, idx, self.cfg.points, gen)
        y = self.train_data["params"][idx]
        for g in self.opt.param_groups:
            g["lr"] = self.lr_at(self.step)
        loss, _ = self.model.loss(self.net(x), y, x_geo)
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        self.opt.step()
        self.step += 1
        self.train_seconds += time.perf_counter() - t0
        if self.world > 1:  # one clock for all ranks: the same learning rate and the same last step
            self.train_seconds = _max_over_ranks(self.train_seconds)
        return float(loss.detach())

    def end_epoch(self, epoch: int, log) -> None:
        """Validate, record the epoch, write last / best checkpoints, history and curves (rank 0)."""
        val = _validate(self.model, self.val_data, self.cfg, self.preset)
        rec = {"epoch": epoch + 1, "step": self.step, "train_loss": self.epoch_loss,
               "train_seconds": self.train_seconds, "epoch_seconds": time.perf_counter() - self.t_epoch,
               "lr": self.lr_at(self.step), **val}
        self.history.append(rec)
        is_best = val["val_loss"] < self.best
        self.best = min(self.best, val["val_loss"])
        if self.rank != 0:
            return
        ck = self.checkpoint(epoch)
        save_checkpoint(ck, self.ckpt_last)
        if is_best:
            save_checkpoint({k: ck[k] for k in ("model", "config", "preset", "state_dict", "epoch", "step",
                                                "history", "train_seconds")}, self.out / "best.safetensors")
        write_json(self.out / "history.json", self.history)
        plot_curves(self.history, self.out / "curves.png", title=self.cfg.model)
        log(f"epoch {epoch + 1}: train {rec['train_loss']:.4f} val {val['val_loss']:.4f} "
            f"sym {val['val_symmetry_acc']:.3f} strict {val['val_acc_strict']:.3f} ({rec['epoch_seconds']:.0f} s)")

    def finish(self, distributed: bool) -> dict:
        """The run's summary (``OUT/summary.json``), after the last epoch."""
        cfg, history = self.cfg, self.history
        summary = {"model": cfg.model, "epochs_run": len(history), "steps": self.step,
                   "train_seconds": self.train_seconds,
                   "samples_per_second": self.step * cfg.batch / max(self.train_seconds, 1e-9),
                   "best_val_loss": self.best, "final": history[-1] if history else None}
        if self.rank == 0:
            write_json(self.out / "summary.json", summary, indent=2)
        dump = os.environ.get("REGPN_DUMP_RANK_WEIGHTS")
        if dump:  # lets the DDP test compare the ranks' weights after training
            save_checkpoint(dict(self.model.state_dict()), Path(dump) / f"rank{self.rank}.safetensors")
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
