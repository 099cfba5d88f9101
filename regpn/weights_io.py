"""Shipping weights: strip a training checkpoint to model name + config + (half precision) state dict."""
from __future__ import annotations

import json
import os
from pathlib import Path

import torch


def export_checkpoint(checkpoint: str | Path, out: str | Path, *, report: str | Path | None = None,
                      half: bool = True) -> dict:
    """Write ``out`` (.pt) and ``out`` with suffix .json (model, config, data preset, seed, training time,
    evaluation metrics). Returns the JSON metadata."""
    checkpoint, out = Path(checkpoint), Path(out)
    ck = torch.load(checkpoint, map_location="cpu", weights_only=False)
    state = {k: (v.half() if half and v.is_floating_point() else v) for k, v in ck["state_dict"].items()}
    slim = {"model": ck["model"], "config": ck["config"], "preset": ck.get("preset", "paper"), "state_dict": state}
    run_dir = checkpoint.parent
    cfg = json.loads((run_dir / "config.json").read_text()) if (run_dir / "config.json").is_file() else {}
    meta = {"model": ck["model"], "config": ck["config"], "preset": slim["preset"],
            "data": cfg.get("data"), "seed": cfg.get("seed"), "epoch": ck.get("epoch", -1) + 1,
            "steps": ck.get("step"), "train_seconds": ck.get("train_seconds"),
            "train_config": {k: cfg.get(k) for k in ("epochs", "batch", "lr", "threads", "time_budget", "extra_data",
                                                      "augment")},
            "storage": "float16" if half else "float32", "source_checkpoint": checkpoint.name}
    # fine-tuned: follow the chain of --init parents and count their training time too
    chain, total, parent_cfg, seen = [], meta["train_seconds"] or 0.0, cfg, set()
    while parent_cfg.get("init") and parent_cfg["init"] not in seen:
        seen.add(parent_cfg["init"])
        path = Path(parent_cfg["init"])
        parent = torch.load(path, map_location="cpu", weights_only=False)
        chain.append({"checkpoint": str(path), "train_seconds": parent.get("train_seconds"),
                      "steps": parent.get("step")})
        total += parent.get("train_seconds") or 0.0
        pc = path.parent / "config.json"
        parent_cfg = json.loads(pc.read_text()) if pc.is_file() else {}
    if chain:
        meta["init_from"] = chain  # nearest parent first
    meta["total_train_seconds"] = total
    if report:
        meta["evaluation"] = json.loads(Path(report).read_text())
    tmp = out.with_suffix(".pt.tmp")
    torch.save(slim, tmp)
    os.replace(tmp, out)
    out.with_suffix(".json").write_text(json.dumps(meta, indent=1) + "\n")
    return meta
