"""The torch regressor interface: ``regpn.load_default().predict(clouds)`` (training, evaluation, benchmarks).

csgfit runs the same weights without torch (:mod:`regpn.numpy_model`, the same outputs to float32 rounding).
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch

from .checkpoint import checkpoint_meta, load_checkpoint, shipped_weights
from .clouds import prepare_clouds
from .errors import CheckpointError
from .losses import mask_logits
from .models import model_from_checkpoint
from .params import get_preset
from .refine import REFINE_POINTS, candidates_from_pairs, refine_and_select
from .threads import thread_limit


class Regressor:
    """A trained model + its preset, with batched prediction and optional geometric refinement.

    ``predict(clouds, refine=False)`` takes clouds (B, N, 3) in the frame of ``regpn.supershape.sample_surface``
    (other N are resampled to the model's point count with a seeded random subset / repetition) and returns
    raw parameters (B, 10), m and M exact integers for classifying models.
    """

    def __init__(self, model: torch.nn.Module, preset: str, *, n_points: int = 512, meta: dict | None = None,
                 threads: int | None = None, chunk: int = 32):
        from .models.layers import fold_batchnorm

        self.model = fold_batchnorm(model)  # eval-mode copy, BatchNorm folded into the linear layers
        self.preset = get_preset(preset)
        self.n_points = n_points
        self.meta = meta or {}
        self.threads = threads  # None: torch.get_num_threads() at predict time
        self.chunk = int(chunk)

    @classmethod
    def from_checkpoint(cls, path: str | Path) -> "Regressor":
        """A training checkpoint (``best.safetensors``) or exported weights (:mod:`regpn.checkpoint`).

        ``meta``: the metadata embedded in exported weights, else the .json beside the file, else {}.
        Raises FileNotFoundError when the file is missing, CheckpointError when it cannot be used.
        """
        path = Path(path)
        ck = load_checkpoint(path)
        model = model_from_checkpoint(ck, path)
        meta = checkpoint_meta(ck, path)
        preset = ck.get("preset", ck["config"].get("preset", "paper"))
        try:
            return cls(model, preset, meta=meta)
        except (KeyError, TypeError) as exc:  # an unknown or malformed preset name
            raise CheckpointError(path, exc.args[0] if exc.args else repr(preset)) from None

    def predict(self, clouds, refine: bool = False, *, batch_size: int = 256, topk: int = 3,
                refine_iters: int = 12, polish: int = 3, polish_iters: int = 18, seed: int = 0,
                return_residual: bool = False):
        """Shapes: clouds (B, N, 3) or (N, 3) -> (B, 10) [or (10,)]; with return_residual also (B,) rms.

        ``refine=True``: the ``topk`` x ``topk`` most probable (m, M) pairs, each refined ``refine_iters``
        Levenberg-Marquardt steps, the ``polish`` best continued ``polish_iters`` steps, and the most probable
        of those under residual x class prior (:func:`regpn.refine.refine_and_select`).
        """
        arr, single = prepare_clouds(clouds, self.n_points, seed)

        def run(x: torch.Tensor):
            with torch.inference_mode():  # thread-local: set in each worker
                out = self.model(x)
                pred = self.model.decode(out).double().numpy()
                rms = np.full(len(x), np.nan)
                if refine:
                    pairs, prob = self.model.topk_symmetry(out, topk)
                    cand = candidates_from_pairs(pred, pairs)
                    pred, rms = refine_and_select(x, cand, self.preset, prob.clamp_min(1e-12).log(),
                                                  iters=refine_iters, keep=polish, polish_iters=polish_iters,
                                                  max_points=REFINE_POINTS)  # torch: the batches' faster backend
                return np.asarray(pred), np.asarray(rms)

        # Chunks of `chunk` clouds, one per worker thread, each with one intra-op thread: faster than one
        # multi-threaded call on a large batch (the set-abstraction tensors of a small chunk stay in cache; tiny
        # ops do not pay for intra-op threading; benchmarks/regressor.py measures both). Every cloud's result is
        # independent of the chunking (eval mode), and chunks are fixed by `chunk`, not by timing.
        step = max(1, min(int(batch_size), self.chunk))
        chunks = [torch.from_numpy(np.ascontiguousarray(arr[i:i + step])) for i in range(0, len(arr), step)]
        results = _map_threads(run, chunks, self.threads or torch.get_num_threads())
        pred = np.concatenate([p for p, _ in results])
        rms = np.concatenate([r for _, r in results])
        if single:
            pred, rms = pred[0], rms[0]
        return (pred, rms) if return_residual else pred

    def predict_symmetry(self, clouds, *, k: int = 3, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The network's parameters and its k most probable m values with their probabilities (no refinement:
        for clouds whose phase about z is unknown, where the refinement's fixed frame does not apply).

        Shapes: clouds (B, N, 3) -> params (B, 10), m (B, k) int, probability (B, k)
        """
        arr, _ = prepare_clouds(clouds, self.n_points, seed, allow_single=False)
        if not getattr(self.model, "classifies_symmetry", False):
            raise TypeError(f"{type(self.model).__name__} regresses m; it has no class probabilities")
        x = torch.from_numpy(np.ascontiguousarray(arr))
        with thread_limit(1, blas=False, openmp=False), torch.inference_mode():
            out = self.model(x)
            pred = self.model.decode(out).double().numpy()
            prob = mask_logits(out["m_logits"], self.model.support_m).softmax(-1).double()
            top, idx = prob.topk(min(int(k), prob.shape[-1]), dim=-1)
        return pred, (idx + 1).numpy(), top.numpy()

    def throughput(self, clouds: np.ndarray, refine: bool = False, repeats: int = 1) -> float:
        """Clouds per second of :meth:`predict` on these clouds (best of ``repeats``)."""
        best = np.inf
        for _ in range(repeats):
            t = time.perf_counter()
            self.predict(clouds, refine=refine)
            best = min(best, time.perf_counter() - t)
        return len(clouds) / best


def _map_threads(fn, items: list, threads: int) -> list:
    """``[fn(i) for i in items]`` on ``threads`` Python threads (torch releases the GIL in its ops), with
    torch's intra-op threads set to 1 meanwhile (restored after: the setting is process-wide). One intra-op
    thread also for a single chunk, so a cloud's result never depends on the thread count (csgfit's
    byte-identical tree.json across --threads)."""
    from concurrent.futures import ThreadPoolExecutor

    with thread_limit(1, blas=False, openmp=False):
        if threads <= 1 or len(items) <= 1:
            return [fn(i) for i in items]
        with ThreadPoolExecutor(max_workers=threads) as ex:
            return list(ex.map(fn, items))


def load_default(name: str = "default") -> Regressor:
    """The shipped regressor (``regpn/weights/<name>.safetensors``), loaded from the package: no download."""
    return Regressor.from_checkpoint(shipped_weights(name))
