"""Torch-free inference of regpn weights: the regressor csgfit runs, in numpy.

A fit needs the network for a few clouds of 512 points, and importing torch (~1.1 s on the 2-core machine)
cost more than the whole forward pass of those clouds. This module reads the same ``.pt`` files without
torch and runs the ``regpn_plus`` model on numpy, in float32 like torch, with BatchNorm folded into the
linear layers (as :func:`regpn.models.layers.fold_batchnorm` does for the torch predictor):

* :func:`read_weights` -- a torch zip checkpoint as plain data (numpy arrays for tensors), through an
  unpickler that accepts only the few globals a checkpoint holds (an ordered dict, typed storages, the tensor
  rebuild), so a crafted file cannot run code while it is read, as with torch's weights-only reader;
* :func:`farthest_point_sample`, :func:`ball_query` -- the index ops of :mod:`regpn.ops`, same semantics;
* :class:`NumpyRegressor` -- ``predict`` / ``predict_symmetry`` of :class:`regpn.predict.Regressor`, sharing
  its refinement (:mod:`regpn.refine`, numpy) and its resampling;
* :func:`load` -- a shipped name or a checkpoint path: this runtime for the models it covers, else the torch
  predictor.

``tests/regpn/test_runtime.py`` holds the two to the same outputs on the shipped weights.

Speed (2-core machine, default weights): one cloud a call ~6 ms, as the torch predictor's single-cloud call
(5.7 ms); batches of 32 on one thread 235 clouds/s against the torch predictor's 1,100 on two threads, so
evaluations of many clouds keep using :class:`regpn.predict.Regressor`.
"""
from __future__ import annotations

import io
import pickle
import zipfile
from collections import OrderedDict
from pathlib import Path

import numpy as np

from .codec import TargetCodec, symmetry_support
from .errors import CheckpointError
from .params import EXPONENT_IDX, PARAM_NAMES, SYMMETRY_IDX, get_preset
from .profile import meridian_profile
from .refine import candidates_from_pairs, refine_and_select
from .threads import thread_limit

__all__ = ["read_weights", "checkpoint_meta", "farthest_point_sample", "ball_query", "resample_clouds",
           "prepare_clouds", "NumpyRegressor", "load", "SUPPORTED_MODELS"]

WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"
#: Points per cloud used by the refinement (the first ones; clouds come in random order).
REFINE_POINTS = 256
#: Models this runtime runs; others load through torch.
SUPPORTED_MODELS = ("regpn_plus",)

#: torch's typed storages a checkpoint may name, as numpy dtypes (bfloat16 has none: such files load through torch)
_STORAGE_DTYPES = {"HalfStorage": np.float16, "FloatStorage": np.float32, "DoubleStorage": np.float64,
                   "LongStorage": np.int64, "IntStorage": np.int32, "ShortStorage": np.int16, "CharStorage": np.int8,
                   "ByteStorage": np.uint8, "BoolStorage": np.bool_}


# -- reading weights ----------------------------------------------------------------------------------------
class _Storage:
    __slots__ = ("dtype", "key")

    def __init__(self, dtype, key: str):
        self.dtype, self.key = dtype, key


def _rebuild_tensor(storage, offset, size, stride, *_):
    return ("tensor", storage, int(offset), tuple(size), tuple(stride))


class _Unpickler(pickle.Unpickler):
    """The globals of a tensor checkpoint and nothing else."""

    def __init__(self, data: bytes):
        super().__init__(io.BytesIO(data))

    def find_class(self, module, name):
        if (module, name) == ("collections", "OrderedDict"):
            return OrderedDict
        if (module, name) == ("torch._utils", "_rebuild_tensor_v2"):
            return _rebuild_tensor
        if module == "torch" and name in _STORAGE_DTYPES:
            return _STORAGE_DTYPES[name]
        raise pickle.UnpicklingError(f"refused: reading it would import {module}.{name} (checkpoints hold plain "
                                     "data only: tensors, numbers, strings, lists, dicts)")

    def persistent_load(self, pid):
        if not (isinstance(pid, tuple) and len(pid) >= 3 and pid[0] == "storage"):
            raise pickle.UnpicklingError(f"unexpected persistent id {pid!r}")
        return _Storage(pid[1], str(pid[2]))


def read_weights(path: str | Path) -> dict:
    """A checkpoint written by :func:`regpn.checkpoint.save_checkpoint`, tensors as numpy arrays (own memory).

    Raises FileNotFoundError when ``path`` is not a file, else CheckpointError (one line: the file and why).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint not found: {path}")
    try:
        with zipfile.ZipFile(path) as z:
            names = z.namelist()
            pkl = [n for n in names if n.endswith("/data.pkl") or n == "data.pkl"]
            if len(pkl) != 1:
                raise CheckpointError(path, "not a readable torch checkpoint (no data.pkl in the archive)")
            prefix = pkl[0][:-len("data.pkl")]
            order = z.read(prefix + "byteorder").decode().strip() if prefix + "byteorder" in names else "little"
            raw = _Unpickler(z.read(pkl[0])).load()
            blobs: dict[str, bytes] = {}

            def tensor(spec):
                _, storage, offset, size, stride = spec
                if storage.key not in blobs:
                    blobs[storage.key] = z.read(f"{prefix}data/{storage.key}")
                dt = np.dtype(storage.dtype).newbyteorder("<" if order == "little" else ">")
                flat = np.frombuffer(blobs[storage.key], dtype=dt)
                item = flat.itemsize
                # every element inside the storage: a crafted size / stride must not read past its bytes
                if len(size) != len(stride) or min(size, default=1) < 0 or min(stride, default=0) < 0 or \
                        offset < 0 or (min(size, default=1) > 0 and
                                       offset + sum((n - 1) * st for n, st in zip(size, stride)) >= len(flat)):
                    raise CheckpointError(path, f"not a readable torch checkpoint (tensor of size {size} and "
                                                f"stride {stride} outside its storage)")
                view = np.lib.stride_tricks.as_strided(flat[offset:], shape=size,
                                                       strides=tuple(s * item for s in stride))
                return np.array(view, dtype=np.dtype(storage.dtype))

            ck = _tensors(raw, tensor)
    except CheckpointError:
        raise
    except pickle.UnpicklingError as exc:
        reason = str(exc)
        raise CheckpointError(path, reason if reason.startswith("refused") else
                              f"not a readable torch checkpoint (UnpicklingError: {reason})") from None
    except (zipfile.BadZipFile, EOFError) as exc:
        raise CheckpointError(path, "empty, truncated or not a torch checkpoint "
                                    f"({type(exc).__name__}: {exc})") from None
    except Exception as exc:  # noqa: BLE001 - every reader failure is the one clean error
        raise CheckpointError(path, f"not a readable torch checkpoint ({type(exc).__name__}: "
                                    f"{str(exc).splitlines()[0] if str(exc) else 'no message'})") from None
    if not isinstance(ck, dict) or not all(k in ck for k in ("model", "config", "state_dict")):
        raise CheckpointError(path, "not a regpn checkpoint (no model, config, state_dict)")
    return ck


def checkpoint_meta(ck: dict, path: str | Path) -> dict:
    """The metadata of a read checkpoint: the one embedded in exported weights, else the .json beside the file,
    else {}. Raises CheckpointError when that .json cannot be read."""
    meta = ck.get("meta")
    meta_path = Path(path).with_suffix(".json")
    if meta is None and meta_path.is_file():
        import json

        try:
            meta = json.loads(meta_path.read_text())
        except (OSError, ValueError) as exc:
            raise CheckpointError(Path(path), f"unreadable metadata {meta_path.name} ({exc})") from None
    return meta or {}


def _tensors(obj, tensor):
    """``obj`` with every rebuilt-tensor spec replaced by its array."""
    if isinstance(obj, tuple) and len(obj) == 5 and obj[0] == "tensor" and isinstance(obj[1], _Storage):
        return tensor(obj)
    if isinstance(obj, dict):
        return {k: _tensors(v, tensor) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(_tensors(v, tensor) for v in obj)
    return obj


# -- index ops ----------------------------------------------------------------------------------------------
def farthest_point_sample(xyz: np.ndarray, npoint: int, start=None) -> np.ndarray:
    """Iterative farthest point sampling (:func:`regpn.ops.farthest_point_sample`, the same picks): first
    ``start`` (0 when None; int or (B,)), then the point farthest from the picked set (first on ties);
    squared distances summed x, y, z in that order, in the points' dtype.

    Shapes: xyz (B, N, 3) -> (B, npoint) int64
    """
    xyz = np.asarray(xyz)
    if xyz.ndim != 3 or xyz.shape[-1] != 3:
        raise ValueError(f"farthest_point_sample expects xyz of shape (B, N, 3), got {xyz.shape}")
    B, N, _ = xyz.shape
    if not 1 <= npoint <= N:
        raise ValueError(f"npoint must be in [1, N={N}], got {npoint}")
    far = np.zeros(B, dtype=np.int64) if start is None else np.broadcast_to(
        np.asarray(start, dtype=np.int64), (B,)).copy()
    if (far < 0).any() or (far >= N).any():
        raise ValueError(f"start indices must be in [0, N={N})")
    planes = np.ascontiguousarray(xyz.transpose(2, 0, 1))  # (3, B, N)
    rows = np.arange(B)
    picks = np.empty((npoint, B), dtype=np.int64)
    min_d2 = np.full((B, N), np.inf, dtype=planes.dtype)
    d2 = np.empty_like(min_d2)
    tmp = np.empty_like(min_d2)
    for i in range(npoint):
        picks[i] = far
        centre = planes[:, rows, far]  # (3, B)
        np.subtract(planes[0], centre[0, :, None], out=d2)
        np.square(d2, out=d2)
        for c in (1, 2):
            np.subtract(planes[c], centre[c, :, None], out=tmp)
            np.square(tmp, out=tmp)
            d2 += tmp
        np.minimum(min_d2, d2, out=min_d2)
        far = min_d2.argmax(-1)
    return np.ascontiguousarray(picks.T)


def _square_distance(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """|a|^2 + |b|^2 - 2 a.b about the cloud's centroid, as :func:`regpn.ops.grouping._gemm_square_distance`.

    Shapes: src (B, S, 3), dst (B, N, 3) -> (B, S, N)
    """
    mid = dst.mean(axis=1, keepdims=True)
    a, b = src - mid, dst - mid
    d2 = (b * b).sum(-1)[:, None, :] + (-2.0 * (a @ b.transpose(0, 2, 1))).astype(a.dtype)
    return d2 + (a * a).sum(-1)[:, :, None]


def ball_query(radius: float, nsample: int, xyz: np.ndarray, new_xyz: np.ndarray) -> np.ndarray:
    """The first ``nsample`` points (index order) with squared distance < radius^2 of each centre, padded
    with the first one found; a centre with none gets its nearest point (:func:`regpn.ops.ball_query`).

    Shapes: xyz (B, N, 3), new_xyz (B, S, 3) -> (B, S, nsample) int64
    """
    d2 = _square_distance(new_xyz, xyz)
    inside = d2 < np.asarray(radius * radius, dtype=d2.dtype)
    k = min(nsample, xyz.shape[1])
    idx = np.argsort(~inside, axis=-1, kind="stable")[..., :k]  # inside points first, each group in index order
    count = inside.sum(-1, keepdims=True)
    first = np.where(count > 0, idx[..., :1], d2.argmin(-1)[..., None])
    idx = np.where(np.arange(k) < count, idx, first)
    if k < nsample:
        idx = np.concatenate([idx, np.broadcast_to(first, (*idx.shape[:2], nsample - k))], axis=-1)
    return idx


def _knn(k: int, xyz: np.ndarray, new_xyz: np.ndarray) -> np.ndarray:
    a, b = new_xyz[:, :, None, :], xyz[:, None, :, :]
    d2 = (a[..., 0] - b[..., 0]) ** 2 + (a[..., 1] - b[..., 1]) ** 2 + (a[..., 2] - b[..., 2]) ** 2
    return np.argsort(d2, axis=-1, kind="stable")[..., :k]


def resample_clouds(clouds: np.ndarray, n_points: int, seed: int) -> np.ndarray:
    """Clouds of another point count as ``n_points``: a seeded random subset, or all points and random repeats.

    Shapes: (B, N, 3) -> (B, n_points, 3)
    """
    B, N, _ = clouds.shape
    if N == n_points:
        return clouds
    rng = np.random.default_rng(seed)
    idx = np.stack([rng.permutation(N)[:n_points] if N >= n_points
                    else np.concatenate([rng.permutation(N), rng.integers(0, N, n_points - N)])
                    for _ in range(B)])
    return np.take_along_axis(clouds, idx[..., None], axis=1)


def prepare_clouds(clouds, n_points: int, seed: int, *, allow_single: bool = True) -> tuple[np.ndarray, bool]:
    """float32 clouds (B, n_points, 3) for a predictor, and whether one cloud (N, 3) came in.

    Raises ValueError for any other shape (and for one cloud without ``allow_single``).
    """
    arr = np.asarray(clouds, dtype=np.float32)
    single = arr.ndim == 2 and allow_single
    if single:
        arr = arr[None]
    if arr.ndim != 3 or arr.shape[-1] != 3:
        raise ValueError(f"clouds must have shape (B, N, 3), got {arr.shape}")
    return resample_clouds(arr, n_points, seed), single


# -- the model ----------------------------------------------------------------------------------------------
def _folded_stack(state: dict, prefix: str) -> list[tuple[np.ndarray, np.ndarray]]:
    """The (weight (out, in), bias (out,)) affine layers of an ``nn.Sequential`` of Linear [+ BatchNorm1d]
    (+ ReLU / Dropout, which hold no weights) under ``prefix``, each BatchNorm folded into its Linear."""
    idx = sorted({int(k[len(prefix):].split(".")[0]) for k in state if k.startswith(prefix)})

    def get(key):  # float16 storage loads into the float32 model, as torch's load_state_dict does
        return state[key].astype(np.float32)

    layers: list[list[np.ndarray]] = []
    for i in idx:
        p = f"{prefix}{i}."
        if p + "running_mean" in state:  # BatchNorm1d (eps 1e-5) after the last Linear
            w, b = layers[-1]
            scale = get(p + "weight") / np.sqrt(get(p + "running_var") + np.float32(1e-5))
            layers[-1] = [w * scale[:, None], get(p + "bias") - get(p + "running_mean") * scale + b * scale]
        elif p + "weight" in state:  # Linear
            w = get(p + "weight")
            layers.append([w, get(p + "bias") if p + "bias" in state else np.zeros(w.shape[0], np.float32)])
    return [(w, b) for w, b in layers]


def _mlp(h: np.ndarray, layers, last_relu: bool) -> np.ndarray:
    for j, (w, b) in enumerate(layers):
        h = h @ w.T + b
        if j < len(layers) - 1 or last_relu:
            np.maximum(h, 0, out=h)
    return h


def _meridian_features(x: np.ndarray, rho: np.ndarray, az: np.ndarray) -> np.ndarray:
    """[|p|, elevation, sin(azimuth), cos(azimuth)] (:func:`regpn.models.layers.meridian_features`) from the
    points, their hypot(x, y) and atan2(y, x)."""
    return np.stack([np.linalg.norm(x, axis=-1), np.arctan2(x[..., 2], rho), np.sin(az), np.cos(az)],
                    axis=-1).astype(x.dtype)


class _RegPointNetPlus:
    """The ``regpn_plus`` forward pass (:class:`regpn.models.regpn_plus.RegPointNetPlus` in eval mode):
    fold, scale normalisation, meridian features, SA1, SA2, global SA, one head per output, float32.

    Raises KeyError / ValueError for a config or state it does not cover (:func:`load` then uses torch).
    """

    _BACKBONE = ("width", "npoint1", "npoint2", "radius1", "radius2", "nsample1", "nsample2")

    def __init__(self, config: dict, state: dict):
        missing = [k for k in self._BACKBONE if config.get(k) is None]
        if missing or config.get("paper_size") or config.get("nsample") is not None:
            raise ValueError(f"backbone settings not spelled out: {missing or 'paper_size / nsample'}")
        self.preset = get_preset(config.get("preset", "paper"))
        self.npoint = (int(config["npoint1"]), int(config["npoint2"]))
        self.radius = (float(config["radius1"]), float(config["radius2"]))
        self.nsample = (int(config["nsample1"]), int(config["nsample2"]))
        self.grouping = config.get("grouping", "ball")
        if self.grouping not in ("ball", "knn"):
            raise ValueError(f"grouping {self.grouping!r}")
        self.normalize, self.meridian = bool(config.get("normalize", True)), bool(config.get("meridian", True))
        self.fold = ["xyz".index(a) for a in config.get("fold", "")]
        self.sa = [_folded_stack(state, f"encoder.sa{i}.mlp.net.") for i in (1, 2, 3)]
        n_heads = len({k.split(".")[2] for k in state if k.startswith("heads.heads.")})
        self.heads = [_folded_stack(state, f"heads.heads.{h}.net.") for h in range(n_heads)]
        self.C = C = self.preset.n_symmetry
        if n_heads != 2 + len(EXPONENT_IDX) + 2 or any(not s for s in self.sa) \
                or self.heads[0][-1][0].shape[0] != C:
            raise ValueError("weights do not match a regpn_plus model")
        self.support = [symmetry_support(*self.preset.bounds(PARAM_NAMES[i]), C) for i in SYMMETRY_IDX]
        self.codec = TargetCodec(self.preset, log_exponents=True)
        # the meridian-profile head of M (regpn_plus profile_bins), standardisation then its MLP
        self.profile_bins = int(config.get("profile_bins") or 0)
        if self.profile_bins:
            self.profile_backbone = bool(config.get("profile_backbone"))
            self.profile_mu = state["profile_head.mu"].astype(np.float32)
            self.profile_sd = state["profile_head.sd"].astype(np.float32)
            self.profile_mlp = _folded_stack(state, "profile_head.mlp.net.")
            n_in = self.profile_bins + (C if self.profile_backbone else 0)
            if self.profile_mu.shape != (n_in,) or self.profile_mlp[0][0].shape[1] != n_in \
                    or self.profile_mlp[-1][0].shape[0] != C:
                raise ValueError("profile head weights do not match its config")

    def forward(self, x: np.ndarray) -> dict[str, np.ndarray]:
        """Shapes: x (B, N, 3) float32 -> m_logits, M_logits (B, C), exponents_norm (B, 6), scales_norm (B, 2)"""
        x = np.array(x, dtype=np.float32)
        if self.fold:
            x[..., self.fold] = np.abs(x[..., self.fold])
        if self.normalize:
            s = np.maximum(np.linalg.norm(x, axis=-1).mean(axis=1), np.float32(1e-8))  # (B,)
            x = x / s[:, None, None]
        rho = az = None
        if self.meridian or self.profile_bins:  # computed once for the features and the profile
            rho, az = np.hypot(x[..., 0], x[..., 1]), np.arctan2(x[..., 1], x[..., 0])
        f = _meridian_features(x, rho, az) if self.meridian else None
        xyz = x
        for i in range(2):
            xyz, f = self._set_abstraction(xyz, f, i)
        g = np.concatenate([xyz, f], axis=-1)
        g = np.maximum(_mlp(g, self.sa[2], last_relu=False).max(axis=1), 0)
        if self.normalize:
            g = np.concatenate([g, np.log(s)[:, None]], axis=1)
        y = np.concatenate([_mlp(g, h, last_relu=False) for h in self.heads], axis=-1)
        C, ne = self.C, len(EXPONENT_IDX)
        out = {"m_logits": y[:, :C], "M_logits": y[:, C:2 * C], "exponents_norm": y[:, 2 * C:2 * C + ne],
               "scales_norm": y[:, 2 * C + ne:]}
        if self.profile_bins:  # the cloud's meridian profile under the backbone's section gives M's logits
            inp = meridian_profile(x, self.decode(out), self.profile_bins, azimuth=az, rho=rho)
            if self.profile_backbone:
                inp = np.concatenate([inp, self.probabilities(out["M_logits"], self.support[1]).astype(np.float32)],
                                     axis=1)
            out["M_logits_backbone"] = out["M_logits"]
            out["M_logits"] = _mlp((inp - self.profile_mu) / self.profile_sd, self.profile_mlp, last_relu=False)
        return out

    def _set_abstraction(self, xyz: np.ndarray, f: np.ndarray | None, i: int):
        """The first linear layer applied to the N points and S centres, not the S*K grouped rows (as
        :class:`regpn.models.layers.SetAbstraction`)."""
        B = len(xyz)
        new_xyz = np.take_along_axis(xyz, farthest_point_sample(xyz, self.npoint[i])[..., None], axis=1)
        if self.grouping == "ball":
            nbr = ball_query(self.radius[i], self.nsample[i], xyz, new_xyz)
        else:
            nbr = _knn(self.nsample[i], xyz, new_xyz)
        (w, b), rest = self.sa[i][0], self.sa[i][1:]
        pre = xyz @ w[:, :3].T
        if f is not None:
            pre = pre + f @ w[:, 3:].T
        pre = pre + b
        cen = new_xyz @ w[:, :3].T  # (B, S, C1)
        h = pre[np.arange(B)[:, None, None], nbr] - cen[:, :, None]  # (B, S, K, C1)
        if rest:
            np.maximum(h, 0, out=h)
            h = _mlp(h, rest, last_relu=False)
        return new_xyz, np.maximum(h.max(axis=2), 0)

    def decode(self, out: dict[str, np.ndarray]) -> np.ndarray:
        """Raw parameters (B, 10) float64: the argmax m, M and the decoded regressions."""
        e, sc = out["exponents_norm"], out["scales_norm"]
        z = np.zeros((len(e), 1), e.dtype)
        raw = self.codec.decode(np.concatenate([z, e[:, :3], z, e[:, 3:], sc], axis=1).astype(np.float32))
        mi, Mi = SYMMETRY_IDX
        raw[:, mi] = self._argmax(out["m_logits"], self.support[0])
        raw[:, Mi] = self._argmax(out["M_logits"], self.support[1])
        return raw

    def probabilities(self, logits: np.ndarray, support: np.ndarray) -> np.ndarray:
        """Softmax over the supported classes (float64). Shapes: (B, C) -> (B, C)"""
        z = np.where(support, logits.astype(np.float64), -1e9)
        z = np.exp(z - z.max(axis=-1, keepdims=True))
        return z / z.sum(axis=-1, keepdims=True)

    def topk_symmetry(self, out: dict[str, np.ndarray], k: int):
        """The k*k most probable (m, M) pairs under p(m) p(M), best first (as the torch model's).

        Shapes: -> pairs (B, K, 2) int64 (values), probabilities (B, K)
        """
        pm = self.probabilities(out["m_logits"], self.support[0])
        pM = self.probabilities(out["M_logits"], self.support[1])
        joint = (pm[:, :, None] * pM[:, None, :]).reshape(len(pm), -1)
        K = min(k * k, int(self.support[0].sum()) * int(self.support[1].sum()))
        flat = np.argsort(-joint, axis=-1, kind="stable")[:, :K]
        pairs = np.stack([flat // self.C + 1, flat % self.C + 1], axis=-1)
        return pairs, np.take_along_axis(joint, flat, axis=-1)

    @staticmethod
    def _argmax(logits: np.ndarray, support: np.ndarray) -> np.ndarray:
        return (np.where(support, logits, -1e9).argmax(-1) + 1).astype(np.float64)


class NumpyRegressor:
    """:class:`regpn.predict.Regressor`'s ``predict`` and ``predict_symmetry`` without torch, for the models in
    :data:`SUPPORTED_MODELS`. One BLAS thread (a cloud's result does not depend on the machine's core count).
    """

    classifies_symmetry = True

    def __init__(self, model: _RegPointNetPlus, *, n_points: int = 512, meta: dict | None = None,
                 name: str = "regpn_plus"):
        self.net, self.preset, self.n_points, self.meta, self.name = model, model.preset, n_points, meta or {}, name

    def __repr__(self) -> str:
        return f"NumpyRegressor({self.name!r}, preset={self.preset.name!r})"

    @classmethod
    def from_checkpoint(cls, path: str | Path, ck: dict | None = None) -> "NumpyRegressor":
        """A training checkpoint or shipped weights (:func:`read_weights`, or ``ck`` already read from ``path``);
        metadata as the torch predictor's: the embedded one, else the .json beside the file.

        Raises FileNotFoundError, CheckpointError (unreadable, or weights this runtime does not run).
        """
        path = Path(path)
        ck = read_weights(path) if ck is None else ck
        if ck["model"] not in SUPPORTED_MODELS:
            raise CheckpointError(path, f"model {ck['model']!r} has no numpy runtime")
        try:
            net = _RegPointNetPlus(dict(ck["config"]), ck["state_dict"])
        except (KeyError, ValueError, IndexError, TypeError) as exc:
            raise CheckpointError(path, f"{ck['model']!r} weights the numpy runtime cannot run ({exc})") from None
        return cls(net, meta=checkpoint_meta(ck, path), name=ck["model"])

    def predict(self, clouds, refine: bool = False, *, batch_size: int = 32, topk: int = 3, refine_iters: int = 12,
                polish: int = 3, polish_iters: int = 18, seed: int = 0, return_residual: bool = False):
        """As :meth:`regpn.predict.Regressor.predict`. Shapes: (B, N, 3) or (N, 3) -> (B, 10) [or (10,)]"""
        arr, single = prepare_clouds(clouds, self.n_points, seed)
        preds, residuals = [], []
        with thread_limit(1, torch=False):
            for i in range(0, len(arr), max(1, int(batch_size))):
                x = arr[i:i + max(1, int(batch_size))]
                out = self.net.forward(x)
                pred = self.net.decode(out)
                rms = np.full(len(x), np.nan)
                if refine:
                    pairs, prob = self.net.topk_symmetry(out, topk)
                    pred, rms = refine_and_select(x, candidates_from_pairs(pred, pairs), self.preset,
                                                  np.log(np.maximum(prob, 1e-12)), iters=refine_iters, keep=polish,
                                                  polish_iters=polish_iters, max_points=REFINE_POINTS)
                preds.append(pred)
                residuals.append(rms)
        pred, rms = np.concatenate(preds), np.concatenate(residuals)
        if single:
            pred, rms = pred[0], rms[0]
        return (pred, rms) if return_residual else pred

    def predict_symmetry(self, clouds, *, k: int = 3, seed: int = 0):
        """As :meth:`regpn.predict.Regressor.predict_symmetry`.

        Shapes: clouds (B, N, 3) -> params (B, 10), m (B, k) int, probability (B, k)
        """
        arr, _ = prepare_clouds(clouds, self.n_points, seed, allow_single=False)
        with thread_limit(1, torch=False):
            out = self.net.forward(arr)
        prob = self.net.probabilities(out["m_logits"], self.net.support[0])
        idx = np.argsort(-prob, axis=-1, kind="stable")[:, :min(int(k), prob.shape[-1])]
        return self.net.decode(out), idx + 1, np.take_along_axis(prob, idx, axis=-1)


def load(weights: str | Path = "default"):
    """A shipped name (``regpn/weights/<name>.pt``) or a checkpoint path: a :class:`NumpyRegressor` when this
    runtime runs its model, else the torch :class:`regpn.predict.Regressor`.

    Raises FileNotFoundError (no such weights) or CheckpointError (unusable file).
    """
    path = Path(str(weights)).expanduser()
    if path.suffix != ".pt" and path.parent == Path("."):
        path = WEIGHTS_DIR / f"{weights}.pt"
        if not path.is_file():
            raise FileNotFoundError(f"shipped weights missing: {path}")
    try:
        ck = read_weights(path)
        if ck["model"] in SUPPORTED_MODELS:
            return NumpyRegressor.from_checkpoint(path, ck)
    except CheckpointError:
        pass  # not a file this runtime reads or runs (a legacy torch format, another model, a bad file): torch's
        # weights-only reader loads it or says why, as it always did
    from .predict import Regressor

    return Regressor.from_checkpoint(path)
