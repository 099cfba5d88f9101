"""Recipes of the shipped weights: the data sets to make, the training run and the export, as plain data.

``regpn ship --recipe NAME`` (:mod:`regpn.ship`) follows one from nothing to ``regpn/weights/NAME.safetensors``.
A recipe names every setting the run used, so the weights' metadata (which embeds the resolved recipe)
says how to make them again:

* ``datasets``: name -> ``regpn make-dataset`` settings: ``train``, ``test``, ``val_fraction``, ``seed``,
  ``ply`` and :class:`regpn.synth.SynthConfig` fields (``preset``, ``points``, ``pool``; the ones not given at
  their defaults: clean, area-uniform surface points), made under ``WORK/data/NAME``;
* ``train``: :class:`regpn.train.TrainConfig` fields, with ``data`` / ``extra_data`` naming data sets of
  the recipe; run in ``WORK/runs/RECIPE``;
* ``profile_head`` (optional): :class:`regpn.train.ProfileHeadConfig` fields of the meridian-profile head of M,
  trained on the best checkpoint with the training data and augmentation above;
* ``export``: ``half`` (float16 storage); ``version``: the semantic version the exported weights carry.

``default`` is the paper-preset regressor (60-minute budget from scratch: the backbone's 3,600 s of training
steps, of which the shipped backbone's best checkpoint used 3,293 s, then 290 s for the meridian-profile head of M;
the paper split + 2 x 24,000 extra objects with 1,536-point pools, scan-like augmentation on half the objects,
random y / z flips, the encoder folding y and z);
``industrial`` the industrial-preset one (900 s budget, augmentation on 60 % of the objects); ``parts`` the
regressor of csgfit's free-form bodies (the ``parts`` preset: polygons, stars, toothed discs with m up to 24,
rounded sections, seen turned about z and at per-axis extent 1; 1,200 s budget).
"""
from __future__ import annotations

import copy
from dataclasses import asdict, fields

__all__ = ["RECIPES", "get_recipe", "resolve_recipe"]

_PAPER_EXTRA = {"preset": "paper", "train": 24000, "test": 0, "points": 512, "pool": 1536, "val_fraction": 0.0,
                "ply": False}
_AUGMENT = {"p_each": 0.4, "noise": 0.02, "partial": 0.35, "outliers": 0.05, "nonuniform": 2.0}
# what both shipped runs share: the half-width regpn_plus, Adam 1e-3 (cosine over the time budget), 2 threads
_RUN = {"model": "regpn_plus", "model_kwargs": {}, "epochs": 40, "batch": 32, "lr": 1e-3, "weight_decay": 0.0,
        "threads": 2, "points": 512}

RECIPES: dict[str, dict] = {
    "default": {
        # 1.1.0: the same recipe on the faster set-abstraction index ops (numpy FPS, GEMM ball query): ~11 % more
        # steps in the budget. 1.2.0: the encoder folds y and z (|y|, |z|: exact symmetries of the paper preset),
        # so its 512 points cover a quarter of the surface four times as densely (15-minute probe, same seed and
        # data: validation symmetry 0.892 -> 0.906, fresh partial-view clouds 0.830 -> 0.889)
        "version": "1.3.0",
        "datasets": {
            # the Table III split (benchmarks/table3.py makes the same one), with pools for the augmentation
            "paper": {"preset": "paper", "train": 9300, "test": 2300, "points": 512, "pool": 1536,
                      "val_fraction": 0.1, "seed": 0, "ply": True},
            # extra training objects; seeds 1 and 2 are disjoint from the test seed streams
            "paper_extra": {**_PAPER_EXTRA, "seed": 1},
            "paper_extra2": {**_PAPER_EXTRA, "seed": 2},
        },
        "train": {**_RUN, "model_kwargs": {"fold": "yz"}, "data": "paper",
                  "extra_data": ["paper_extra", "paper_extra2"], "seed": 4,
                  "time_budget": 3600.0, "augment": {"clean": 0.5, **_AUGMENT, "flips": True}},
        # 1.3.0: M from the meridian profile under the backbone's section (regpn.profile): a head trained on the
        # backbone's outputs for one augmented draw of every training object, 290 s for profiles and fit (the
        # head's size chosen on fresh clouds of a seed no data set uses: the widest of those tried did best)
        "profile_head": {"bins": 32, "hidden": [256, 256, 128], "backbone": False, "views": 1, "epochs": 60,
                         "batch": 1024, "lr": 2e-3, "seed": 0, "time_budget": 290.0},
        "export": {"half": True},
    },
    "parts": {
        "version": "1.1.0",
        "datasets": {
            # part bodies in csgfit's body frame: turned about z at random, per-axis extent 1
            "parts": {"preset": "parts", "train": 20000, "test": 1000, "points": 512, "pool": 1536,
                      "val_fraction": 0.05, "seed": 0, "ply": False, "spin": True, "box_normalize": True},
        },
        # no geometric term: its radial residual assumes the canonical phase and extent
        "train": {**_RUN, "model_kwargs": {"geo_weight": 0.0}, "data": "parts", "extra_data": [], "seed": 0,
                  "time_budget": 1200.0, "augment": {"clean": 0.4, **_AUGMENT, "flips": True}},
        "export": {"half": True},
    },
    "industrial": {
        "version": "1.0.0",
        "datasets": {
            "industrial": {"preset": "industrial", "train": 9300, "test": 500, "points": 512, "pool": 1536,
                           "val_fraction": 0.1, "seed": 0, "ply": False},
        },
        "train": {**_RUN, "data": "industrial", "extra_data": [], "seed": 0, "time_budget": 900.0,
                  "augment": {"clean": 0.4, **_AUGMENT, "flips": False}},
        "export": {"half": True},
    },
}

_SPLIT_KEYS = {"train", "test", "val_fraction", "seed", "ply"}
#: Smallest object count of a scaled data set split (a validation split still gets objects).
MIN_OBJECTS = 10


def get_recipe(name: str) -> dict:
    """A copy of the named recipe. Raises ValueError for an unknown name."""
    if name not in RECIPES:
        raise ValueError(f"unknown recipe {name!r}; known: {', '.join(sorted(RECIPES))}")
    return copy.deepcopy(RECIPES[name])


def resolve_recipe(name: str, *, scale: float = 1.0) -> dict:
    """The named recipe checked and with every setting spelled out (what the weights' metadata records).

    ``scale`` (0 < scale <= 1) shrinks it for a quick end-to-end run: object counts (at least
    :data:`MIN_OBJECTS` where not 0), the time budget and the epochs (at least 1) are multiplied by it.
    Adds ``name`` and ``scale``; each data set is ``config`` (every :class:`regpn.synth.SynthConfig` field)
    + ``train``, ``test``, ``val_fraction``, ``seed``, ``ply``.
    """
    from .augment import AugmentConfig
    from .synth import SynthConfig
    from .train import TrainConfig

    if not 0.0 < scale <= 1.0:
        raise ValueError(f"scale must be in (0, 1], got {scale}")
    r = get_recipe(name)
    unknown = set(r) - {"version", "datasets", "train", "export", "profile_head"}
    if unknown:
        raise ValueError(f"recipe {name!r}: unknown keys {sorted(unknown)}")
    datasets = {}
    synth_keys = {f.name for f in fields(SynthConfig)}
    for ds_name, spec in r["datasets"].items():
        bad = (_SPLIT_KEYS - set(spec)) | (set(spec) - _SPLIT_KEYS - synth_keys)
        if bad:
            raise ValueError(f"recipe {name!r} data set {ds_name!r}: missing or unknown keys {sorted(bad)}")
        cfg = SynthConfig(**{k: v for k, v in spec.items() if k in synth_keys})
        datasets[ds_name] = {"config": _plain(asdict(cfg)), "train": _scaled(spec["train"], scale),
                             "test": _scaled(spec["test"], scale), "val_fraction": spec["val_fraction"],
                             "seed": spec["seed"], "ply": spec["ply"]}
    t = dict(r["train"])
    for ds_name in [t["data"], *t["extra_data"]]:
        if ds_name not in datasets:
            raise ValueError(f"recipe {name!r}: training names data set {ds_name!r}, not in its datasets")
    allowed = {f.name for f in fields(TrainConfig)} - {"out", "resume", "init", "max_train"}
    if set(t) - allowed:
        raise ValueError(f"recipe {name!r}: unknown train keys {sorted(set(t) - allowed)}")
    if t.get("augment") is not None:
        t["augment"] = asdict(AugmentConfig(**t["augment"]))
    if scale != 1.0:
        t["epochs"] = max(1, round(t["epochs"] * scale))
        if t.get("time_budget") is not None:
            t["time_budget"] = t["time_budget"] * scale
    out = {"name": name, "version": r["version"], "scale": scale, "datasets": datasets, "train": t,
           "export": dict(r["export"])}
    if r.get("profile_head") is not None:
        from .train_profile import ProfileHeadConfig

        head = asdict(ProfileHeadConfig(**r["profile_head"]))
        if scale != 1.0:
            head["epochs"] = max(1, round(head["epochs"] * scale))
            if head.get("time_budget") is not None:
                head["time_budget"] = head["time_budget"] * scale
        out["profile_head"] = head
    return out


def _scaled(n: int, scale: float) -> int:
    return n if scale == 1.0 or n == 0 else max(MIN_OBJECTS, round(n * scale))


def _plain(d: dict) -> dict:
    """JSON-shaped copy (tuples as lists), as the metadata stores it."""
    return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}
