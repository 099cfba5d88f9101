"""Shipping weights: strip a training checkpoint to model name + config + (half precision) state dict + metadata."""
from __future__ import annotations

import json
from pathlib import Path

from .checkpoint import load_checkpoint, save_checkpoint
from .fileio import write_json

__all__ = ["export_checkpoint", "write_weights"]


def export_checkpoint(checkpoint: str | Path, out: str | Path, *, report: str | Path | None = None,
                      half: bool = True, meta: dict | None = None, relative_to: str | Path | None = None) -> dict:
    """Write ``out`` (.safetensors) and ``out`` with suffix .json (model, config, data preset, seed, training time,
    evaluation metrics), the same metadata in both. Returns the metadata.

    ``meta``: more entries (version, recipe, ...), added last. ``relative_to``: data and checkpoint paths
    under this folder are recorded relative to it (no machine paths in shipped files).
    """
    checkpoint, out = Path(checkpoint), Path(out)
    ck = load_checkpoint(checkpoint)
    state = {k: (v.half() if half and v.is_floating_point() else v) for k, v in ck["state_dict"].items()}
    run_dir = checkpoint.parent
    cfg = json.loads((run_dir / "config.json").read_text()) if (run_dir / "config.json").is_file() else {}

    def portable(p):
        return _relative(p, relative_to) if p is not None and relative_to is not None else p

    train_config = {k: cfg.get(k) for k in ("epochs", "batch", "lr", "threads", "time_budget", "extra_data",
                                            "augment")}
    train_config["extra_data"] = [portable(p) for p in train_config["extra_data"] or []]
    info = {"model": ck["model"], "config": ck["config"], "preset": ck.get("preset", "paper"),
            "data": portable(cfg.get("data")), "seed": cfg.get("seed"), "epoch": ck.get("epoch", -1) + 1,
            "steps": ck.get("step"), "train_seconds": ck.get("train_seconds"), "train_config": train_config,
            "storage": "float16" if half else "float32", "source_checkpoint": checkpoint.name}
    # fine-tuned: follow the chain of --init parents and count their training time too
    chain, total, parent_cfg, seen = [], info["train_seconds"] or 0.0, cfg, set()
    while parent_cfg.get("init") and parent_cfg["init"] not in seen:
        seen.add(parent_cfg["init"])
        path = Path(parent_cfg["init"])
        parent = load_checkpoint(path)
        chain.append({"checkpoint": portable(str(path)), "train_seconds": parent.get("train_seconds"),
                      "steps": parent.get("step")})
        total += parent.get("train_seconds") or 0.0
        pc = path.parent / "config.json"
        parent_cfg = json.loads(pc.read_text()) if pc.is_file() else {}
    if chain:
        info["init_from"] = chain  # nearest parent first
    if ck.get("profile_head") is not None:  # regpn.train.train_profile_head: its record (train_seconds has both)
        info["profile_head"] = ck["profile_head"]
    info["total_train_seconds"] = total
    if report:
        info["evaluation"] = json.loads(Path(report).read_text())
    info.update(meta or {})
    out.parent.mkdir(parents=True, exist_ok=True)
    write_weights(out, {"model": ck["model"], "config": ck["config"], "preset": info["preset"],
                        "state_dict": state}, info)
    return info


def write_weights(out: str | Path, weights: dict, meta: dict) -> None:
    """Shipped weights: ``out`` (.safetensors: ``weights`` + ``meta`` under the key "meta") and ``out`` with suffix
    .json (``meta``), both atomic; the weights are written first, so the .json never describes other weights."""
    out = Path(out)
    save_checkpoint({**weights, "meta": meta}, out)
    write_json(out.with_suffix(".json"), meta)


def _relative(path: str, root: str | Path) -> str:
    p, r = Path(path).resolve(), Path(root).resolve()
    return p.relative_to(r).as_posix() if p.is_relative_to(r) else str(path)
