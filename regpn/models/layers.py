"""Building blocks shared by the regressors: shared MLPs, set abstraction, encoders, heads.

All point tensors are channels-last, (B, N, C): a shared MLP is then a plain matmul over the
flattened rows, which is the fastest layout for torch on CPU.
"""
from __future__ import annotations

from typing import Sequence

import torch
from torch import nn

from ..ops import ball_query, farthest_point_sample, group, index_points, knn

__all__ = ["SharedMLP", "SetAbstraction", "PointNetEncoder", "PointNet2Encoder", "MLPHead", "HeadBank",
           "scaled", "meridian_features", "resolve_backbone", "fold_batchnorm", "HALF_SIZE", "PAPER_SIZE"]

#: Channel widths of the paper-size PointNet++ SSG backbone (width = 1.0).
PAPER_SA_MLPS = ((64, 64, 128), (128, 128, 256), (256, 512, 1024))
#: Per-point widths of the PointNet baselines (width = 1.0).
POINTNET_MLP = (64, 128, 1024)
#: Hidden sizes of the paper's per-parameter heads (width = 1.0).
PAPER_HEAD_HIDDEN = (512, 128, 64)


def scaled(channels: Sequence[int], width: float) -> tuple[int, ...]:
    """Channel counts times ``width``, rounded, at least 4."""
    return tuple(max(4, int(round(c * width))) for c in channels)


#: Channels of :func:`meridian_features`.
N_MERIDIAN_FEATURES = 4


def meridian_features(x: torch.Tensor) -> torch.Tensor:
    """Per-point spherical coordinates that expose the two profiles of a supershape in its own
    frame: [|p|, elevation atan2(z, rho), sin(azimuth), cos(azimuth)].

    Shapes: x (B, N, 3) -> (B, N, 4)
    """
    rho = torch.hypot(x[..., 0], x[..., 1])
    azimuth = torch.atan2(x[..., 1], x[..., 0])
    return torch.stack([x.norm(dim=-1), torch.atan2(x[..., 2], rho), azimuth.sin(), azimuth.cos()], dim=-1)


class SharedMLP(nn.Module):
    """The same Linear + BatchNorm + ReLU stack applied to every row of the last axis.

    ``final_relu=False`` leaves out the last ReLU, for callers that max-pool next: ReLU is
    monotone, so relu(max(y)) == max(relu(y)) (values and gradients), on far fewer elements.
    Callers pool with ``amax``: ``max(dim=...)`` also computes the argmax indices, measured ~35x slower
    on a (32, 128, 16, 64) tensor pooled over dim 2 (1 thread).

    Shapes: (..., C_in) -> (..., channels[-1])
    """

    def __init__(self, in_channels: int, channels: Sequence[int], final_relu: bool = True):
        super().__init__()
        layers: list[nn.Module] = []
        for c in channels:
            layers += [nn.Linear(in_channels, c, bias=False), nn.BatchNorm1d(c), nn.ReLU(inplace=True)]
            in_channels = c
        if not final_relu:
            layers.pop()
        self.net = nn.Sequential(*layers)
        self.out_channels = in_channels

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        lead = x.shape[:-1]
        return self.net(x.reshape(-1, x.shape[-1])).view(*lead, self.out_channels)

    @property
    def first_weight(self) -> torch.Tensor:
        """Weight (C1, C_in) of the first linear layer."""
        return self.net[0].weight

    @property
    def first_bias(self) -> torch.Tensor | None:
        """Bias (C1,) of the first linear layer: None, except after :func:`fold_batchnorm`."""
        return self.net[0].bias

    def after_first(self, z: torch.Tensor) -> torch.Tensor:
        """The stack minus its first linear layer, on pre-activations z = x @ first_weight.T.

        Shapes: (..., C1) -> (..., channels[-1])
        """
        lead = z.shape[:-1]
        h = z.reshape(-1, z.shape[-1])
        for layer in self.net[1:]:
            h = layer(h)
        return h.view(*lead, self.out_channels)


#: Grouped rows per block of :class:`SetAbstraction` without autograd (16,384 x 64 float32 = 4 MiB).
BLOCK_ROWS = 16384


class SetAbstraction(nn.Module):
    """PointNet++ single-scale set abstraction: FPS centres, neighbourhoods, shared MLP, max-pool.

    Parameters
    ----------
    npoint : number of centres (ignored when ``group_all``)
    radius : ball radius (``grouping="ball"``), in the units of the xyz passed in
    nsample : neighbours per centre
    in_channels : per-point feature channels C (0 for xyz only)
    mlp : shared-MLP widths
    grouping : "ball" (PointNet++) or "knn" (scale-free)
    group_all : one centre at the origin taking all points (absolute xyz + features): the global layer

    The first linear layer is applied before grouping, to the N points and S centres, not to the
    S*K grouped rows: W [x_j - c, f_j] = (W_x x_j + W_f f_j) - W_x c (exact; the usual layout
    is kept in :meth:`forward_reference` for the tests).

    Shapes: xyz (B, N, 3), features (B, N, C) or None
        -> new_xyz (B, npoint, 3) (B, 1, 3 zeros when group_all), new_features (B, npoint, mlp[-1])
    """

    def __init__(self, npoint: int | None, radius: float | None, nsample: int | None, in_channels: int,
                 mlp: Sequence[int], grouping: str = "ball", group_all: bool = False):
        super().__init__()
        if grouping not in ("ball", "knn"):
            raise ValueError(f"grouping must be 'ball' or 'knn', got {grouping!r}")
        self.npoint, self.radius, self.nsample = npoint, radius, nsample
        self.grouping, self.group_all = grouping, group_all
        self.mlp = SharedMLP(3 + in_channels, mlp, final_relu=False)  # ReLU after the max-pool
        self.out_channels = self.mlp.out_channels

    def forward(self, xyz: torch.Tensor, features: torch.Tensor | None = None):
        if self.group_all:
            return self._forward_global(xyz, features)
        new_xyz, nbr = self._neighbourhoods(xyz)
        w, b = self.mlp.first_weight, self.mlp.first_bias  # (C1, 3 + C), (C1,) or None
        pre = xyz @ w[:, :3].t()
        if features is not None:
            pre = pre + features @ w[:, 3:].t()  # (B, N, C1)
        if b is not None:  # a folded BatchNorm's shift, added on N rows rather than S*K
            pre = pre + b
        cen = (new_xyz @ w[:, :3].t()).unsqueeze(2)  # (B, S, 1, C1)
        B, S, K = nbr.shape
        # without autograd, blocks of centres whose (rows, C) tensors stay in the core's cache: 32 clouds x
        # 128 centres x 16 neighbours as 4 blocks of 16,384 rows made the whole prediction ~10 % faster
        # (2 threads); the same values (each centre's max-pool sees the same rows). Training keeps one block
        # (autograd through the blocks measured no faster).
        step = S if torch.is_grad_enabled() else max(1, BLOCK_ROWS // max(1, B * K))
        pooled = [self.mlp.after_first(index_points(pre, nbr[:, s:s + step]) - cen[:, s:s + step]).amax(dim=2)
                  for s in range(0, S, step)]  # (B, step, C) each
        return new_xyz, torch.relu(pooled[0] if len(pooled) == 1 else torch.cat(pooled, dim=1))

    def forward_reference(self, xyz: torch.Tensor, features: torch.Tensor | None = None):
        """Textbook order (group, then the whole MLP); same result as :meth:`forward`."""
        if self.group_all:
            return self._forward_global(xyz, features)
        new_xyz, nbr = self._neighbourhoods(xyz)
        grouped = group(xyz, new_xyz, nbr, features)  # (B, S, K, 3 + C)
        return new_xyz, torch.relu(self.mlp(grouped).amax(dim=2))

    def _forward_global(self, xyz: torch.Tensor, features: torch.Tensor | None):
        grouped = xyz if features is None else torch.cat([xyz, features], dim=-1)
        return xyz.new_zeros(xyz.shape[0], 1, 3), torch.relu(self.mlp(grouped).amax(dim=1, keepdim=True))

    def _neighbourhoods(self, xyz: torch.Tensor):
        new_xyz = index_points(xyz, farthest_point_sample(xyz, self.npoint))
        if self.grouping == "ball":
            nbr = ball_query(self.radius, self.nsample, xyz, new_xyz)
        else:
            nbr = knn(self.nsample, xyz, new_xyz)
        return new_xyz, nbr


def fold_batchnorm(model: nn.Module) -> nn.Module:
    """An inference copy of ``model`` with every ``Linear -> BatchNorm1d`` pair of an ``nn.Sequential``
    folded into one biased Linear (BatchNorm's running statistics: the copy is in eval mode).

    Same outputs up to float rounding (max |diff| ~1e-5 on the shipped model's logits); one pass
    less over the big (B, S, K, C) tensors of set abstraction.
    """
    import copy

    folded = copy.deepcopy(model).eval()
    for seq in folded.modules():
        if not isinstance(seq, nn.Sequential):
            continue
        for i in range(len(seq) - 1):
            lin, bn = seq[i], seq[i + 1]
            if not (isinstance(lin, nn.Linear) and isinstance(bn, nn.BatchNorm1d)):
                continue
            with torch.no_grad():
                scale = bn.weight / torch.sqrt(bn.running_var + bn.eps)
                shift = bn.bias - bn.running_mean * scale
                if lin.bias is not None:
                    shift = shift + lin.bias * scale
                new = nn.Linear(lin.in_features, lin.out_features, bias=True)
                new.weight.copy_(lin.weight * scale[:, None])
                new.bias.copy_(shift)
            seq[i], seq[i + 1] = new, nn.Identity()
    return folded.requires_grad_(False)


class PointNetEncoder(nn.Module):
    """Vanilla PointNet global feature (no T-Nets: the clouds come in the shape's canonical frame).

    Shapes: x (B, N, 3) -> (B, mlp[-1])
    """

    def __init__(self, mlp: Sequence[int] = POINTNET_MLP, in_channels: int = 3):
        super().__init__()
        self.mlp = SharedMLP(in_channels, mlp, final_relu=False)  # ReLU after the max-pool
        self.out_dim = self.mlp.out_channels

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.relu(self.mlp(x).amax(dim=1))


class PointNet2Encoder(nn.Module):
    """PointNet++ SSG backbone: SA1, SA2, then a global SA with max-pool.

    With ``normalize`` each cloud is divided by its mean point norm s before grouping, so the
    radii are in units of s (clouds of the paper preset range from s ~ 1.05 to ~4.6) and the
    local geometry is scale-free; log s is appended to the global feature so the absolute size
    (which depends on the exponents) is not lost. This replaces the usual unit-sphere
    normalisation of the data, which would break the geometric loss in the raw frame.

    Parameters
    ----------
    in_features : extra per-point input channels given to SA1 beside the relative xyz
    width : channel multiplier of :data:`PAPER_SA_MLPS` (1.0 = paper size)
    npoint1, npoint2 : centres of SA1, SA2
    radius1, radius2 : ball radii of SA1, SA2 (units of s when ``normalize``)
    nsample1, nsample2 : neighbours per centre
    grouping : "ball" or "knn"
    meridian : append :func:`meridian_features` of the (normalised) cloud to SA1's input
    fold : axes (a subset of "xyz") whose sign is dropped before anything else, ``"yz"`` for the paper
        preset: its shapes are mirror-symmetric in y and z (r1, r2 use |cos|, |sin|), so the folded cloud
        is the same surface, and the encoder is invariant to those flips by construction while its 512
        points cover a quarter of the surface four times as densely

    Shapes: x (B, N, 3), features (B, N, in_features) or None -> (B, out_dim)
    """

    def __init__(self, in_features: int = 0, width: float = 0.5, npoint1: int = 128, npoint2: int = 32,
                 radius1: float = 0.5, radius2: float = 1.0, nsample1: int = 16, nsample2: int = 16,
                 grouping: str = "ball", normalize: bool = True, meridian: bool = False, fold: str = ""):
        super().__init__()
        mlp1, mlp2, mlp3 = (scaled(m, width) for m in PAPER_SA_MLPS)
        if set(fold) - set("xyz") or len(set(fold)) != len(fold):
            raise ValueError(f"fold must name distinct axes of 'xyz', got {fold!r}")
        self.normalize, self.meridian = normalize, meridian
        self.fold = ["xyz".index(a) for a in fold]
        in_features += N_MERIDIAN_FEATURES * int(meridian)
        self.sa1 = SetAbstraction(npoint1, radius1, nsample1, in_features, mlp1, grouping)
        self.sa2 = SetAbstraction(npoint2, radius2, nsample2, self.sa1.out_channels, mlp2, grouping)
        self.sa3 = SetAbstraction(None, None, None, self.sa2.out_channels, mlp3, group_all=True)
        self.out_dim = self.sa3.out_channels + int(normalize)

    def forward(self, x: torch.Tensor, features: torch.Tensor | None = None) -> torch.Tensor:
        if self.fold:
            x = x.clone()
            x[..., self.fold] = x[..., self.fold].abs()
        if self.normalize:
            s = x.norm(dim=-1).mean(dim=1).clamp_min(1e-8)  # (B,)
            x = x / s.view(-1, 1, 1)
        if self.meridian:
            m = meridian_features(x)
            features = m if features is None else torch.cat([features, m], dim=-1)
        xyz, f = self.sa1(x, features)
        xyz, f = self.sa2(xyz, f)
        _, f = self.sa3(xyz, f)
        g = f.squeeze(1)
        if self.normalize:
            g = torch.cat([g, s.log().unsqueeze(1)], dim=1)
        return g


#: Backbone settings of the default (half-width) PointNet++ regressors.
HALF_SIZE = dict(width=0.5, npoint1=128, npoint2=32, radius1=0.5, radius2=1.0, nsample1=16, nsample2=16)
#: The paper-size backbone (6.8 M weights with the paper's heads; ~2 s per batch-32 step on 2 cores).
PAPER_SIZE = dict(width=1.0, npoint1=256, npoint2=64, radius1=0.4, radius2=0.8, nsample1=32, nsample2=64)


def resolve_backbone(paper_size: bool = False, nsample: int | None = None, **given) -> dict:
    """Backbone settings: explicit (non-None) values over :data:`PAPER_SIZE` / :data:`HALF_SIZE`;
    ``nsample`` sets both nsample1 and nsample2 unless those are given."""
    cfg = dict(PAPER_SIZE if paper_size else HALF_SIZE)
    unknown = set(given) - set(cfg)
    if unknown:
        raise TypeError(f"unknown backbone settings: {', '.join(sorted(unknown))}")
    if nsample is not None:
        cfg.update(nsample1=nsample, nsample2=nsample)
    cfg.update({k: v for k, v in given.items() if v is not None})
    return cfg


class MLPHead(nn.Module):
    """Fully connected head: (Linear + BatchNorm + ReLU [+ Dropout]) per hidden size, linear output.

    Shapes: (B, in_dim) -> (B, out_dim)
    """

    def __init__(self, in_dim: int, hidden: Sequence[int], out_dim: int, dropout: float = 0.0):
        super().__init__()
        layers: list[nn.Module] = []
        for h in hidden:
            layers += [nn.Linear(in_dim, h, bias=False), nn.BatchNorm1d(h), nn.ReLU(inplace=True)]
            if dropout > 0:
                layers.append(nn.Dropout(dropout))
            in_dim = h
        layers.append(nn.Linear(in_dim, out_dim))
        self.net = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


class HeadBank(nn.Module):
    """One independent :class:`MLPHead` per task on a shared feature, outputs concatenated.

    Shapes: (B, in_dim) -> (B, sum(out_dims))
    """

    def __init__(self, in_dim: int, hidden: Sequence[int], out_dims: Sequence[int], dropout: float = 0.0):
        super().__init__()
        self.heads = nn.ModuleList(MLPHead(in_dim, hidden, d, dropout) for d in out_dims)
        self.out_dims = tuple(out_dims)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.cat([h(x) for h in self.heads], dim=-1)
