"""The ``regpn_plus`` regressor in numpy: what csgfit runs, without importing torch.

A fit needs the network for a few clouds of 512 points, and importing torch costs more than the forward
pass of those clouds. :class:`NumpyRegressor` runs the shipped weights (:func:`regpn.checkpoint.read_checkpoint`)
in float32 like torch, with BatchNorm folded into the linear layers (as
:func:`regpn.models.layers.fold_batchnorm` does for the torch predictor), and offers ``predict`` /
``predict_symmetry`` of :class:`regpn.predict.Regressor`, sharing its refinement (:mod:`regpn.refine`) and its
resampling (:mod:`regpn.clouds`). ``tests/regpn/test_numpy_model.py`` holds the two to the same outputs on the
shipped weights. For evaluations of many clouds the torch predictor, batched over threads, is the faster one.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .checkpoint import checkpoint_meta, read_checkpoint
from .clouds import prepare_clouds
from .codec import TargetCodec, symmetry_support
from .errors import CheckpointError
from .index_ops import ball_query, farthest_point_sample, knn
from .params import EXPONENT_IDX, PARAM_NAMES, SYMMETRY_IDX, get_preset
from .profile import meridian_profile
from .refine import REFINE_POINTS, candidates_from_pairs, refine_and_select
from .threads import thread_limit

__all__ = ["NumpyRegressor", "SUPPORTED_MODELS"]

#: Models this runtime runs; others load through torch.
SUPPORTED_MODELS = ("regpn_plus",)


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

    Raises KeyError / ValueError for a config or state it does not cover (:func:`regpn.runtime.load` then uses torch).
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
            nbr = knn(self.nsample[i], xyz, new_xyz)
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
        """A training checkpoint or shipped weights (:func:`regpn.checkpoint.read_checkpoint`, or ``ck`` already read from ``path``);
        metadata as the torch predictor's: the embedded one, else the .json beside the file.

        Raises FileNotFoundError, CheckpointError (unreadable, or weights this runtime does not run).
        """
        path = Path(path)
        ck = read_checkpoint(path) if ck is None else ck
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
