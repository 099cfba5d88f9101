"""Synthetic supershape data sets (the paper's: 512 points per object, ASCII PLY, 9300 train / 2300 test).

Layout written by :func:`write_dataset` under ``OUT``::

    meta.json                      generator config, seeds, counts, timings
    {train,val,test}.npz           cache read by training: points (N,P,3) float32 [+ pool (N,Q,3)],
                                   params (N,10) float64, family (N,) int16
    {train,val,test}/NNNNNN.ply    one ASCII PLY per object (x y z), as in the paper
    {train,val,test}/labels.csv    id + the 10 parameters

Every object has its own seed derived from (seed, split, index) with ``numpy.random.SeedSequence``, so the
files do not depend on the number of worker processes, and the splits use disjoint seed streams. Every file is
written atomically (:mod:`regpn.fileio`) and ``meta.json`` last: a folder with a ``meta.json`` is complete.
"""
from __future__ import annotations

import json
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from . import supershape as ss
from .fileio import atomic_write, write_json, write_text
from .params import PARAM_NAMES, get_preset
from .threads import thread_limit

SPLIT_CODES = {"train": 0, "val": 1, "test": 2}


@dataclass(frozen=True)
class SynthConfig:
    """Options of the generator. Noise and outlier sizes are fractions of the bounding-box diagonal / count."""

    preset: str = "paper"
    points: int = 512
    pool: int = 0                # extra points per training object for fresh re-sampling each epoch (0: none)
    noise: float = 0.0           # Gaussian sigma, fraction of the bbox diagonal
    outliers: float = 0.0        # fraction of points replaced by uniform outliers in the bbox
    partial: float = 0.0         # fraction of the surface removed behind a random plane
    nonuniform: float = 0.0      # density gradient strength (0: area-uniform)
    rotate: bool = False         # random rotation of each object
    scale: bool = False          # random uniform scale in [0.5, 2]
    spin: bool = False           # random turn about z (the phase of the m-fold section is not known at use)
    box_normalize: bool = False  # centre on the bounding box and divide each axis by its half-extent (the frame
    #                              csgfit's clusters are seen in: per-axis extent 1), after spin, before scale
    mesh_resolution: tuple[int, int] = field(default=(256, 128))

    def __post_init__(self):
        get_preset(self.preset)
        if self.points < 1:
            raise ValueError(f"points must be >= 1, got {self.points}")
        for name in ("noise", "outliers", "partial", "nonuniform"):
            v = getattr(self, name)
            if not (0.0 <= v < (1.0 if name in ("outliers", "partial") else 10.0)):
                raise ValueError(f"{name} out of range: {v}")


def object_rng(seed: int, split: str, index: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([int(seed), SPLIT_CODES[split], int(index)]))


def sample_params(cfg: SynthConfig, n: int, seed: int, split: str) -> tuple[np.ndarray, np.ndarray]:
    """Parameters of a whole split. Shapes: -> (n, 10), family (n,)."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), SPLIT_CODES[split], 1 << 30]))
    return get_preset(cfg.preset).sample(n, rng)


def make_object(params: np.ndarray, cfg: SynthConfig, rng: np.random.Generator) -> np.ndarray:
    """One cloud of ``cfg.points + cfg.pool`` points for one parameter vector, with the configured corruptions.

    Shapes: params (10,) -> (points + pool, 3) float64.
    """
    total = cfg.points + cfg.pool
    over = 1.0 + cfg.partial + (2.0 if cfg.nonuniform > 0 else 0.0)
    n_draw = int(np.ceil(total * over)) + 8
    pts = ss.sample_surface(params, n_draw, seed=int(rng.integers(2**31)),
                            n_theta=cfg.mesh_resolution[0], n_phi=cfg.mesh_resolution[1])
    diag = float(np.linalg.norm(pts.max(0) - pts.min(0)))
    keep = np.ones(len(pts), bool)
    if cfg.partial > 0:
        d = rng.normal(size=3); d /= np.linalg.norm(d)
        proj = pts @ d
        keep &= proj <= np.quantile(proj, 1.0 - cfg.partial)
    if cfg.nonuniform > 0:
        d = rng.normal(size=3); d /= np.linalg.norm(d)
        w = np.exp(cfg.nonuniform * (pts @ d) / max(diag, 1e-12) * 2.0)
        keep &= rng.random(len(pts)) < w / w.max()
    cand = np.nonzero(keep)[0]
    if len(cand) >= total:
        idx = rng.choice(cand, size=total, replace=False)
    else:  # not enough survivors: repeat some (seeded)
        idx = np.concatenate([rng.permutation(cand), rng.choice(cand, size=total - len(cand))])
    pts = pts[idx]
    if cfg.noise > 0:
        pts = pts + rng.normal(scale=cfg.noise * diag, size=pts.shape)
    if cfg.outliers > 0:
        k = int(round(cfg.outliers * len(pts)))
        lo, hi = pts.min(0), pts.max(0)
        pts[rng.choice(len(pts), size=k, replace=False)] = rng.uniform(lo, hi, size=(k, 3))
    if cfg.spin:
        t = rng.uniform(0.0, 2.0 * np.pi)
        c, sn = np.cos(t), np.sin(t)
        pts = pts @ np.array([[c, sn, 0.0], [-sn, c, 0.0], [0.0, 0.0, 1.0]])
    if cfg.box_normalize:
        lo, hi = pts.min(0), pts.max(0)
        pts = (pts - 0.5 * (lo + hi)) / np.maximum(0.5 * (hi - lo), 1e-12)
    if cfg.scale:
        pts = pts * rng.uniform(0.5, 2.0)
    if cfg.rotate:
        from scipy.spatial.transform import Rotation

        pts = pts @ Rotation.random(random_state=int(rng.integers(2**31))).as_matrix().T
    return pts


def generate_split(cfg: SynthConfig, n: int, seed: int, split: str, *, workers: int = 1,
                   progress=None) -> dict[str, np.ndarray]:
    """Generate one split in memory. Returns {"points" (n,P,3) f32, ["pool" (n,Q,3) f32,] "params", "family"}."""
    params, family = sample_params(cfg, n, seed, split)
    out = np.empty((n, cfg.points + cfg.pool, 3), dtype=np.float32)
    chunks = [(cfg, params[i:i + 64], seed, split, i) for i in range(0, n, 64)]
    if workers > 1 and n > 64:
        with ProcessPoolExecutor(max_workers=workers) as ex:
            for start, arr in ex.map(_chunk_worker, chunks):
                out[start:start + len(arr)] = arr
                if progress:
                    progress(len(arr))
    else:
        for c in chunks:
            start, arr = _chunk_worker(c)
            out[start:start + len(arr)] = arr
            if progress:
                progress(len(arr))
    res = {"points": out[:, :cfg.points], "params": params, "family": family.astype(np.int16)}
    if cfg.pool:
        res["pool"] = out
    return res


def _chunk_worker(args):
    cfg, params, seed, split, start = args
    with thread_limit(1, torch=False):  # one BLAS / OpenMP thread per worker process: the workers fill the cores
        arr = np.stack([make_object(p, cfg, object_rng(seed, split, start + i)) for i, p in enumerate(params)])
    return start, arr.astype(np.float32)


def write_ply_ascii(path: Path, points: np.ndarray) -> None:
    """ASCII PLY with x, y, z float properties (the paper's format)."""
    header = ("ply\nformat ascii 1.0\ncomment regpn synthetic supershape\n"
              f"element vertex {len(points)}\nproperty float x\nproperty float y\nproperty float z\nend_header\n")
    body = "\n".join(f"{x:.6f} {y:.6f} {z:.6f}" for x, y, z in np.asarray(points, dtype=np.float64))
    write_text(path, header + body + "\n")


def read_ply_ascii(path: Path) -> np.ndarray:
    """Read the x, y, z of an ASCII PLY written by :func:`write_ply_ascii`. Shapes: -> (N, 3)."""
    lines = Path(path).read_text().splitlines()
    end = lines.index("end_header")
    return np.array([[float(v) for v in ln.split()[:3]] for ln in lines[end + 1:] if ln.strip()])


def write_dataset(out: str | Path, cfg: SynthConfig, *, n_train: int, n_test: int, val_fraction: float = 0.1,
                  seed: int = 0, workers: int = 2, write_ply: bool = True, show_progress: bool = True) -> dict:
    """Generate train (minus a validation split carved from it), val and test; write caches, PLYs, labels."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    n_val = int(round(n_train * val_fraction))
    sizes = {"train": n_train - n_val, "val": n_val, "test": n_test}
    t0 = time.perf_counter()
    timings = {}
    with Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.completed}/{task.total}"),
                  TimeRemainingColumn(), disable=not show_progress) as prog:
        for split, n in sizes.items():
            if n == 0:
                continue
            task = prog.add_task(f"{cfg.preset}:{split}", total=n)
            ts = time.perf_counter()
            split_cfg = cfg if split == "train" else SynthConfig(**{**asdict(cfg), "pool": 0})
            data = generate_split(split_cfg, n, seed, split, workers=workers,
                                  progress=lambda k, t=task: prog.advance(t, k))
            with atomic_write(out / f"{split}.npz") as handle:
                np.savez(handle, **data)
            if write_ply:
                d = out / split
                d.mkdir(exist_ok=True)
                for i, pts in enumerate(data["points"]):
                    write_ply_ascii(d / f"{i:06d}.ply", pts)
                lab = ["id," + ",".join(PARAM_NAMES)] + [
                    f"{i:06d}," + ",".join(f"{v:.6g}" for v in p) for i, p in enumerate(data["params"])]
                write_text(d / "labels.csv", "\n".join(lab) + "\n")
            timings[split] = time.perf_counter() - ts
    meta = {"generator": "regpn.synth", "config": asdict(cfg), "seed": seed, "sizes": sizes,
            "seconds": time.perf_counter() - t0, "split_seconds": timings, "workers": workers,
            "seed_streams": "SeedSequence([seed, split_code, index]); split codes " + json.dumps(SPLIT_CODES)}
    write_json(out / "meta.json", meta, indent=2)
    return meta
