"""``regpn ship --recipe NAME``: the shipped weights from nothing, following a recipe (:mod:`regpn.recipes`).

1. makes every data set of the recipe that is missing under ``WORK/data/`` (a data set folder is complete once
   its ``meta.json`` exists; one made with other settings is an error, never overwritten);
2. trains in ``WORK/runs/RECIPE`` (resumable: a second call continues from ``last.safetensors``; a finished run, one
   with ``summary.json``, is not trained again);
3. when the recipe has a ``profile_head``, trains the meridian-profile head of M on the best checkpoint
   (:func:`regpn.train.train_profile_head`, ``RUN/profile.safetensors``; again only when the backbone is newer);
4. exports the best checkpoint (or ``profile.safetensors``) to ``OUT/RECIPE.safetensors`` + ``OUT/RECIPE.json`` (default ``OUT``:
   the package's ``regpn/weights``) with metadata: version, date, git commit of the code, the recipe's name and
   resolved settings, the data sets' seeds, and the training record :func:`regpn.weights_io.export_checkpoint`
   keeps.

``backbone``: trained weights to take instead of step 2 (e.g. earlier shipped weights whose backbone the recipe
keeps); their metadata is recorded under ``backbone``.

A scaled recipe (``scale < 1``) works in data / run folders of its own (``NAME-x0.001``) and must be given
an ``out_dir``: it never replaces the shipped weights.
"""
from __future__ import annotations

import datetime
import json
import subprocess
from pathlib import Path

from .checkpoint import SUFFIX, WEIGHTS_DIR, load_checkpoint
from .recipes import resolve_recipe
from .errors import TrainingInterrupted
from .train import TrainConfig, train
from .train_profile import ProfileHeadConfig, train_profile_head
from .weights_io import export_checkpoint

__all__ = ["ship", "ensure_dataset", "code_commit"]


def ship(recipe: str, *, work_dir: str | Path = ".", out_dir: str | Path | None = None, scale: float = 1.0,
         workers: int = 2, show_progress: bool = True, backbone: str | Path | None = None) -> dict:
    """Make the data, train, export (see the module docstring). Returns the exported metadata."""
    r = resolve_recipe(recipe, scale=scale)
    work = Path(work_dir)
    out = Path(out_dir) if out_dir is not None else WEIGHTS_DIR
    if scale != 1.0 and out.resolve() == WEIGHTS_DIR:
        raise ValueError("a scaled recipe does not replace the shipped weights: give an output folder (--out-dir)")
    tag = "" if scale == 1.0 else f"-x{scale:g}"
    folders = {name: work / "data" / (name + tag) for name in r["datasets"]}
    for name, spec in r["datasets"].items():
        ensure_dataset(folders[name], spec, workers=workers, show_progress=show_progress)
    run = work / "runs" / (r["name"] + tag + ("-on-backbone" if backbone is not None else ""))
    t = r["train"]
    cfg = TrainConfig(**{**t, "data": str(folders[t["data"]]), "out": str(run),
                         "extra_data": [str(folders[n]) for n in t["extra_data"]],
                         "resume": (run / "last.safetensors").is_file()})
    meta = {"version": r["version"], "date": datetime.datetime.now(datetime.timezone.utc).date().isoformat(),
            "commit": code_commit(), "recipe": r["name"], "recipe_config": r,
            "data_seeds": {name: spec["seed"] for name, spec in r["datasets"].items()}}
    ck = None  # the backbone's checkpoint, when given: read once, for its record and for the head
    if backbone is None:
        _check_same_run(run, cfg)
        if not (run / "summary.json").is_file():
            try:
                train(cfg, show_progress=show_progress)
            except TrainingInterrupted as exc:
                raise TrainingInterrupted(exc.checkpoint, exc.epoch, exc.step,
                                          "run the same `regpn ship` command again to continue") from None
        source = run / "best.safetensors"
    else:
        source = Path(backbone)
        ck = load_checkpoint(source)
        own = ck.get("meta") or {}
        meta["backbone"] = _backbone_record(source, work, own)
        # the training record is the backbone's (this call trains the head only)
        meta.update({k: own[k] for k in ("data", "seed", "train_config") if k in own})
    if r.get("profile_head") is not None:
        head = run / "profile.safetensors"
        if not (run / "profile_summary.json").is_file() or not head.is_file() \
                or head.stat().st_mtime < source.stat().st_mtime:  # none yet, or the backbone changed since
            train_profile_head(source, cfg.data, run, ProfileHeadConfig(**r["profile_head"]),
                               extra_data=cfg.extra_data, augment=t.get("augment"), show_progress=show_progress,
                               checkpoint=ck)
        source = head
    out.mkdir(parents=True, exist_ok=True)
    return export_checkpoint(source, out / f"{r['name']}{SUFFIX}", half=r["export"]["half"], meta=meta,
                             relative_to=work)


def _backbone_record(path: Path, work: Path, own: dict) -> dict:
    """What the metadata says of weights taken as the backbone: their file and their own record ``own``."""
    keep = ("version", "date", "commit", "recipe", "epoch", "steps", "train_seconds", "total_train_seconds",
            "train_config")
    p = path.resolve()
    rel = p.relative_to(work.resolve()).as_posix() if p.is_relative_to(work.resolve()) else path.name
    return {"weights": rel, **{k: own[k] for k in keep if k in own}}


def ensure_dataset(folder: Path, spec: dict, *, workers: int = 2, show_progress: bool = True) -> bool:
    """Make the data set ``spec`` (a resolved recipe entry) in ``folder`` unless it is there already.

    Returns True when it was made. Raises ValueError when ``folder`` holds a data set made otherwise.
    """
    from .synth import SynthConfig, write_dataset

    want = {"config": spec["config"], "seed": spec["seed"], "sizes": _split_sizes(spec)}
    meta_path = folder / "meta.json"
    if meta_path.is_file():
        meta = json.loads(meta_path.read_text())
        have = {k: meta.get(k) for k in want}
        if have != want:
            raise ValueError(f"{folder} holds another data set ({_differences(have, want)}); "
                             "move it away or choose another --work-dir")
        return False
    cfg = SynthConfig(**{**spec["config"], "mesh_resolution": tuple(spec["config"]["mesh_resolution"])})
    write_dataset(folder, cfg, n_train=spec["train"], n_test=spec["test"], val_fraction=spec["val_fraction"],
                  seed=spec["seed"], workers=workers, write_ply=spec["ply"], show_progress=show_progress)
    return True


def code_commit() -> str:
    """Short git commit of the checkout this package runs from, or "unknown" outside a git checkout."""
    try:
        res = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=Path(__file__).resolve().parent,
                             capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return res.stdout.strip() if res.returncode == 0 and res.stdout.strip() else "unknown"


def _split_sizes(spec: dict) -> dict:
    n_val = int(round(spec["train"] * spec["val_fraction"]))  # as regpn.synth.write_dataset carves it
    return {"train": spec["train"] - n_val, "val": n_val, "test": spec["test"]}


def _check_same_run(run: Path, cfg: TrainConfig) -> None:
    """A run folder left by other settings would be resumed with the wrong state: refuse it."""
    path = run / "config.json"
    if not path.is_file():
        return
    old = json.loads(path.read_text())
    keys = [k for k in cfg.__dataclass_fields__ if k != "resume"]
    have, want = _same_paths({k: old.get(k) for k in keys}), _same_paths({k: getattr(cfg, k) for k in keys})
    if have != want:
        raise ValueError(f"{run} holds a run with other settings ({_differences(have, want)}); "
                         "move it away or choose another --work-dir")


def _same_paths(settings: dict) -> dict:
    """The folders as absolute paths: ``--work-dir .`` and its absolute spelling are the same run."""
    def absolute(p):
        return str(Path(p).resolve()) if isinstance(p, str) else p

    return {**settings, "data": absolute(settings["data"]), "out": absolute(settings["out"]),
            "extra_data": [absolute(p) for p in settings["extra_data"] or []]}


def _differences(have: dict, want: dict) -> str:
    return ", ".join(f"{k}: {have.get(k)!r} there, {want[k]!r} wanted" for k in want if have.get(k) != want[k])[:300]
