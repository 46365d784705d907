"""Who is near whom: every car's ``K`` nearest neighbours, their positions along a route, leaders.

The controllers only look at the pairs ``(i, j)`` of a car ``i`` and one of its ``K`` nearest
cars ``j``. Pair tensors come in one of two layouts: ``[W, Q, K]`` (row ``i`` first) or
``[K, W, Q]`` (``Neighbors.k_first``; the per-car ``[W, Q]`` tensors then broadcast along the
outer dimension, which CPU kernels vectorize).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import torch

from mazone.core.geometry.road import RouteSet
from mazone.core.state import VehicleState
from mazone.core.tensor_ops import INF, amin_first, as_float, fmask, materialize, take

Smallest = Callable[..., tuple[torch.Tensor, torch.Tensor]]
"""A k-smallest selection ``(d2 [..., N], k, sorted=False) -> (values [..., k], indices [..., k])``
(:func:`smallest` or :func:`smallest_compiled`)."""

BIT_SELECT_MIN_NUMEL = 4096
"""Inputs of at least this many elements are selected on their float32 bit patterns as int32
(:func:`smallest`; the same order for non-negative floats, cheaper for ``topk`` on CPU) or, in a
compiled engine, by the selection network; smaller ones go to ``topk`` as they are."""

NETWORK_MAX_WIRES = 48
"""The widest rows a compiled engine selects with :func:`network_smallest` (its comparators grow
as ``n log^2 n``, and so does the compile time); wider ones use ``topk``."""


@dataclass
class Neighbors:
    """The ``K`` nearest other cars of every row: the only pairs the controllers look at.

    Attributes:
        idx: ``[W, Q, K]`` slot index of each neighbour of the ``Q`` rows (``[K, W, Q]`` when
            ``k_first``).
        valid: same shape, the neighbour exists (alive, not the car itself) and the car is alive.
        k_first: the neighbour dimension comes first.
    """

    idx: torch.Tensor
    valid: torch.Tensor
    k_first: bool = False
    _flat: tuple[int, torch.Tensor] | None = field(default=None, repr=False)
    _valid_f: torch.Tensor | None = field(default=None, repr=False)

    def reset_caches(self) -> None:
        """Drop the flat gather index derived from :attr:`idx` (after it was overwritten in place,
        as a snapshot load does)."""
        self._flat = None

    @property
    def valid_f(self) -> torch.Tensor:
        """:attr:`valid` as a float32 0 / 1 mask (cached)."""
        if self._valid_f is None:
            self._valid_f = as_float(self.valid)
        return self._valid_f

    @property
    def dim(self) -> int:
        """The neighbour dimension (for reductions over the neighbours)."""
        return 0 if self.k_first else -1

    def row(self, x: torch.Tensor) -> torch.Tensor:
        """A per-row ``[W, Q]`` tensor, broadcastable against the pair tensors."""
        return x.unsqueeze(0) if self.k_first else x.unsqueeze(-1)

    def gather(self, x: torch.Tensor) -> torch.Tensor:
        """A per-slot ``[W, V]`` tensor at the neighbours, in the pair layout."""
        if self.k_first:
            if self._flat is None or self._flat[0] != x.shape[1]:
                _, w_n, _ = self.idx.shape
                base = torch.arange(w_n, device=self.idx.device).view(1, w_n, 1) * x.shape[1]
                self._flat = (x.shape[1], self.idx + base)
            return take(x, self._flat[1])
        w_n, q_n, k = self.idx.shape
        return x.gather(1, self.idx.reshape(w_n, q_n * k)).reshape(w_n, q_n, k)

    def select(self, wsel: torch.Tensor) -> Neighbors:
        """The lists of the worlds ``wsel`` (a fresh ``Neighbors``)."""
        if self.k_first:
            return Neighbors(idx=self.idx[:, wsel], valid=self.valid[:, wsel], k_first=True)
        return Neighbors(idx=self.idx[wsel], valid=self.valid[wsel])


def pick(nb: Neighbors, k: torch.Tensor) -> torch.Tensor:
    """Slot index ``[W, Q]`` of the neighbour of rank ``k [W, Q]``."""
    if nb.k_first:
        return nb.idx.gather(0, k.unsqueeze(0)).squeeze(0)
    return nb.idx.gather(2, k.unsqueeze(2)).squeeze(2)


# ---------------------------------------------------------------------------------- selection
def smallest(d2: torch.Tensor, k: int, sorted: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
    """``torch.topk(d2, k, dim=-1, largest=False)`` for non-negative ``d2`` (``inf`` allowed); large
    float32 inputs select on their bit patterns as int32 (the values come back as float32)."""
    if d2.dtype != torch.float32 or d2.numel() < BIT_SELECT_MIN_NUMEL:
        return torch.topk(d2, k, dim=-1, largest=False, sorted=sorted)
    bits, idx = torch.topk(d2.contiguous().view(torch.int32), k, dim=-1, largest=False, sorted=sorted)
    return bits.view(torch.float32), idx


def smallest_compiled(d2: torch.Tensor, k: int, sorted: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`smallest` for a compiled engine: large inputs of at most :data:`NETWORK_MAX_WIRES`
    columns through :func:`network_smallest` (one fused loop of elementwise ``min`` / ``max``
    instead of ``topk``; sorted)."""
    if d2.dtype == torch.float32 and d2.numel() >= BIT_SELECT_MIN_NUMEL and d2.shape[-1] <= NETWORK_MAX_WIRES:
        return network_smallest(d2, k)
    return smallest(d2, k, sorted)


def smallest_for(compiled: bool) -> Smallest:
    """The k-smallest selection of an engine (``compiled``: :func:`smallest_compiled`)."""
    return smallest_compiled if compiled else smallest


def selection_network(n: int, k: int) -> list[tuple[int, int, bool, bool]]:
    """The comparators of Batcher's odd-even merge sort on ``n`` wires that its ``k`` first
    outputs depend on, in order: ``(a, b, keep_min, keep_max)`` puts ``min`` on wire ``a`` (if
    ``keep_min``) and ``max`` on wire ``b > a`` (if ``keep_max``). The network is built for the
    next power of two; wires from ``n`` on would hold ``+inf``, so their comparators are dropped."""
    size = 1
    while size < n:
        size *= 2
    comps = []
    p = 1
    while p < size:
        step = p
        while step >= 1:
            for j in range(step % p, size - step, 2 * step):
                for i in range(min(step, size - j - step)):
                    if (i + j) // (2 * p) == (i + j + step) // (2 * p):
                        comps.append((i + j, i + j + step))
            step //= 2
        p *= 2
    live, kept = set(range(k)), []
    for a, b in reversed([c for c in comps if c[1] < n]):
        if a in live or b in live:
            kept.append((a, b, a in live, b in live))
            live |= {a, b}
    return kept[::-1]


def network_smallest(d2: torch.Tensor, k: int) -> tuple[torch.Tensor, torch.Tensor]:
    """``torch.topk(d2, k, dim=-1, largest=False, sorted=True)`` for non-negative float32 ``d2``
    (``inf`` allowed; at most 65,536 columns) through :func:`selection_network`, elementwise
    ``min`` / ``max`` on the columns. Each key packs a value's bit pattern (the same order as the
    value) above its column index, so equal values come out in column order and every index is
    exact."""
    n = d2.shape[-1]
    key = d2.contiguous().view(torch.int32).to(torch.int64).bitwise_left_shift(16)
    key = key | torch.arange(n, device=d2.device)
    cols = list(key.unbind(-1))
    for a, b, keep_min, keep_max in selection_network(n, k):
        lo, hi = cols[a], cols[b]
        if keep_min:
            cols[a] = torch.minimum(lo, hi)
        if keep_max:
            cols[b] = torch.maximum(lo, hi)
    out = materialize(torch.stack(cols[:k], -1))  # computed once, not inlined into every reader
    return out.bitwise_right_shift(16).to(torch.int32).view(torch.float32), out & 0xFFFF


def self_infinity(v_n: int, device: torch.device) -> torch.Tensor:
    """``[V, V]``: ``inf`` on the diagonal, 0 elsewhere (a car is not its own neighbour)."""
    return torch.diag(torch.full((v_n,), float("inf"), device=device))


def find_neighbors(st: VehicleState, k: int, k_first: bool = False, select: Smallest = smallest) -> Neighbors:
    """The ``k`` nearest alive cars of every slot (by centre distance, chosen by ``select``);
    ``k_first``: in the ``[K, W, V]`` layout (the same lists, transposed)."""
    v_n = st.x.shape[1]
    k = max(1, min(k, v_n - 1))
    dx = st.x.unsqueeze(1) - st.x.unsqueeze(2)
    dy = st.y.unsqueeze(1) - st.y.unsqueeze(2)
    # Empty slots and the car itself at infinity: adding 0 / inf is exact and cheaper than a mask
    # (in place: one [W, V, V] buffer; 0 / inf added one after the other give the same sums).
    inf = float("inf")
    d2 = (
        dx.mul_(dx)
        .add_(dy.mul_(dy))
        .add_(torch.where(st.alive, 0.0, inf).unsqueeze(1))
        .add_(self_infinity(v_n, st.x.device))
    )
    dist, idx = select(d2, k)
    valid = torch.isfinite(dist) & st.alive.unsqueeze(2)
    if k_first:
        return Neighbors(idx=idx.permute(2, 0, 1).contiguous(), valid=valid.permute(2, 0, 1).contiguous(), k_first=True)
    return Neighbors(idx=idx, valid=valid)


# ---------------------------------------------------------------------------------- path positions
def lane_coordinates(st: VehicleState, routes: RouteSet) -> tuple[torch.Tensor, ...]:
    """Per car: lane index and arc length on that lane, for its route and its previous route."""
    idx = routes.point_index(st.s)
    lane = routes.gather(routes.lane_id, st.route, idx)
    local = st.s - routes.gather(routes.lane_start_s, st.route, idx)
    lane_p = routes.gather(routes.lane_id, st.prev_route, idx)
    local_p = st.s - routes.gather(routes.lane_start_s, st.prev_route, idx)
    return lane, local, lane_p, local_p


@dataclass
class NeighborLanes:
    """The neighbours' lane coordinates in the pair layout of one :class:`Neighbors`: what
    :func:`path_positions` reads that does not depend on the route asked about (computed once
    for the several candidate routes MOBIL asks about).

    Attributes:
        lane, lane_p: int32 lane on the neighbour's route and on the route it comes from.
        local: arc length [m] on its lane (``nan`` off the route's lanes).
        local_p: arc length [m] on the lane it comes from (``nan`` unless it changes lanes).
        route: int32 route of the neighbour; rear: arc length [m] of its rear; s: of its centre.
    """

    lane: torch.Tensor
    lane_p: torch.Tensor
    local: torch.Tensor
    local_p: torch.Tensor
    route: torch.Tensor
    rear: torch.Tensor
    s: torch.Tensor


def neighbor_lanes(st: VehicleState, routes: RouteSet, nb: Neighbors) -> NeighborLanes:
    """:class:`NeighborLanes` of ``nb`` in the state ``st``."""
    lane, local, lane_p, local_p = lane_coordinates(st, routes)
    nan = float("nan")
    changing = st.prev_route != st.route
    # int32 lane / route ids: index_select takes them, half the bytes of int64 on the pair tensors.
    return NeighborLanes(
        lane=nb.gather(lane.clamp(min=0).int()),
        lane_p=nb.gather(lane_p.clamp(min=0).int()),
        local=nb.gather(torch.where(lane >= 0, local, nan)),
        local_p=nb.gather(torch.where(changing & (lane_p >= 0), local_p, nan)),
        route=nb.gather(st.route.int()),
        rear=nb.gather(st.s - st.length / 2),
        s=nb.gather(st.s),
    )


def path_positions(
    st: VehicleState,
    routes: RouteSet,
    route_q: torch.Tensor,
    nb: Neighbors | None = None,
    lanes: NeighborLanes | None = None,
) -> torch.Tensor:
    """Arc length [m] of other cars along the routes ``route_q [W, Q]``.

    With ``nb`` the result is the pair layout of ``nb`` (``[W, Q, K]`` or ``[K, W, Q]``) for each
    row's neighbours (``lanes``: their :func:`neighbor_lanes`, computed when not given), else
    ``[W, Q, V]`` for every car. ``nan`` where the other car's lane (or, during a lane change, the
    lane it comes from) is not on the route. Exact for cars on shared lanes (uses lane offsets).
    """
    if nb is not None:
        return _path_positions_nb(routes, route_q, nb, neighbor_lanes(st, routes, nb) if lanes is None else lanes)
    lane, local, lane_p, local_p = lane_coordinates(st, routes)
    changing = st.prev_route != st.route
    lane, local, lane_p, local_p, changing = (t.unsqueeze(1) for t in (lane, local, lane_p, local_p, changing))
    off = routes.lane_offset
    rq = route_q.unsqueeze(2)
    base = rq * routes.lane_offset.shape[1]
    s_q = take(off, base + lane.clamp(min=0)) + local
    s_q = torch.where(lane >= 0, s_q, float("nan"))
    s_p = take(off, base + lane_p.clamp(min=0)) + local_p
    use_p = changing & (lane_p >= 0) & torch.isnan(s_q)
    s_q = torch.where(use_p, s_p, s_q)
    # A car that took another branch from the same lane is still in the way until the branches part.
    route_j = st.route.unsqueeze(1)
    s_j = st.s.unsqueeze(1)
    rear_j = s_j - st.length.unsqueeze(1) / 2
    until = take(routes.shared_until, rq * routes.num_routes + route_j)
    return torch.where(torch.isnan(s_q) & (rear_j < until), s_j, s_q)


def _path_positions_nb(routes: RouteSet, route_q: torch.Tensor, nb: Neighbors, lanes: NeighborLanes) -> torch.Tensor:
    """:func:`path_positions` at the neighbours ``nb``: the same values, built without
    ``torch.where`` on the pair tensors (per-car masks folded into ``nan`` first, then float
    0 / 1 masks; every blend ``x * 1 + y * 0`` of finite values is exact)."""
    off = routes.lane_offset
    base = nb.row(route_q.int() * off.shape[1])
    a = take(off, lanes.lane + base).add_(lanes.local)
    b = take(off, lanes.lane_p + base).add_(lanes.local_p)
    # A car that took another branch from the same lane is still in the way until the branches part.
    until = take(routes.shared_until, lanes.route + nb.row(route_q.int() * routes.num_routes))
    # a if a is a number, else b if b is, else s if the branches have not parted yet, else nan.
    not_a = fmask(torch.ne, a, a, a)
    not_b = fmask(torch.ne, b, b, b)
    not_c = fmask(torch.ge, lanes.rear, until, a)  # not (rear < until)
    val = torch.mul(lanes.s, 1 - not_c).mul_(not_b).add_(b.nan_to_num_(nan=0.0).mul_(1 - not_b))
    val.mul_(not_a).add_(a.nan_to_num_(nan=0.0).mul_(1 - not_a))
    none = not_a.mul_(not_b).mul_(not_c)
    return val.div_(none.neg_().add_(1))  # 0 / 0 = nan where none applies, else val / 1


# ---------------------------------------------------------------------------------- leaders
def leaders(
    valid: torch.Tensor, s_q: torch.Tensor, s_i: torch.Tensor, dim: int = -1
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Nearest car ahead and behind along a path.

    Args:
        valid: ``[W, V, K]`` which candidates exist (bool or float 0 / 1).
        s_q: ``[W, V, K]`` positions [m] of the candidates on each car's path (``nan`` off the path).
        s_i: ``[W, V]`` position [m] of each car on that path.
        dim: the candidate dimension (``Neighbors.dim``: 0 for ``[K, W, V]`` tensors).

    Returns:
        ``(d_front, k_front, d_rear, k_rear)``: centre distances [m] (``INF`` when none) and the
        candidate index along ``dim`` (the first of equal ones).
    """
    d, vf, d0 = _offsets(valid, s_q, s_i, dim)
    d_front, k_front = _nearest(d, vf, d0, torch.gt, dim)
    d_rear, k_rear = _nearest(d, vf, -d0, torch.le, dim)
    return d_front, k_front, d_rear, k_rear


def leader(
    valid: torch.Tensor, s_q: torch.Tensor, s_i: torch.Tensor, dim: int = -1
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(d_front, k_front)`` of :func:`leaders` (the same values, without the search behind)."""
    d, vf, d0 = _offsets(valid, s_q, s_i, dim)
    return _nearest(d, vf, d0, torch.gt, dim)


def _offsets(
    valid: torch.Tensor, s_q: torch.Tensor, s_i: torch.Tensor, dim: int
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The candidates' offsets ``d`` [m] along the path (finite or ``nan``), ``valid`` as floats,
    and ``d`` with ``nan`` as 0."""
    d = s_q - s_i.unsqueeze(0 if dim == 0 else -1)
    return d, as_float(valid), torch.nan_to_num(d, nan=0.0)


def _nearest(
    d: torch.Tensor, vf: torch.Tensor, dist: torch.Tensor, side: Callable[..., torch.Tensor], dim: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """``torch.where(valid & side(d, 0), dist, INF).min(dim)`` through float masks (``nan``
    compares false; every blend of finite values is exact)."""
    q = vf * fmask(side, d, 0.0, d)
    return amin_first(dist * q + (1 - q) * INF, dim)
