"""SuperGlue (Sarlin, DeTone, Malisiewicz, Rabinovich, CVPR 2020), written for gsmap.

Parameter names follow the official release (superglue_outdoor.pth /
superglue_indoor.pth of SuperGluePretrainedNetwork) so the files load with
`load_state_dict(strict=True)`:

- `kenc.encoder.*`: keypoint encoder, an MLP of 1x1 Conv1d layers
  (3 -> 32 -> 64 -> 128 -> 256 -> D) with BatchNorm1d + ReLU between them, on
  (normalised x, y, detection score); its output is added to the descriptor.
- `gnn.layers.{i}.attn.{proj.0-2, merge}`, `gnn.layers.{i}.mlp.*`: 18 attentional
  propagation layers alternating self and cross attention (9 pairs), 4 heads;
  each layer computes a message by multi-head attention and updates
  x <- x + MLP([x, message]) (2D -> 2D -> D).
- `final_proj`: a 1x1 Conv1d before the D^-1/2-scaled inner product scores.
- `bin_score`: the learned dustbin score of the optimal transport.

Matching: log-domain Sinkhorn on the (M+1)x(N+1) score matrix with dustbins
(marginals 1 for points, N resp. M for the dustbins, normalised by M+N),
then mutual argmax over the real rows/columns and a threshold on the
assignment probability.

Head layout: the official release splits channels as view(B, D/H, H, N),
i.e. channel c = d * H + h. Keep that, or the trained weights mean nothing.
"""
from __future__ import annotations

import torch
from torch import nn


def mlp(channels: list[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(1, len(channels)):
        layers.append(nn.Conv1d(channels[i - 1], channels[i], kernel_size=1, bias=True))
        if i < len(channels) - 1:
            layers.append(nn.BatchNorm1d(channels[i]))
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


def normalize_keypoints(kp: torch.Tensor, width: int, height: int) -> torch.Tensor:
    """kp [B,N,2] pixels -> centred and scaled by 0.7 * max(width, height) (SuperGlue's convention)."""
    size = kp.new_tensor([float(width), float(height)])
    return (kp - size / 2) / (0.7 * size.max())


class KeypointEncoder(nn.Module):
    def __init__(self, dim: int, layers: list[int]):
        super().__init__()
        self.encoder = mlp([3] + layers + [dim])
        nn.init.constant_(self.encoder[-1].bias, 0.0)

    def forward(self, kp: torch.Tensor, scores: torch.Tensor) -> torch.Tensor:
        """kp [B,N,2] normalised, scores [B,N] -> [B,D,N]."""
        return self.encoder(torch.cat([kp.transpose(1, 2), scores[:, None]], dim=1))


class MultiHeadAttention(nn.Module):
    def __init__(self, heads: int, dim: int):
        super().__init__()
        assert dim % heads == 0
        self.heads = heads
        self.head_dim = dim // heads
        self.merge = nn.Conv1d(dim, dim, kernel_size=1)
        self.proj = nn.ModuleList([nn.Conv1d(dim, dim, kernel_size=1) for _ in range(3)])

    def forward(self, q: torch.Tensor, k: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        """q [B,D,N], k and v [B,D,M] -> [B,D,N]."""
        b = q.shape[0]
        q, k, v = (p(x).view(b, self.head_dim, self.heads, -1) for p, x in zip(self.proj, (q, k, v)))
        att = torch.einsum("bdhn,bdhm->bhnm", q, k) / self.head_dim ** 0.5
        out = torch.einsum("bhnm,bdhm->bdhn", att.softmax(dim=-1), v)
        return self.merge(out.reshape(b, self.head_dim * self.heads, -1))


class AttentionalPropagation(nn.Module):
    def __init__(self, dim: int, heads: int = 4):
        super().__init__()
        self.attn = MultiHeadAttention(heads, dim)
        self.mlp = mlp([2 * dim, 2 * dim, dim])
        nn.init.constant_(self.mlp[-1].bias, 0.0)

    def forward(self, x: torch.Tensor, source: torch.Tensor) -> torch.Tensor:
        return self.mlp(torch.cat([x, self.attn(x, source, source)], dim=1))


class AttentionalGNN(nn.Module):
    def __init__(self, dim: int, layer_types: list[str]):
        super().__init__()
        self.types = list(layer_types)
        self.layers = nn.ModuleList([AttentionalPropagation(dim, 4) for _ in self.types])

    def forward(self, d0: torch.Tensor, d1: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        for layer, kind in zip(self.layers, self.types):
            s0, s1 = (d1, d0) if kind == "cross" else (d0, d1)
            d0, d1 = d0 + layer(d0, s0), d1 + layer(d1, s1)
        return d0, d1


def log_optimal_transport(scores: torch.Tensor, bin_score: torch.Tensor, iters: int) -> torch.Tensor:
    """scores [B,M,N] -> log assignment [B,M+1,N+1] (dustbin row/column last), scaled by M+N."""
    b, m, n = scores.shape
    bins0 = bin_score.expand(b, m, 1)
    bins1 = bin_score.expand(b, 1, n)
    corner = bin_score.expand(b, 1, 1)
    Z = torch.cat([torch.cat([scores, bins0], -1), torch.cat([bins1, corner], -1)], 1)
    norm = -torch.log(scores.new_tensor(float(m + n)))
    log_mu = torch.cat([norm.expand(m), (torch.log(scores.new_tensor(float(n))) + norm)[None]])
    log_nu = torch.cat([norm.expand(n), (torch.log(scores.new_tensor(float(m))) + norm)[None]])
    log_mu, log_nu = log_mu[None].expand(b, -1), log_nu[None].expand(b, -1)
    u = torch.zeros_like(log_mu)
    v = torch.zeros_like(log_nu)
    for _ in range(iters):
        u = log_mu - torch.logsumexp(Z + v[:, None, :], dim=2)
        v = log_nu - torch.logsumexp(Z + u[:, :, None], dim=1)
    return Z + u[:, :, None] + v[:, None, :] - norm


class SuperGlueNet(nn.Module):
    def __init__(self, descriptor_dim: int = 256, keypoint_encoder: tuple[int, ...] = (32, 64, 128, 256),
                 n_layer_pairs: int = 9):
        super().__init__()
        self.descriptor_dim = descriptor_dim
        self.kenc = KeypointEncoder(descriptor_dim, list(keypoint_encoder))
        self.gnn = AttentionalGNN(descriptor_dim, ["self", "cross"] * n_layer_pairs)
        self.final_proj = nn.Conv1d(descriptor_dim, descriptor_dim, kernel_size=1, bias=True)
        self.register_parameter("bin_score", nn.Parameter(torch.tensor(1.0)))

    def forward(self, kp0, scores0, desc0, size0, kp1, scores1, desc1, size1, *,
                sinkhorn_iterations: int = 50, match_threshold: float = 0.2):
        """kp [1,N,2] pixels, scores [1,N], desc [1,D,N], size (w,h) ->
        (matches0 [N0] index into 1 or -1, confidence0 [N0])."""
        n0, n1 = kp0.shape[1], kp1.shape[1]
        if n0 == 0 or n1 == 0:
            return (torch.full((n0,), -1, dtype=torch.long), torch.zeros(n0))
        d0 = desc0 + self.kenc(normalize_keypoints(kp0, *size0), scores0)
        d1 = desc1 + self.kenc(normalize_keypoints(kp1, *size1), scores1)
        d0, d1 = self.gnn(d0, d1)
        m0, m1 = self.final_proj(d0), self.final_proj(d1)
        sc = torch.einsum("bdn,bdm->bnm", m0, m1) / self.descriptor_dim ** 0.5
        Z = log_optimal_transport(sc, self.bin_score, sinkhorn_iterations)[0, :-1, :-1]
        max0, max1 = Z.max(1), Z.max(0)
        i0, i1 = max0.indices, max1.indices
        mutual0 = i1[i0] == torch.arange(n0, device=Z.device)
        conf0 = torch.where(mutual0, max0.values.exp(), torch.zeros_like(max0.values))
        valid0 = mutual0 & (conf0 > match_threshold)
        matches0 = torch.where(valid0, i0, torch.full_like(i0, -1))
        return matches0, conf0
