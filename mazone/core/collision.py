"""Batched oriented-box collision detection (broad phase by bounding circles, exact by SAT)."""

from __future__ import annotations

import torch


def box_corners(
    x: torch.Tensor, y: torch.Tensor, heading: torch.Tensor, length: torch.Tensor, width: torch.Tensor
) -> torch.Tensor:
    """Corners ``[..., 4, 2]`` [m] of oriented boxes, counter-clockwise in the heading frame."""
    c, s = torch.cos(heading), torch.sin(heading)
    hl, hw = length / 2, width / 2
    lx = torch.stack([hl, -hl, -hl, hl], -1)
    ly = torch.stack([hw, hw, -hw, -hw], -1)
    cx = x.unsqueeze(-1) + lx * c.unsqueeze(-1) - ly * s.unsqueeze(-1)
    cy = y.unsqueeze(-1) + lx * s.unsqueeze(-1) + ly * c.unsqueeze(-1)
    return torch.stack([cx, cy], -1)


def boxes_overlap(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Exact separating-axis test between oriented boxes.

    Args:
        a, b: ``[..., 5]`` boxes ``(x, y, heading, length, width)`` [m, m, rad, m, m].

    Returns:
        ``[...]`` bool, True where the boxes' interiors intersect.
    """
    ha, hb = a[..., 2], b[..., 2]
    trig = torch.cos(ha), torch.sin(ha), torch.cos(hb), torch.sin(hb)
    return _overlap(a, b, *trig)


def _overlap(
    a: torch.Tensor, b: torch.Tensor, ca: torch.Tensor, sa: torch.Tensor, cb: torch.Tensor, sb: torch.Tensor
) -> torch.Tensor:
    """:func:`boxes_overlap` with the headings' cosines and sines given (a compiled engine computes
    them once per car, not once per pair).

    The separating-axis test on the four box axes in closed form: the boxes are apart along a unit
    axis ``u`` iff ``|d . u| >= r_a(u) + r_b(u)``, with ``d`` the centre offset and ``r(u)`` a
    box's half extent along ``u`` (``half_length |axis . u| + half_width |normal . u|``); touching
    boxes do not overlap. About 30 operations a pair instead of projecting 8 corners on 4 axes."""
    dx, dy = b[..., 0] - a[..., 0], b[..., 1] - a[..., 1]
    hla, hwa, hlb, hwb = a[..., 3] / 2, a[..., 4] / 2, b[..., 3] / 2, b[..., 4] / 2
    return overlap_parts(dx, dy, hla, hwa, hlb, hwb, ca, sa, cb, sb)


def overlap_parts(
    dx: torch.Tensor,
    dy: torch.Tensor,
    hla: torch.Tensor,
    hwa: torch.Tensor,
    hlb: torch.Tensor,
    hwb: torch.Tensor,
    ca: torch.Tensor,
    sa: torch.Tensor,
    cb: torch.Tensor,
    sb: torch.Tensor,
) -> torch.Tensor:
    """:func:`_overlap` on its parts: the centre offset ``(dx, dy)`` of box b from box a, the half
    lengths and half widths, and the headings' cosines and sines (broadcastable tensors)."""
    p = (ca * cb + sa * sb).abs()  # |u_a . u_b| = |v_a . v_b|
    q = (sa * cb - ca * sb).abs()  # |u_a . v_b| = |v_a . u_b|
    apart = (dx * ca + dy * sa).abs() >= hla + hlb * p + hwb * q
    apart |= (dy * ca - dx * sa).abs() >= hwa + hlb * q + hwb * p
    apart |= (dx * cb + dy * sb).abs() >= hlb + hla * p + hwa * q
    apart |= (dy * cb - dx * sb).abs() >= hwb + hla * q + hwa * p
    return ~apart


def pairwise_collisions(
    x: torch.Tensor,
    y: torch.Tensor,
    heading: torch.Tensor,
    length: torch.Tensor,
    width: torch.Tensor,
    alive: torch.Tensor,
) -> torch.Tensor:
    """Which vehicles overlap another vehicle of the same world.

    All inputs ``[W, V]``. Candidate pairs come from a bounding-circle broad phase over the
    ``[W, V, V]`` upper triangle; only those go through the exact test.

    Returns:
        ``[W, V]`` bool: the slot collides with at least one other alive slot.
    """
    wi, i, j = collision_partners(x, y, heading, length, width, alive)
    hit = torch.zeros(x.shape, dtype=torch.bool, device=x.device)
    hit[wi, i] = True
    hit[wi, j] = True
    return hit


def collision_partners(
    x: torch.Tensor,
    y: torch.Tensor,
    heading: torch.Tensor,
    length: torch.Tensor,
    width: torch.Tensor,
    alive: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Colliding pairs ``(world, i, j)`` with ``i < j`` (see :func:`pairwise_collisions`)."""
    radius = 0.5 * torch.sqrt(length * length + width * width)
    dx = x.unsqueeze(2) - x.unsqueeze(1)
    dy = y.unsqueeze(2) - y.unsqueeze(1)
    reach = radius.unsqueeze(2) + radius.unsqueeze(1)
    cand = (dx * dx + dy * dy < reach * reach) & alive.unsqueeze(2) & alive.unsqueeze(1)
    cand = torch.triu(cand, diagonal=1)
    wi, i, j = cand.nonzero(as_tuple=True)
    if wi.numel() == 0:
        return wi, i, j
    box = torch.stack([x, y, heading, length, width], -1)
    overlap = boxes_overlap(box[wi, i], box[wi, j])
    return wi[overlap], i[overlap], j[overlap]


def neighbor_collisions(
    x: torch.Tensor,
    y: torch.Tensor,
    heading: torch.Tensor,
    length: torch.Tensor,
    width: torch.Tensor,
    idx: torch.Tensor,
    valid: torch.Tensor,
    k_first: bool = False,
) -> torch.Tensor:
    """:meth:`mazone.accel.base.PairOps.collisions` in torch (the reference's), with the candidate
    pairs ``idx`` / ``valid`` in the ``[W, V, K]`` layout, or ``[K, W, V]`` with ``k_first`` (the
    same pairs, so the same result: a slot's flag does not depend on the order of its pairs).

    Every pair goes through the broad phase and the exact test (fixed shapes: the same code eager
    and compiled; the native kernel tests the candidates only).
    """
    if not k_first:
        idx, valid = idx.permute(2, 0, 1), valid.permute(2, 0, 1)
    k, w_n, v_n = idx.shape
    flat = (idx + torch.arange(w_n, device=idx.device).view(1, w_n, 1) * v_n).reshape(-1)

    def at_j(t: torch.Tensor) -> torch.Tensor:
        return t.reshape(-1).index_select(0, flat).view(k, w_n, v_n)

    radius = 0.5 * torch.sqrt(length * length + width * width)
    dx, dy = at_j(x) - x, at_j(y) - y
    reach = at_j(radius) + radius
    cand = valid & (dx * dx + dy * dy < reach * reach)
    c, s = torch.cos(heading), torch.sin(heading)
    half_l, half_w = length / 2, width / 2
    hit = cand & overlap_parts(dx, dy, half_l, half_w, at_j(half_l), at_j(half_w), c, s, at_j(c), at_j(s))
    hit_f = hit.float()
    partner = torch.zeros(w_n * v_n, device=x.device).index_add_(0, flat, hit_f.reshape(-1))
    return (hit_f.amax(0) > 0) | (partner.view(w_n, v_n) > 0)
