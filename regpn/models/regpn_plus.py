"""Our default regressor: Reg-PointNet++ backbone with classified symmetries, log-space exponents,
meridian input features, an optional geometric loss and an optional meridian-profile head for M."""
from __future__ import annotations

from typing import Sequence

import torch

from ..losses import (TargetCodec, mask_logits, per_param_mse, radial_residual_loss, symmetry_classes,
                      symmetry_cross_entropy, symmetry_support)
from ..params import EXPONENT_IDX, PARAM_NAMES, SCALE_IDX, SYMMETRY_IDX
from .registry import register
from .base import SupershapeRegressor, SymmetryCandidates
from .layers import PAPER_HEAD_HIDDEN, HeadBank, MLPHead, PointNet2Encoder, resolve_backbone, scaled


def _head_dims(c: int) -> list[int]:
    """Head order: m logits, M logits, the six exponents, a, b."""
    return [c, c] + [1] * len(EXPONENT_IDX) + [1] * len(SCALE_IDX)


@register("regpn_plus")
class RegPointNetPlus(SupershapeRegressor):
    """PointNet++ SSG backbone (shared with ``regpn``) and per-parameter heads, plus:

    * m and M as C-way classifications (class = value - 1, C = the preset's ``n_symmetry``: 9, or 24 for
      ``parts``; cross-entropy, optional label smoothing; classes outside the preset's range are masked out),
    * the six exponents regressed in normalised log space (``TargetCodec(log_exponents=True)``:
      n = 15 vs 20 differs, n = 100 vs 105 barely does), a and b min-max (ignored when constant),
    * meridian input features [|p|, elevation, sin/cos azimuth] in SA1 (the clouds come in the
      supershape's canonical frame, so they show the two profiles directly),
    * a geometric term ``geo_weight * radial_residual_loss`` of ``geo_points`` input points under
      the predicted exponents and scales with the TRUE m, M (teacher forcing).

    Loss = ce_m + ce_M + exp_weight * sum_j mse(log-normalised n_j) + sum mse(a, b) + geo_weight * geo.

    Parameters
    ----------
    preset : parameter bounds (normalisation and supported symmetry classes)
    width, npoint1, npoint2, radius1, radius2, nsample1, nsample2, nsample, grouping, normalize,
    head, dropout, paper_size : as for :class:`regpn.models.regpn.RegPointNet`
    meridian : use the meridian input features
    geo_weight : weight of the geometric term (0 disables it)
    geo_points : points per cloud it is evaluated on (the first ones; clouds are in random order)
    exp_weight : weight of the exponent MSE
    label_smoothing : for the two cross-entropies
    fold : axes whose sign the encoder drops (:class:`regpn.models.layers.PointNet2Encoder`); "" keeps all
    profile_bins : > 0 adds the meridian-profile head (:class:`ProfileHead`): M's logits come from the cloud's
        meridian profile under the backbone's section (:func:`regpn.profile.meridian_profile`, that many bins)
        instead of the backbone's M head (kept as ``M_logits_backbone``). The head is trained after the
        backbone, on its outputs (:func:`regpn.train.train_profile_head`).
    profile_hidden : hidden sizes of that head
    profile_backbone : the head also reads the backbone's M probabilities (C more inputs)

    Output: ``{"m_logits": (B, C), "M_logits": (B, C), "exponents_norm": (B, 6), "scales_norm": (B, 2)}``
    [+ ``"M_logits_backbone": (B, C)`` with the profile head]; exponents in the order n1, n2, n3, N1, N2, N3,
    log-normalised; scales a, b min-max normalised.

    Shapes: x (B, N, 3) -> the dict above
    """

    classifies_symmetry = True

    def __init__(self, preset: str = "paper", width: float | None = None, npoint1: int | None = None,
                 npoint2: int | None = None, radius1: float | None = None, radius2: float | None = None,
                 nsample1: int | None = None, nsample2: int | None = None, nsample: int | None = None,
                 grouping: str = "ball",
                 normalize: bool = True, head: Sequence[int] | None = None, dropout: float = 0.0,
                 meridian: bool = True, geo_weight: float = 0.1, geo_points: int = 128, exp_weight: float = 1.0,
                 label_smoothing: float = 0.0, paper_size: bool = False, fold: str = "",
                 profile_bins: int = 0, profile_hidden: Sequence[int] = (128, 128), profile_backbone: bool = False):
        bb = resolve_backbone(paper_size, nsample, width=width, npoint1=npoint1, npoint2=npoint2,
                              radius1=radius1, radius2=radius2, nsample1=nsample1, nsample2=nsample2)
        head = list(scaled(PAPER_HEAD_HIDDEN, bb["width"]) if head is None else head)
        super().__init__(preset, **bb, grouping=grouping, normalize=normalize, head=head, dropout=dropout,
                         meridian=meridian, geo_weight=geo_weight, geo_points=geo_points,
                         exp_weight=exp_weight, label_smoothing=label_smoothing, **({"fold": fold} if fold else {}),
                         **({"profile_bins": int(profile_bins), "profile_hidden": [int(h) for h in profile_hidden],
                             "profile_backbone": bool(profile_backbone)} if profile_bins else {}))
        self.geo_weight, self.geo_points = float(geo_weight), int(geo_points)
        self.exp_weight, self.label_smoothing = float(exp_weight), float(label_smoothing)
        self.codec = TargetCodec(self.preset, log_exponents=True)
        self.encoder = PointNet2Encoder(0, **bb, grouping=grouping, normalize=normalize, meridian=meridian,
                                        fold=fold)
        self.C = C = self.preset.n_symmetry
        self.heads = HeadBank(self.encoder.out_dim, head, _head_dims(C), dropout)
        support = [symmetry_support(*self.preset.bounds(PARAM_NAMES[i]), C) for i in SYMMETRY_IDX]
        # derived from the preset, so not part of the state dict
        self.register_buffer("support_m", torch.as_tensor(support[0]), persistent=False)
        self.register_buffer("support_M", torch.as_tensor(support[1]), persistent=False)
        self.profile_head = (ProfileHead(int(profile_bins), profile_hidden, C, C if profile_backbone else 0)
                             if profile_bins else None)

    def forward(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        y = self.heads(self.encoder(x))
        ne, C = len(EXPONENT_IDX), self.C
        out = {"m_logits": y[:, :C], "M_logits": y[:, C:2 * C],
               "exponents_norm": y[:, 2 * C:2 * C + ne], "scales_norm": y[:, 2 * C + ne:]}
        if self.profile_head is not None:
            out["M_logits_backbone"] = out["M_logits"]
            out["M_logits"] = self.profile_head(self.profile_input(x, out))
        return out

    @torch.no_grad()
    def profile_input(self, x: torch.Tensor, out: dict[str, torch.Tensor]) -> torch.Tensor:
        """The profile head's input: the clouds' meridian profiles under the backbone's section parameters
        [and the backbone's M probabilities].

        Shapes: x (B, N, 3), out from the backbone -> (B, profile_bins [+ C])
        """
        from ..profile import meridian_profile

        m = self._argmax_value(out["m_logits"], self.support_m)
        params = self._raw_params(out, m, torch.ones_like(m)).double().cpu().numpy()
        prof = meridian_profile(x.detach().float().cpu().numpy(), params, self.profile_head.bins)
        inp = torch.from_numpy(prof).to(device=x.device, dtype=out["m_logits"].dtype)
        if self.profile_head.extra:
            inp = torch.cat([inp, mask_logits(out["M_logits"], self.support_M).softmax(-1)], dim=1)
        return inp

    def loss(self, out, target, points=None):
        target = target.to(out["exponents_norm"].dtype)
        mi, Mi = SYMMETRY_IDX
        ce_m = symmetry_cross_entropy(out["m_logits"], target[:, mi], self.support_m, self.label_smoothing)
        ce_M = symmetry_cross_entropy(out["M_logits"], target[:, Mi], self.support_M, self.label_smoothing)
        mse = per_param_mse(self._norm_vector(out), self.codec.encode(target))  # (10,)
        mask = self.codec.mask_tensor(mse)
        exp_sel, scale_sel = list(EXPONENT_IDX), list(SCALE_IDX)
        mse_exp = mse[exp_sel][mask[exp_sel]].sum()
        mse_scale = mse[scale_sel][mask[scale_sel]].sum()
        total = ce_m + ce_M + self.exp_weight * mse_exp + mse_scale
        parts = {"ce_m": float(ce_m.detach()), "ce_M": float(ce_M.detach()),
                 "acc_m": self._accuracy(out["m_logits"], self.support_m, target[:, mi]),
                 "acc_M": self._accuracy(out["M_logits"], self.support_M, target[:, Mi]),
                 "mse_exp": float(mse_exp.detach()), "mse_scale": float(mse_scale.detach())}
        if self.geo_weight > 0 and points is not None:
            params = self._raw_params(out, target[:, mi], target[:, Mi])  # teacher-forced m, M
            geo = radial_residual_loss(points[:, :self.geo_points].to(params.dtype), params)
            total = total + self.geo_weight * geo
            parts["geo"] = float(geo.detach())
        parts["loss"] = float(total.detach())
        return total, parts

    def decode(self, out):
        m = self._argmax_value(out["m_logits"], self.support_m)
        M = self._argmax_value(out["M_logits"], self.support_M)
        return self._raw_params(out, m, M)

    def topk_symmetry(self, out, k: int = 1) -> SymmetryCandidates:
        """The k*k most probable (m, M) pairs under p(m) p(M), best first.

        These cover at least the probability of the k x k product of each head's top k (that set
        is one of the candidates for the top k*k); K = min(k*k, number of supported pairs).

        Shapes: out from forward -> pairs (B, K, 2) long (values m, M), scores (B, K)
        """
        pm = mask_logits(out["m_logits"], self.support_m).softmax(-1)
        pM = mask_logits(out["M_logits"], self.support_M).softmax(-1)
        joint = (pm.unsqueeze(2) * pM.unsqueeze(1)).flatten(1)  # (B, C*C), index = cm * C + cM
        C = self.C
        K = min(k * k, int(self.support_m.sum()) * int(self.support_M.sum()))
        scores, flat = joint.topk(K, dim=-1)
        pairs = torch.stack([flat // C + 1, flat % C + 1], dim=-1)
        return SymmetryCandidates(pairs, scores)

    # -- helpers --------------------------------------------------------------------------------
    def _norm_vector(self, out) -> torch.Tensor:
        """Codec-space (B, 10) vector from the heads (m, M columns 0: they are not regressed)."""
        e, s = out["exponents_norm"], out["scales_norm"]
        z = e.new_zeros(e.shape[0], 1)
        # S = [m, n1, n2, n3, M, N1, N2, N3, a, b]
        return torch.cat([z, e[:, :3], z, e[:, 3:], s], dim=1)

    def _raw_params(self, out, m: torch.Tensor, M: torch.Tensor) -> torch.Tensor:
        raw = self.codec.decode(self._norm_vector(out))
        mi, Mi = SYMMETRY_IDX
        cols = list(raw.unbind(1))
        cols[mi], cols[Mi] = m.to(raw.dtype), M.to(raw.dtype)
        return torch.stack(cols, dim=1)

    @staticmethod
    def _argmax_value(logits: torch.Tensor, support: torch.Tensor) -> torch.Tensor:
        return (mask_logits(logits, support).argmax(-1) + 1).to(logits.dtype)

    def _accuracy(self, logits, support, values) -> float:
        pred = mask_logits(logits.detach(), support).argmax(-1)
        return float((pred == symmetry_classes(values, self.C)).float().mean())


class ProfileHead(torch.nn.Module):
    """M's logits from a meridian profile [+ ``extra`` inputs]: standardised by the training set's mean and
    spread of each input (buffers ``mu``, ``sd``), then an :class:`regpn.models.layers.MLPHead`.

    Shapes: (B, bins + extra) -> (B, C)
    """

    def __init__(self, bins: int, hidden: Sequence[int], C: int, extra: int = 0):
        super().__init__()
        self.bins, self.extra = int(bins), int(extra)
        self.register_buffer("mu", torch.zeros(self.bins + self.extra))
        self.register_buffer("sd", torch.ones(self.bins + self.extra))
        self.mlp = MLPHead(self.bins + self.extra, list(hidden), C)

    def forward(self, profile: torch.Tensor) -> torch.Tensor:
        return self.mlp((profile - self.mu) / self.sd)
