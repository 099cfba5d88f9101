"""Training the meridian-profile head of M (``regpn_plus`` with ``profile_bins``) on a trained backbone.

The backbone's own section prediction gives each training cloud's meridian profile, as at use; a small MLP
learns M's class from it (optionally with the backbone's M probabilities), the backbone's weights fixed.
"""
from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from .augment import AugmentConfig, augment_batch
from .checkpoint import load_checkpoint, save_checkpoint
from .fileio import write_json
from .models import build_model, model_from_checkpoint
from .threads import thread_limit
from .train import batch_points, load_split

__all__ = ["ProfileHeadConfig", "train_profile_head"]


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

    Writes ``OUT/profile.safetensors`` (the whole model: backbone + head, config with ``profile_bins``;
    train_seconds is the backbone's plus the head's) and ``OUT/profile_summary.json``. Returns the summary.
    """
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
    Mi, mi = IDX["M"], IDX["m"]

    with thread_limit(cfg.threads):
        torch.manual_seed(cfg.seed)
        reg = Regressor(model, preset_name, n_points=cfg.points, threads=cfg.threads)
        train_sets = [load_split(data, "train")] + [load_split(d, "train") for d in extra_data or []]
        val = load_split(data, "val")
        P, Y, Pv, pred_v = _profile_set(reg, train_sets, val, cfg, AugmentConfig.from_dict(augment),
                                        show_progress)
        feature_seconds = time.perf_counter() - t_start
        true_v = val["params"].double().numpy()
        t_fit = time.perf_counter()
        fit_budget = None if cfg.time_budget is None else max(cfg.time_budget - feature_seconds, 1e-3)
        head, history, pred_M = _fit_head(P, Y, Pv, val["params"][:, Mi].float(), true_v[:, Mi], model.support_M,
                                          get_preset(preset_name).n_symmetry, cfg, fit_budget)
        fit_seconds = time.perf_counter() - t_fit
    m_ok = pred_v[:, mi] == true_v[:, mi]
    backbone_M = pred_v[:, Mi] == true_v[:, Mi]
    head_M = pred_M == true_v[:, Mi]
    head_seconds = time.perf_counter() - t_start
    summary = {"backbone": str(backbone), "config": asdict(cfg), "augment": augment,
               "train_clouds": int(len(P)), "val_clouds": int(len(Pv)),
               "feature_seconds": feature_seconds, "fit_seconds": fit_seconds, "head_seconds": head_seconds,
               "val_backbone_M_acc": float(backbone_M.mean()),
               "val_backbone_symmetry_acc": float((m_ok & backbone_M).mean()),
               "val_head_M_acc": float(head_M.mean()), "val_head_symmetry_acc": float((m_ok & head_M).mean()),
               "history": history}
    _save_with_head(ck, head, cfg, preset_name, summary, head_seconds, out / "profile.safetensors")
    write_json(out / "profile_summary.json", summary, indent=2)
    return summary


def _profile_set(reg, train_sets: list[dict], val: dict, cfg: ProfileHeadConfig, aug: AugmentConfig | None,
                 show_progress: bool):
    """The head's training inputs and M labels (``cfg.views`` seeded draws of every training object), its
    clean validation inputs, and the backbone's parameters for those.

    Shapes: -> P (T, F) float32, Y (T,) float32, Pv (V, F) float32 tensors; pred_v (V, 10) float64
    """
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from .params import IDX

    Mi = IDX["M"]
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
    P = torch.from_numpy(np.concatenate(feats))
    Y = torch.from_numpy(np.concatenate(labels)).float()
    return P, Y, torch.from_numpy(feat_v), pred_v


def _fit_head(P, Y, Pv, Yv, true_M, support, n_classes: int, cfg: ProfileHeadConfig, fit_budget: float | None):
    """The profile head trained on (P, Y): Adam, cosine over the steps or the time budget, cross-entropy over
    the supported M classes; validated each epoch on (Pv, Yv). Returns the head, its history and the last
    epoch's M predictions of the validation clouds."""
    from .losses import mask_logits, symmetry_cross_entropy
    from .models.regpn_plus import ProfileHead

    head = ProfileHead(cfg.bins, cfg.hidden, n_classes, n_classes if cfg.backbone else 0)
    head.mu.copy_(P.mean(0))
    head.sd.copy_(P.std(0).clamp_min(1e-6))
    opt = torch.optim.Adam(head.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    steps_per_epoch = max(1, len(P) // cfg.batch)
    total = cfg.epochs * steps_per_epoch
    gen = torch.Generator().manual_seed(cfg.seed)
    history, step = [], 0
    t_fit = time.perf_counter()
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
                        "val_M_acc": float((pred_M == true_M).mean())})
        if fit_budget is not None and time.perf_counter() - t_fit >= fit_budget:
            break
    return head, history, pred_M


def _save_with_head(ck: dict, head, cfg: ProfileHeadConfig, preset_name: str, summary: dict, head_seconds: float,
                    path: Path) -> None:
    """The backbone of ``ck`` with the trained head, as one ``regpn_plus`` checkpoint (its training record:
    the backbone's, train_seconds plus the head's)."""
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
                    path)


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
