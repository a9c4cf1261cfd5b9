"""Capsule layers for segmentation: squash, Psquash, two routings, convolutional and
deconvolutional capsules (thesis §2.3.1, §3.1.1, Eq. 2.7–2.9 and 3.1–3.6).

A capsule layer holds ``T`` capsule *types* on an ``H × W`` grid; each capsule carries a
payload of ``D`` numbers, so a layer's tensor is ``[B, T, D, H, W]``. Two kinds of payload:

* ``"pose-appearance"`` (the thesis' capsule, Fig. 3.3): a ``d × d`` pose matrix ``P``
  followed by a ``d × d`` appearance matrix ``A``, ``D = 2 d²``. Pose is normalised by
  Psquash (Eq. 3.5), appearance by squash (Eq. 3.4).
* ``"vector"`` (CapVec, Sabour et al. 2017; SegCaps, LaLonde & Bagci 2018): one vector
  of ``D`` numbers, normalised by squash (Eq. 2.9).

Routing is local (SegCaps): a parent at ``(x, y)`` only hears the child capsules of every
type in its ``k × k`` window, and a type's transformation is shared over the grid but not
across types, which is a grouped convolution with one group per child type. The window is
summed into one vote per child type (SegCaps' convolutional capsule), so a vote is a
linear map of the window; for ``k = 1`` it is exactly Eq. 3.1/3.2's matrix products'
general linear form. Routing then weighs those votes (Eq. 2.7–2.8 or 3.6).

Upstream ideas: SegCaps (github.com/lalonderodney/SegCaps, Apache-2.0) for local routing
and deconvolutional capsules; coordinate addition from matrix capsules with EM routing
(Hinton, Sabour, Frosst 2018). Code written here from the equations.
"""
from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

__all__ = ["CAPSULE_KINDS", "ROUTINGS", "ConvCapsule", "capsule_nonlinearity", "dynamic_routing",
           "psquash", "squash", "vs_agreement", "vs_routing"]

CAPSULE_KINDS = ("pose-appearance", "vector")
EPS = 1e-7


def squash(s: torch.Tensor, dim: int = 2) -> torch.Tensor:
    """Eq. 2.9 (and Eq. 3.4): ``v = |s|² / (1 + |s|²) · s / |s|`` along ``dim``; ``|v| < 1``."""
    norm2 = (s * s).sum(dim, keepdim=True)
    return s * (norm2 / (1.0 + norm2) / torch.sqrt(norm2 + EPS))


def psquash(p: torch.Tensor, dim: int = 2) -> torch.Tensor:
    """Eq. 3.5: ``Psquash(P) = P / max|P|``, the largest entry along ``dim`` scaled to ±1."""
    return p / (p.abs().amax(dim, keepdim=True) + EPS)


def capsule_nonlinearity(s: torch.Tensor, kind: str, dim: int = 2) -> torch.Tensor:
    """Squash a payload ``s`` (``D`` along ``dim``): Psquash on the pose half and squash on
    the appearance half for ``"pose-appearance"`` (Eq. 3.3–3.4), squash for ``"vector"``."""
    if kind == "vector":
        return squash(s, dim)
    pose, appearance = s.chunk(2, dim)
    return torch.cat([psquash(pose, dim), squash(appearance, dim)], dim)


def vs_agreement(votes: torch.Tensor, parents: torch.Tensor, kind: str) -> torch.Tensor:
    """Eq. 3.6: ``c = <P_vote, P_n>_F · <A_vote, A_n>_F`` (a plain dot product for vectors).

    Args:
        votes: ``[B, Ci, Co, D, H, W]``.
        parents: ``[B, Co, D, H, W]``.

    Returns:
        ``[B, Ci, Co, 1, H, W]``.
    """
    product = votes * parents.unsqueeze(1)  # [B, Ci, Co, D, H, W]
    if kind == "vector":
        return product.sum(3, keepdim=True)
    pose, appearance = product.chunk(2, 3)  # each [B, Ci, Co, D/2, H, W]
    return pose.sum(3, keepdim=True) * appearance.sum(3, keepdim=True)


def vs_routing(votes: torch.Tensor, iterations: int, kind: str) -> tuple[torch.Tensor, torch.Tensor]:
    """The thesis' VS routing (§3.1.1, Eq. 3.3–3.6).

    Every child starts with weight ``α = sigmoid(0) = 0.5``; each iteration forms the
    parents from the weighted votes (Eq. 3.3–3.4), then sets ``α = sigmoid(c)`` from the
    agreement ``c`` of Eq. 3.6. Unlike dynamic routing, the weights of one child are not a
    softmax over parents: a child may support several parents, or none.

    Args:
        votes: ``[B, Ci, Co, D, H, W]``.
        iterations: Number of parent computations (≥ 1; 1 = no feedback).
        kind: One of :data:`CAPSULE_KINDS`.

    Returns:
        ``(parents [B, Co, D, H, W], weights [B, Ci, Co, 1, H, W])``, the weights those
        parents were formed with.
    """
    weights = torch.full_like(votes[:, :, :, :1], 0.5)
    for step in range(iterations):
        parents = capsule_nonlinearity((weights * votes).sum(1), kind)  # [B, Co, D, H, W]
        if step < iterations - 1:
            weights = torch.sigmoid(vs_agreement(votes, parents, kind))
    return parents, weights


def dynamic_routing(votes: torch.Tensor, iterations: int, kind: str) -> tuple[torch.Tensor, torch.Tensor]:
    """Dynamic routing by agreement (Sabour et al. 2017; Eq. 2.7–2.9).

    Logits ``b`` start at 0; each iteration takes ``c = softmax_parents(b)`` (Eq. 2.7),
    ``v = squash(Σ_i c u)`` (Eq. 2.9) and adds the agreement ``u · v`` to ``b`` (Eq. 2.8).

    Args and returns as :func:`vs_routing` (weights are the couplings ``c``).
    """
    logits = torch.zeros_like(votes[:, :, :, :1])
    for step in range(iterations):
        couplings = logits.softmax(2)  # [B, Ci, Co, 1, H, W], sums to 1 over parents
        parents = capsule_nonlinearity((couplings * votes).sum(1), kind)  # [B, Co, D, H, W]
        if step < iterations - 1:
            logits = logits + (votes * parents.unsqueeze(1)).sum(3, keepdim=True)
    return parents, couplings


#: The routings by name: ``routing(votes, iterations, kind) -> (parents, weights)``.
ROUTINGS = {"vs": vs_routing, "dynamic": dynamic_routing}


class ConvCapsule(nn.Module):
    """A convolutional (or, with ``transposed=True``, deconvolutional) capsule layer.

    Votes (Eq. 3.1–3.2): a grouped (transposed) convolution, one group per child type, maps
    each child type's ``k × k`` window to a vote for every parent type. For pose-appearance
    capsules the pose part of the vote has no bias (Eq. 3.1 is linear), the appearance part
    has one (``b_{i-n}`` of Eq. 3.2, moved through the linear map), and, with
    ``coord_add``, the parent's normalised image coordinates ``(x, y)`` are added to the
    first two entries of the right-hand column of each pose vote ("image coordinates are
    combined with each T^P", §3.1.1, as coordinate addition in EM routing). Vector capsules
    have a bias on the whole vote and no coordinates (SegCaps). Routing then forms the
    parents (Eq. 3.3–3.6 or 2.7–2.9).

    Args:
        in_types, in_dim: Child types ``Ci`` and payload length.
        out_types, out_dim: Parent types ``Co`` and payload length.
        kernel_size: ``k``; odd for ``transposed=False``. Deconvolutions use ``k = 2 s``.
        stride: Spatial stride (downsampling, or upsampling when ``transposed``).
        kind: One of :data:`CAPSULE_KINDS`.
        routing: A key of :data:`ROUTINGS`.
        iterations: Routing iterations.
        coord_add: Add coordinates to pose votes (pose-appearance only).
        transposed: A deconvolutional capsule (§3.1.1) that upsamples by ``stride``.
    """

    def __init__(self, in_types: int, in_dim: int, out_types: int, out_dim: int, kernel_size: int = 3,
                 stride: int = 1, kind: str = "pose-appearance", routing: str = "vs", iterations: int = 3,
                 coord_add: bool = True, transposed: bool = False) -> None:
        super().__init__()
        assert kind in CAPSULE_KINDS, f"kind {kind!r} not in {CAPSULE_KINDS}"
        assert routing in ROUTINGS, f"routing {routing!r} not in {sorted(ROUTINGS)}"
        assert iterations >= 1, "at least one routing iteration"
        if kind == "pose-appearance":
            for dim in (in_dim, out_dim):
                half = dim // 2
                assert dim % 2 == 0 and round(half ** 0.5) ** 2 == half, \
                    f"pose-appearance payload {dim} is not 2 d² (a pose and an appearance d × d matrix)"
        self.in_types, self.out_types, self.out_dim = in_types, out_types, out_dim
        self.kind, self.iterations, self.routing = kind, iterations, ROUTINGS[routing]
        self.coord_add = coord_add and kind == "pose-appearance"
        conv = nn.ConvTranspose2d if transposed else nn.Conv2d
        padding = (kernel_size - stride) // 2 if transposed else kernel_size // 2
        assert not transposed or kernel_size == 2 * stride, "deconvolutional capsules use k = 2 × stride"
        assert transposed or kernel_size % 2 == 1, "convolutional capsules use an odd kernel"
        self.votes = conv(in_types * in_dim, in_types * out_types * out_dim, kernel_size, stride,
                          padding, groups=in_types, bias=False)
        biased = out_dim // 2 if kind == "pose-appearance" else out_dim  # appearance half only
        self.bias = nn.Parameter(torch.zeros(in_types, out_types, biased, 1, 1))

    def compute_votes(self, x: torch.Tensor) -> torch.Tensor:
        """Child capsules ``[B, Ci, D_in, H, W]`` → votes ``[B, Ci, Co, D_out, H', W']``."""
        b, ci, d, h, w = x.shape
        votes = self.votes(x.reshape(b, ci * d, h, w))  # [B, Ci*Co*D, H', W']
        votes = votes.unflatten(1, (ci, self.out_types, self.out_dim))  # [B, Ci, Co, D, H', W']
        pad = votes.shape[3] - self.bias.shape[2]
        bias = F.pad(self.bias, (0, 0, 0, 0, pad, 0))  # [Ci, Co, D, 1, 1], zeros on the pose half
        if self.coord_add:
            bias = bias + self._coordinates(votes.shape[-2:], votes.device, votes.dtype)
        return votes + bias

    def _coordinates(self, size: torch.Size, device, dtype) -> torch.Tensor:
        """``[D, H, W]`` zeros but for x and y in [0, 1] at pose entries (0, d-1) and (1, d-1)."""
        h, w = size
        d = round((self.out_dim // 2) ** 0.5)
        coords = torch.zeros(self.out_dim, h, w, device=device, dtype=dtype)
        coords[d - 1] = torch.linspace(0, 1, w, device=device, dtype=dtype).expand(h, w)
        coords[2 * d - 1] = torch.linspace(0, 1, h, device=device, dtype=dtype)[:, None].expand(h, w)
        return coords

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Child capsules ``[B, Ci, D_in, H, W]`` → parent capsules ``[B, Co, D_out, H', W']``."""
        parents, _ = self.routing(self.compute_votes(x), self.iterations, self.kind)
        return parents
