"""Batched scripted-traffic controllers: IDM, lane/route following, MOBIL, right of way, emergency braking.

Every function works on ``[W, V]`` state tensors and ``[W, V, V]`` pair tensors (row ``i`` is the
controlled car, column ``j`` the other one); there is no loop over vehicles or worlds.

Parameters follow highway-env (``IDMVehicle``, ``ControlledVehicle``) unless noted.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import torch

from mazone.core.collision import overlap_parts
from mazone.core.geometry.conflicts import ConflictTable
from mazone.core.geometry.road import RouteSet, realize, take, wrap_to_pi
from mazone.core.state import VehicleState

INF = 1e6


def fmask(
    op: Callable[..., torch.Tensor], a: torch.Tensor | float, b: torch.Tensor | float, like: torch.Tensor
) -> torch.Tensor:
    """The comparison ``op(a, b)`` (``torch.gt``, ``torch.lt``, ...) as a float32 0 / 1 tensor of
    ``like``'s shape (the broadcast shape). On CPU a comparison that writes float32 is about 4x
    faster than one that writes bool, and float masks combine by ``*`` (and), ``maximum`` (or),
    ``1 - m`` (not) and ``amax`` (any) without the slow ``torch.where`` / ``bool.any``."""
    return op(a, b, out=torch.empty(like.shape, dtype=torch.float32, device=like.device))


def as_float(mask: torch.Tensor) -> torch.Tensor:
    """A bool mask as float32 0 / 1 (through ``uint8``: about 7x faster than ``mask.float()`` on CPU)."""
    if mask.dtype != torch.bool:
        return mask
    if torch.compiler.is_compiling():  # the compiler fuses the cast (no byte view: see COMPILE_OPTIONS)
        return mask.to(torch.float32)
    return mask.view(torch.uint8).to(torch.float32)


def any_along(mask: torch.Tensor, dim: int) -> torch.Tensor:
    """``mask.any(dim)`` for a bool mask, as the ``amax`` of its bytes (several times faster on CPU)."""
    if torch.compiler.is_compiling():
        return mask.any(dim)
    return mask.view(torch.uint8).amax(dim).view(torch.bool)


_DESCENDING: dict = {}


def amin_first(x: torch.Tensor, dim: int) -> tuple[torch.Tensor, torch.Tensor]:
    """``torch.min(x, dim)`` (value and the first index of the minimum) for nan-free ``x``, through
    ``amin`` and an equality mask (``min`` with indices is several times slower on CPU)."""
    m = x.amin(dim, keepdim=True)
    n = x.shape[dim]
    d = dim % x.dim()
    key = (n, d, x.dim(), x.device)
    compiling = torch.compiler.is_compiling()  # compiled: a constant of the graph (no cache guard)
    w = None if compiling else _DESCENDING.get(key)
    if w is None:
        shape = [1] * x.dim()
        shape[d] = n
        w = torch.arange(n, 0, -1, dtype=torch.float32, device=x.device).view(shape)
        if not compiling:
            _DESCENDING[key] = w
    first = n - (fmask(torch.eq, x, m, x) * w).amax(dim).long()
    return m.squeeze(d), first


@dataclass(frozen=True)
class IDMParams:
    """Longitudinal and lateral controller constants (highway-env's values unless noted)."""

    acc_max: float = 6.0
    """Maximum acceleration command [m/s^2] (``IDMVehicle.ACC_MAX``)."""
    brake_max: float = 8.0
    """Maximum braking [m/s^2] (mazone: emergency braking beyond highway-env's symmetric clip)."""
    comfort_acc_max: float = 3.0
    """IDM maximum acceleration ``a`` [m/s^2] (``COMFORT_ACC_MAX``)."""
    comfort_acc_min: float = -5.0
    """IDM comfortable deceleration ``-b`` [m/s^2] (``COMFORT_ACC_MIN``)."""
    distance_wanted: float = 10.0
    """Jam distance between centres ``d0`` [m] (``DISTANCE_WANTED = 5 + LENGTH``)."""
    delta: float = 4.0
    """Velocity exponent [-] (``DELTA``)."""
    tau_pursuit: float = 0.1
    """Look-ahead time of the heading reference [s] (``TAU_PURSUIT``)."""
    kp_lateral: float = 1 / 0.6
    """Lateral position gain [1/s] (``KP_LATERAL``)."""
    kp_heading: float = 1 / 0.2
    """Heading gain [1/s] (``KP_HEADING``)."""
    max_steering: float = math.pi / 3
    """Steering clip [rad] (``MAX_STEERING_ANGLE``)."""
    politeness: float = 0.0
    """MOBIL politeness [-] (``POLITENESS``)."""
    lane_change_min_gain: float = 0.2
    """MOBIL acceleration gain threshold [m/s^2] (``LANE_CHANGE_MIN_ACC_GAIN``)."""
    lane_change_max_braking: float = 2.0
    """MOBIL maximum braking imposed on the new follower [m/s^2]."""
    lane_change_delay: float = 1.0
    """Time between lane-change decisions [s] (``LANE_CHANGE_DELAY``)."""
    stop_margin: float = 1.0
    """Front-bumper distance kept before a stop line when yielding [m] (mazone)."""
    gap_margin: float = 1.0
    """Time margin between two cars' occupancy of a conflict zone [s] (mazone)."""
    yield_horizon: float = 6.0
    """Cars reaching the conflict later than this are ignored [s] (mazone)."""
    emergency_horizon: float = 1.5
    """Horizon of the constant-velocity collision check [s] (mazone)."""
    emergency_margin: float = 1.0
    """Lateral margin of the collision check [m] (mazone)."""
    emergency_min_speed: float = 2.0
    """Speed at least assumed for the car itself in the collision check [m/s] (mazone)."""


def not_zero(x: torch.Tensor, eps: float = 1e-2) -> torch.Tensor:
    """highway-env's ``utils.not_zero``: keep the sign, bound the magnitude away from zero."""
    return torch.where(x.abs() > eps, x, torch.where(x >= 0, torch.full_like(x, eps), torch.full_like(x, -eps)))


def idm_free(v: torch.Tensor, v_des: torch.Tensor, p: IDMParams) -> torch.Tensor:
    """Free-road IDM term ``a (1 - (v / v0)^delta)`` [m/s^2]."""
    return p.comfort_acc_max * (1 - torch.pow(v.clamp(min=0) / not_zero(v_des).abs(), p.delta))


def idm_interaction(
    v: torch.Tensor,
    dv: torch.Tensor,
    d: torch.Tensor,
    time_wanted: torch.Tensor,
    d0: torch.Tensor | float,
    p: IDMParams,
) -> torch.Tensor:
    """IDM interaction term ``a (d* / d)^2`` [m/s^2] for centre distance ``d`` and closing speed ``dv``."""
    ab = -p.comfort_acc_max * p.comfort_acc_min
    d_star = d0 + v * time_wanted + v * dv / (2 * math.sqrt(ab))
    return p.comfort_acc_max * torch.pow(d_star.clamp(min=0) / not_zero(d), 2)


def steering_control(st: VehicleState, routes: RouteSet, lateral: torch.Tensor, p: IDMParams) -> torch.Tensor:
    """highway-env's ``ControlledVehicle.steering_control`` towards the centreline of ``st.route``.

    Args:
        lateral: ``[W, V]`` offset from the target route's centreline [m] (positive right).

    Returns:
        ``[W, V]`` steering angle [rad].
    """
    idx = routes.point_index(st.s + st.speed * p.tau_pursuit)
    future_heading = routes.gather(routes.heading, st.route, idx)
    lat_speed_cmd = -p.kp_lateral * lateral
    heading_cmd = torch.asin(torch.clamp(lat_speed_cmd / not_zero(st.speed), -1, 1))
    heading_ref = future_heading + torch.clamp(heading_cmd, -math.pi / 4, math.pi / 4)
    heading_rate_cmd = p.kp_heading * wrap_to_pi(heading_ref - st.heading)
    slip = torch.asin(torch.clamp(st.length / 2 / not_zero(st.speed) * heading_rate_cmd, -1, 1))
    # float32 asin(+-1) lands just past +-pi/2, where tan flips sign: stay inside.
    slip = slip.clamp(-math.pi / 2 + 1e-3, math.pi / 2 - 1e-3)
    steer = torch.atan(2 * torch.tan(slip))
    return torch.clamp(steer, -p.max_steering, p.max_steering)


@dataclass
class Neighbors:
    """The ``K`` nearest other cars of every slot: the only pairs the controllers look at.

    Attributes:
        idx: ``[W, Q, K]`` slot index of each neighbour of the ``Q`` rows (``[K, W, Q]`` when
            ``k_first``).
        valid: same shape, the neighbour exists (alive, not the car itself) and the car is alive.
        k_first: the neighbour dimension comes first. Pair tensors ``[K, W, Q]`` broadcast the
            per-row ``[W, Q]`` tensors along the outer dimension, which CPU kernels vectorize
            (about 3x faster per op than broadcasting along an inner ``K`` of 10).
    """

    idx: torch.Tensor
    valid: torch.Tensor
    k_first: bool = False
    _cache: dict = field(default_factory=dict, repr=False)
    _flat: torch.Tensor | None = field(default=None, repr=False)
    _valid_f: torch.Tensor | None = field(default=None, repr=False)

    def reset_caches(self) -> None:
        """Drop the values derived from :attr:`idx` (after it was overwritten in place, as a
        snapshot load does): the gather cache and the flat gather index."""
        self._cache.clear()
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
        """Gather a per-slot ``[W, V]`` tensor at the neighbours (uncached)."""
        x = realize(x)
        if self.k_first:
            if self._flat is None or self._flat[0] != x.shape[1]:
                k, w_n, q_n = self.idx.shape
                base = torch.arange(w_n, device=self.idx.device).view(1, w_n, 1) * x.shape[1]
                self._flat = (x.shape[1], self.idx + base)
            return take(x, self._flat[1])
        w_n, v_n, k = self.idx.shape
        return x.gather(1, self.idx.reshape(w_n, v_n * k)).reshape(w_n, v_n, k)

    def take(self, x: torch.Tensor) -> torch.Tensor:
        """Gather a per-slot ``[W, V]`` tensor at the neighbours: the pair layout (``[W, Q, K]``
        or ``[K, W, Q]``).

        Gathers of the same tensor are cached: a ``Neighbors`` lives for one control step, during
        which the state is not modified.
        """
        if torch.compiler.is_compiling():  # the compiler merges repeated gathers itself
            return self.gather(x)
        key = id(x)
        hit = self._cache.get(key)
        if hit is not None and hit[0] is x:
            return hit[1]
        out = self.gather(x)
        self._cache[key] = (x, out)
        return out

    def pair_slots(self, sel: torch.Tensor, v_n: int) -> tuple[torch.Tensor, torch.Tensor]:
        """Flat indices ``sel`` into the pair layout -> ``(row, col)``: the car ``i`` of each pair
        and its neighbour ``j``, both as flat slot indices ``w * V + v`` (for :func:`take`)."""
        w_n = self.idx.shape[1] if self.k_first else self.idx.shape[0]
        row = sel % (w_n * v_n) if self.k_first else sel // self.idx.shape[-1]
        col = take(self.idx, sel) + torch.div(row, v_n, rounding_mode="floor") * v_n
        return row, col

    def select(self, wsel: torch.Tensor) -> Neighbors:
        """The lists of the worlds ``wsel`` (a fresh, uncached ``Neighbors``)."""
        if self.k_first:
            return Neighbors(idx=self.idx[:, wsel], valid=self.valid[:, wsel], k_first=True)
        return Neighbors(idx=self.idx[wsel], valid=self.valid[wsel])

    def last(self) -> tuple[torch.Tensor, torch.Tensor]:
        """``(idx, valid)`` in the ``[W, Q, K]`` layout (views)."""
        if self.k_first:
            return self.idx.permute(1, 2, 0), self.valid.permute(1, 2, 0)
        return self.idx, self.valid


def smallest(d2: torch.Tensor, k: int, sorted: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
    """``torch.topk(d2, k, dim=-1, largest=False)`` for non-negative ``d2`` (``inf`` allowed).

    Large inputs select on the float32 bit patterns as int32 (same order for non-negative
    floats), which ``topk`` does about 1.5x faster on CPU; the values come back as float32.
    Compiled, large inputs go through a selection network (:func:`network_smallest`).
    """
    if d2.dtype != torch.float32 or d2.numel() < 4096:  # small: one op less
        return torch.topk(d2, k, dim=-1, largest=False, sorted=sorted)
    if torch.compiler.is_compiling() and d2.shape[-1] <= NETWORK_MAX_WIRES:
        return network_smallest(d2, k)
    bits, idx = torch.topk(d2.contiguous().view(torch.int32), k, dim=-1, largest=False, sorted=sorted)
    return bits.view(torch.float32), idx


NETWORK_MAX_WIRES = 48
"""The widest rows a compiled engine selects with :func:`network_smallest` (its comparators grow
as ``n log^2 n``); wider ones use ``topk``. A review measured (1 thread, k = 8): 0.32 against
0.69 ms for ``topk`` at 44 columns (the highway's 4 + 40 slots), 1.69 against 1.29 ms at 128
(about 1,000 comparators, 48 s to compile)."""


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
    ``min`` / ``max`` on the columns: compiled, one fused loop, about 3.5x faster than ``topk``
    on ``[1024, 20, 20]``. Each key packs a value's bit pattern (the same order as the value)
    above its column index, so equal values come out in column order and every index is exact."""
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
    out = realize(torch.stack(cols[:k], -1))  # computed once, not inlined into every reader
    return out.bitwise_right_shift(16).to(torch.int32).view(torch.float32), out & 0xFFFF


_SELF_INFINITY: dict = {}


def self_infinity(v_n: int, device: torch.device) -> torch.Tensor:
    """``[V, V]``: ``inf`` on the diagonal, 0 elsewhere (cached)."""
    if torch.compiler.is_compiling():  # a constant of the graph (a cache lookup would be a guard)
        return torch.diag(torch.full((v_n,), float("inf"), device=device))
    key = (v_n, device)
    if key not in _SELF_INFINITY:
        _SELF_INFINITY[key] = torch.diag(torch.full((v_n,), float("inf"), device=device))
    return _SELF_INFINITY[key]


def find_neighbors(st: VehicleState, k: int, k_first: bool = False) -> Neighbors:
    """The ``k`` nearest alive cars of every slot (by centre distance); ``k_first``: in the
    ``[K, W, V]`` layout (the same lists, transposed)."""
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
    dist, idx = smallest(d2, k)
    valid = torch.isfinite(dist) & st.alive.unsqueeze(2)
    if k_first:
        return Neighbors(idx=idx.permute(2, 0, 1).contiguous(), valid=valid.permute(2, 0, 1).contiguous(), k_first=True)
    return Neighbors(idx=idx, valid=valid)


def lane_coordinates(st: VehicleState, routes: RouteSet) -> tuple[torch.Tensor, ...]:
    """Per car: lane index and arc length on that lane, for its route and its previous route."""
    idx = routes.point_index(st.s)
    lane = routes.gather(routes.lane_id, st.route, idx)
    local = st.s - routes.gather(routes.lane_start_s, st.route, idx)
    lane_p = routes.gather(routes.lane_id, st.prev_route, idx)
    local_p = st.s - routes.gather(routes.lane_start_s, st.prev_route, idx)
    return lane, local, lane_p, local_p


def path_positions(
    st: VehicleState,
    routes: RouteSet,
    route_q: torch.Tensor,
    nb: Neighbors | None = None,
    coords: tuple[torch.Tensor, ...] | None = None,
) -> torch.Tensor:
    """Arc length of other cars along the routes ``route_q [W, Q]``.

    With ``nb`` (then ``Q == V``) the result is the pair layout of ``nb`` (``[W, V, K]`` or
    ``[K, W, V]``) for each car's neighbours, else
    ``[W, Q, V]`` for every car. ``nan`` where the other car's lane (or, during a lane change, the
    lane it comes from) is not on the route. Exact for cars on shared lanes (uses lane offsets).
    """
    lane, local, lane_p, local_p = coords if coords is not None else lane_coordinates(st, routes)
    changing = st.prev_route != st.route
    if nb is not None:
        return _path_positions_nb(st, routes, route_q, nb, lane, local, lane_p, local_p, changing, coords is not None)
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


def _path_positions_nb(
    st: VehicleState,
    routes: RouteSet,
    route_q: torch.Tensor,
    nb: Neighbors,
    lane: torch.Tensor,
    local: torch.Tensor,
    lane_p: torch.Tensor,
    local_p: torch.Tensor,
    changing: torch.Tensor,
    cached: bool,
) -> torch.Tensor:
    """:func:`path_positions` at the neighbours ``nb``: the same values, built without
    ``torch.where`` on the pair tensors (per-car masks folded into per-car ``nan`` first, then
    float 0 / 1 masks; every blend ``x * 1 + y * 0`` of finite values is exact)."""
    off = routes.lane_offset
    if torch.compiler.is_compiling():
        # The same values with plain selects (a if a number, else b if a number, else s_j before
        # the branches part, else nan): the float-mask form below is faster eagerly, but compiled
        # it measured 2x slower (4.2 against 2.1 ms with the leader search, 1,024 worlds).
        nan = float("nan")
        rq = nb.row(route_q)
        a = take(off, nb.gather(lane.clamp(min=0)) + rq * off.shape[1]) + nb.gather(torch.where(lane >= 0, local, nan))
        local_p = torch.where(changing & (lane_p >= 0), local_p, nan)
        b = take(off, nb.gather(lane_p.clamp(min=0)) + rq * off.shape[1]) + nb.gather(local_p)
        until = take(routes.shared_until, nb.gather(st.route) + rq * routes.num_routes)
        c = torch.where(nb.gather(st.s - st.length / 2) < until, nb.gather(st.s), nan)
        return torch.where(torch.isnan(a), torch.where(torch.isnan(b), c, b), a)
    # The per-neighbour lookups that do not depend on route_q: shared by the calls that pass the
    # same coords on the same nb (MOBIL asks for several candidate routes).
    key = ("path_positions", id(lane))
    hit = nb._cache.get(key) if cached else None
    if hit is not None and hit[0] is lane:
        lane_j, lane_pj, local_j, local_pj, route_j, rear_j = hit[1]
    else:
        nan = float("nan")
        # Per car [W, V]: its arc length on its lane (nan off the route's lanes) and on the lane
        # it comes from (nan unless changing lanes); int32 lane / route ids (index_select takes
        # them: half the bytes of int64 on the pair tensors).
        lane_j = nb.gather(lane.clamp(min=0).int())
        lane_pj = nb.gather(lane_p.clamp(min=0).int())
        local_j = nb.gather(torch.where(lane >= 0, local, nan))
        local_pj = nb.gather(torch.where(changing & (lane_p >= 0), local_p, nan))
        route_j = nb.gather(st.route.int())
        rear_j = nb.gather(st.s - st.length / 2)
        if cached:
            nb._cache[key] = (lane, (lane_j, lane_pj, local_j, local_pj, route_j, rear_j))
    base = nb.row(route_q.int() * off.shape[1])
    a = take(off, lane_j + base).add_(local_j)
    b = take(off, lane_pj + base).add_(local_pj)
    # A car that took another branch from the same lane is still in the way until the branches part.
    s_j = nb.take(st.s)
    until = take(routes.shared_until, route_j + nb.row(route_q.int() * routes.num_routes))
    # a if a is a number, else b if b is, else s_j if the branches have not parted yet, else nan:
    # float 0 / 1 masks, in place (every blend x * 1 + y * 0 of finite values is exact).
    not_a = fmask(torch.ne, a, a, a)
    not_b = fmask(torch.ne, b, b, b)
    not_c = fmask(torch.ge, rear_j, until, a)  # not (rear_j < until)
    val = torch.mul(s_j, 1 - not_c).mul_(not_b).add_(b.nan_to_num_(nan=0.0).mul_(1 - not_b))
    val.mul_(not_a).add_(a.nan_to_num_(nan=0.0).mul_(1 - not_a))
    none = not_a.mul_(not_b).mul_(not_c)
    return val.div_(none.neg_().add_(1))  # 0 / 0 = nan where none applies, else val / 1


def leaders(
    valid: torch.Tensor, s_q: torch.Tensor, s_i: torch.Tensor, dim: int = -1
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Nearest car ahead and behind along a path.

    Args:
        valid: ``[W, V, K]`` which candidates exist.
        s_q: ``[W, V, K]`` positions of the candidates on each car's path (``nan`` off the path).
        s_i: ``[W, V]`` position of each car on that path.
        dim: the candidate dimension (``Neighbors.dim``: 0 for ``[K, W, V]`` tensors).

    Returns:
        ``(d_front, k_front, d_rear, k_rear)``: centre distances [m] (``INF`` when none) and the
        candidate index along ``dim``.
    """
    return _leaders(valid, s_q, s_i, dim, rear=True)  # type: ignore[return-value]


def leader(
    valid: torch.Tensor, s_q: torch.Tensor, s_i: torch.Tensor, dim: int = -1
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(d_front, k_front)`` of :func:`leaders` (the same values, without the search behind)."""
    return _leaders(valid, s_q, s_i, dim, rear=False)  # type: ignore[return-value]


def _leaders(valid: torch.Tensor, s_q: torch.Tensor, s_i: torch.Tensor, dim: int, rear: bool) -> tuple:
    d = s_q - s_i.unsqueeze(0 if dim == 0 else -1)
    # Small batches: fewer ops; compiled: plain selects (the float masks below measured slower).
    if d.numel() < 4096 or torch.compiler.is_compiling():
        ok = valid.bool() & ~torch.isnan(d)
        d_front, k_front = torch.where(ok & (d > 0), d, INF).min(dim)
        if not rear:
            return d_front, k_front
        d_rear, k_rear = torch.where(ok & (d <= 0), -d, INF).min(dim)
        return d_front, k_front, d_rear, k_rear
    # torch.where(valid & (d > 0), d, INF).min(dim) (and the same behind) through float masks:
    # d is finite or nan, and nan compares false.
    vf = as_float(valid)
    d0 = torch.nan_to_num(d, nan=0.0)
    q_f = vf * fmask(torch.gt, d, 0.0, d)
    d_front, k_front = amin_first(d0 * q_f + (1 - q_f) * INF, dim)
    if not rear:
        return d_front, k_front
    q_r = vf * fmask(torch.le, d, 0.0, d)
    d_rear, k_rear = amin_first(-d0 * q_r + (1 - q_r) * INF, dim)
    return d_front, k_front, d_rear, k_rear


def path_leader(
    st: VehicleState, routes: RouteSet, nb: Neighbors, native: bool = False
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(d_front, k_front)``: :func:`leader` of the neighbours' :func:`path_positions` along each
    car's own route. ``native``: in :mod:`mazone.core.native`'s kernel (the same values; the
    caller checks that it is loaded and the tensors are on the CPU)."""
    if not (native and nb.k_first):
        s_q = path_positions(st, routes, st.route, nb)
        return leader(nb.valid_f, s_q, st.s, nb.dim)
    w_n, v_n = st.s.shape
    k_n = nb.idx.shape[0]
    lane, local, lane_p, local_p = lane_coordinates(st, routes)
    per_car = (lane, local, lane_p, local_p, st.prev_route != st.route, st.route, st.route, st.s, st.length)
    d_front, k_front = torch.ops.mazone_native.path_leader(
        nb.idx.reshape(k_n, -1).contiguous(),
        nb.valid.reshape(k_n, -1).contiguous(),
        *(t.reshape(-1).contiguous() for t in per_car),
        routes.lane_offset,
        routes.shared_until,
        v_n,
    )
    return d_front.view(w_n, v_n), k_front.view(w_n, v_n)


def pick(nb: Neighbors, k: torch.Tensor) -> torch.Tensor:
    """Slot index ``[W, V]`` of candidate ``k [W, V]``."""
    if nb.k_first:
        return nb.idx.gather(0, k.unsqueeze(0)).squeeze(0)
    return nb.idx.gather(2, k.unsqueeze(2)).squeeze(2)


COMPACT_MIN_PAIRS = 32768
"""A compiled engine compacts the pair masks of :class:`PairCompaction` from this many pairs on
(about 160 worlds of the intersection's 20 slots x 10 neighbours)."""
CROSSING_ROWS = 1 / 16
"""Rows of the compacted list of the crossing test (:func:`emergency_brake`), as a fraction of the
neighbour pairs. Measured at 1,024 worlds: 1.0 % of the pairs need it on average and 2.1 % at most
with random learned actions, 2.2 % and 3.2 % with scripted ones."""


class PairCompaction:
    """Fixed-size lists of the pairs that need a costly test, for a compiled engine (no
    data-dependent shapes): :meth:`select` returns the flat indices of the first ``rows`` pairs of a
    mask (``torch.nonzero_static``), so that the test runs on those rows only instead of on every
    pair, and records whether the mask had more. A caller whose lists overflowed computes again on
    every pair (the same per-pair arithmetic on the same values: the same decisions).

    Args:
        min_pairs: masks with fewer pairs are not compacted (:meth:`rows` gives ``None``): a small
            batch's counts vary too much for a fixed fraction, and its dense test is cheap.
    """

    def __init__(self, min_pairs: int | None = None) -> None:
        self.min_pairs = COMPACT_MIN_PAIRS if min_pairs is None else min_pairs
        self.flags: list[torch.Tensor] = []

    def rows(self, n_pairs: int, fraction: float) -> int | None:
        """The rows of a list for a mask of ``n_pairs`` pairs: ``fraction`` of them, rounded up
        to 64 (``None``: below :attr:`min_pairs`, test every pair)."""
        if n_pairs < self.min_pairs:
            return None
        return min(n_pairs, -(-math.ceil(n_pairs * fraction) // 64) * 64)  # 0 for fraction 0

    def select(self, mask: torch.Tensor, rows: int) -> tuple[torch.Tensor, torch.Tensor]:
        """``(sel [rows], ok [rows])``: the flat indices of the first ``rows`` set pairs of ``mask``
        in order; past the set ones ``ok`` is False and ``sel`` the last pair (a valid index for
        gathers: the caller drops those rows)."""
        n = mask.numel()
        sel = torch.nonzero_static(mask.reshape(-1), size=rows, fill_value=n).squeeze(1)
        self.flags.append(mask.sum() > rows)
        return sel.clamp(max=n - 1), sel < n

    @staticmethod
    def mark(n: int, index: torch.Tensor, flags: torch.Tensor) -> torch.Tensor:
        """``[n]`` bool: True at the entries ``index`` whose ``flags`` are set (a listed test's
        results written back). Only True is written, so repeated indices cannot conflict; rows
        not flagged write to one extra element, dropped."""
        at = torch.where(flags, index, torch.full_like(index, n))
        out = torch.zeros(n + 1, dtype=torch.bool, device=index.device)
        return out.index_put((at,), torch.ones_like(at, dtype=torch.bool))[:n]

    def overflow(self) -> torch.Tensor | None:
        """0-dim bool: a list had more pairs than rows (``None``: nothing was compacted)."""
        if not self.flags:
            return None
        out = self.flags[0]
        for f in self.flags[1:]:
            out = out | f
        return out


@dataclass
class Control:
    """Scripted controls for every slot and what the right-of-way logic decided."""

    accel: torch.Tensor
    steer: torch.Tensor
    must_yield: torch.Tensor
    """``[W, V]`` bool: the car holds at its stop line for a car with right of way."""


def right_of_way(
    st: VehicleState,
    routes: RouteSet,
    conf: ConflictTable,
    p: IDMParams,
    nb: Neighbors,
    d_front: torch.Tensor,
    prev_yield: torch.Tensor,
    follow: bool = False,
    native: bool = False,
) -> tuple[torch.Tensor, torch.Tensor] | tuple[torch.Tensor, torch.Tensor, tuple[torch.Tensor, torch.Tensor]]:
    """Which cars must hold at their stop line, and where every car must hold.

    Car ``i`` (before its stop line and still able to stop there) yields to a neighbour ``j`` when
    their routes conflict, their predicted occupancy intervals of the conflict zone overlap (with
    :attr:`IDMParams.gap_margin`), and ``j`` has right of way: by the table, because ``j`` is
    committed (past its stop line, or pulling away from it after deciding to go), or, between two
    cars both waiting at their lines, because ``j`` has waited longer (first come, first served:
    this also breaks the four-way deadlock of the right-hand rule). Only the first car of each
    queue counts: a car whose leader is nearer than the conflict zone cannot reach it first
    (otherwise the cars queued behind a waiting car would block everyone). Committed cars still
    hold before a conflict zone another car occupies. Occupancy times use effective speeds: ``i``
    going now at ``max(v, (v + v_lim) / 2)``, ``j`` arriving at its fastest ``max(v, 0.6 v_lim)``
    and leaving at its slowest ``max(v, 0.25 v_lim, 2 m/s)``.

    Args:
        nb: the neighbour lists; d_front: ``[W, V]`` distance to the path leader [m];
        prev_yield: the previous step's decision.
        native: run the pair tests in :mod:`mazone.core.native`'s kernel (the same decisions; the
            caller checks that it is loaded and the tensors are on the CPU; not with ``follow``).

        follow: also return, for the cars whose route has no stop line (a merge: the through lane),
            the car they yield to as a leader to follow: ``(d_lead [W, V], j_lead [W, V])``, its
            centre distance along the car's route (its arc length mapped through the conflict
            zone's entries; ``INF``: none) and slot. Such a car cannot hold at a line; it lets the
            other car in ahead of it instead.

    Returns:
        ``(must_yield [W, V] bool, hold_s [W, V])``: ``hold_s`` is the arc length [m] the car's front
        must stay behind: its stop line when it yields, else the entry of an occupied conflict zone
        (``INF``: none); with ``follow``, ``(must_yield, hold_s, (d_lead, j_lead))``.
    """
    r_n = routes.num_routes
    w_n, v_n = st.s.shape
    route32 = st.route.int()  # int32 lookups: half the bytes of int64 on the pair tensors
    exists = take(conf.exists, nb.gather(route32).add_(nb.row(route32 * r_n))) & nb.valid
    half = st.length / 2
    stop = routes.stop_s[st.route]
    cap = routes.gather(routes.speed_limit, st.route, routes.point_index(st.s))
    front = st.s + half
    v = st.speed.clamp(min=0.0)
    v_go = torch.maximum(v, 0.5 * (v + cap)).clamp(min=1.0)
    v_fast = torch.maximum(v, 0.6 * cap).clamp(min=1.0)
    v_slow = torch.maximum(v, torch.clamp(0.25 * cap, min=2.0))
    entering = (stop - front < p.stop_margin + 1.0) & ~prev_yield & (st.speed > 0.2)
    committed = (front > stop - 0.5) | entering
    can_stop = (stop - p.stop_margin - front) > st.speed**2 / (2 * 6.0) - 0.5
    deciding = ~committed & can_stop & st.alive
    waiting = deciding & (st.speed < 0.5) & (stop - front < 6.0)
    if native and not follow and nb.k_first:
        k_n = nb.idx.shape[0]
        any_yield, zone = torch.ops.mazone_native.row_pairs(
            nb.idx.reshape(k_n, -1).contiguous(),
            nb.valid.reshape(k_n, -1).contiguous(),
            *(t.reshape(-1).contiguous() for t in (st.route, st.s, half, v_go, v_fast, v_slow, d_front, st.wait)),
            *(t.reshape(-1).contiguous() for t in (st.vid, waiting, committed, can_stop)),
            conf.exists,
            conf.s_in,
            conf.s_out,
            conf.tie,
            conf.b_has_priority,
            v_n,
            float(p.gap_margin),
            float(p.yield_horizon),
        )
        must_yield = any_yield.view(w_n, v_n) & deciding
        return must_yield, torch.where(must_yield, stop, zone.view(w_n, v_n))
    # Only the pairs whose routes conflict (about a quarter of the neighbour pairs) can make a car
    # yield or hold: on large batches the pair logic runs on that compact list (the same
    # elementwise arithmetic, and any / min over a car's pairs do not depend on their order);
    # small batches keep the pair layout (fewer ops).
    compact = exists.numel() >= 4096 and not torch.compiler.is_compiling()  # compiled: no data-dependent sizes
    if compact:
        sel = exists.reshape(-1).nonzero().squeeze(1)
        row, col = nb.pair_slots(sel, v_n)  # the cars i and j of each pair, as w * V + v

        def at_i(x: torch.Tensor) -> torch.Tensor:
            return take(x, row)

        def at_j(x: torch.Tensor) -> torch.Tensor:
            return take(x, col)

    else:
        at_i, at_j = nb.row, nb.take

    route_i, route_j = at_i(st.route), at_j(st.route)
    lin = route_i * r_n + route_j
    lin_t = route_j * r_n + route_i
    s_in_i = take(conf.s_in, lin)
    s_out_i = take(conf.s_out, lin)
    s_in_j = take(conf.s_in, lin_t)
    s_out_j = take(conf.s_out, lin_t)
    s_i, half_i, s_j, half_j = at_i(st.s), at_i(half), at_j(st.s), at_j(half)
    gap_t = p.gap_margin
    v_go_i = at_i(v_go)
    t_i_in = (s_in_i - (s_i + half_i)).clamp(min=0) / v_go_i
    t_i_out = (s_out_i + half_i - s_i).clamp(min=0) / v_go_i
    t_j_in = (s_in_j - (s_j + half_j)).clamp(min=0) / at_j(v_fast)
    t_j_out = (s_out_j + half_j - s_j).clamp(min=0) / at_j(v_slow)
    overlap = (t_i_in < t_j_out + gap_t) & (t_j_in < t_i_out + gap_t)
    first_j = (at_j(d_front) - 2 * half_j) > (s_in_j - s_j)
    pending = (s_j - half_j < s_out_j + 1.0) & (t_j_in < p.yield_horizon) & first_j
    w_i, w_j = at_i(st.wait), at_j(st.wait)
    earlier_j = (w_j > w_i + 1e-3) | (((w_j - w_i).abs() <= 1e-3) & (at_j(st.vid) < at_i(st.vid)))
    both_wait = at_i(waiting) & at_j(waiting)
    j_prior = torch.where(take(conf.tie, lin) | both_wait, earlier_j, take(conf.b_has_priority, lin))
    j_prior |= at_j(committed)
    yields = pending & overlap & j_prior
    occupied = (s_j + half_j > s_in_j - 0.5) & (s_j - half_j < s_out_j + 0.5)
    before = s_i + half_i < s_in_i - 0.5
    blocked = occupied & before & at_i(committed | ~can_stop)
    if compact:
        must_yield = torch.zeros(w_n * v_n, dtype=torch.bool, device=st.s.device)
        must_yield[row[yields]] = True
        zone = torch.full((w_n * v_n,), INF, device=st.s.device)
        zone.scatter_reduce_(0, row[blocked], s_in_i[blocked], reduce="amin")
        must_yield, zone = must_yield.view(w_n, v_n), zone.view(w_n, v_n)
    else:
        must_yield = any_along(exists & yields, nb.dim)
        zone = torch.where(exists & blocked, s_in_i, INF).amin(nb.dim)
    must_yield = must_yield & deciding
    hold = torch.where(must_yield, stop, zone)
    if not follow:
        return must_yield, hold
    # The car yielded to, as a leader of a car without a stop line: its centre mapped onto the
    # car's route through the zone entries, from where its front is ahead of the car's rear
    # (closer than the car's own half length plus its half length counts as alongside: 0.1 m).
    d_pair = (s_in_i + (s_j - s_in_j)) - s_i
    lead = yields & at_i(torch.isinf(stop) & deciding) & (d_pair + half_i + half_j > 0)
    d_pair = torch.where(lead, d_pair.clamp(min=0.1), INF)
    if compact:
        d_lead = torch.full((w_n * v_n,), INF, device=st.s.device)
        d_lead.scatter_reduce_(0, row, d_pair, reduce="amin")
        best = lead & (d_pair == take(d_lead, row))
        j_lead = torch.zeros(w_n * v_n, dtype=torch.long, device=st.s.device)
        j_lead.scatter_reduce_(0, row[best], (col % v_n)[best], reduce="amax")
        d_lead, j_lead = d_lead.view(w_n, v_n), j_lead.view(w_n, v_n)
    else:
        d_pair = torch.where(exists, d_pair, INF)
        d_lead, k_lead = d_pair.min(nb.dim, keepdim=True)
        j_lead = nb.idx.gather(nb.dim, k_lead).squeeze(nb.dim)
        d_lead = d_lead.squeeze(nb.dim)
        j_lead = torch.where(d_lead < INF, j_lead, torch.zeros_like(j_lead))
    return must_yield, hold, (d_lead, j_lead)


def emergency_brake(
    st: VehicleState,
    p: IDMParams,
    nb: Neighbors,
    conflicts: ConflictTable | None = None,
    yielding: torch.Tensor | None = None,
    compaction: PairCompaction | None = None,
    native: bool = False,
) -> torch.Tensor:
    """``[W, V]`` bool: a neighbour ahead will come closer than the bodies' half-widths plus a margin
    within :attr:`IDMParams.emergency_horizon` at constant velocities. With ``conflicts`` (the
    routes' conflict zones), also a moving neighbour on a conflicting route that crosses the car's
    heading (by more than 30 degrees) and will come closer than the margin between the two boxes at
    the time of closest approach (the half-widths alone miss a long car passing in front), unless
    that neighbour is ``yielding`` (``[W, V]``: it holds at its stop line, before the zone).
    Compiled with a ``compaction``, the crossing test runs on a list of :data:`CROSSING_ROWS` of
    the pairs. ``native``: the pair tests in :mod:`mazone.core.native`'s kernel (the same
    decisions; the caller checks that it is loaded and the tensors are on the CPU)."""
    c, s = realize(torch.cos(st.heading)), realize(torch.sin(st.heading))
    if native and nb.k_first:
        return _native_brake(st, p, nb, conflicts, yielding, c, s)
    vx, vy = st.speed * c, st.speed * s
    # The car itself is predicted at a crawl at least, so that a stopped car does not pull away
    # into a car standing in its path.
    v_self = st.speed.clamp(min=p.emergency_min_speed)
    # In place on uncached gathers (fewer fresh pair buffers; the same arithmetic: x + y * t
    # computed as y * t + x is exact).
    px = nb.gather(st.x).sub_(nb.row(st.x))
    py = nb.gather(st.y).sub_(nb.row(st.y))
    rvx = nb.gather(vx).sub_(nb.row(v_self * c))
    rvy = nb.gather(vy).sub_(nb.row(v_self * s))
    dot = (px * rvx).add_(py * rvy)
    t = torch.neg(dot).div_((rvx * rvx).add_(rvy * rvy).clamp_(min=1e-6)).clamp_(0.0, p.emergency_horizon)
    dx, dy = rvx.mul_(t).add_(px), rvy.mul_(t).add_(py)
    reach = nb.gather(st.width).add_(nb.row(st.width)).div_(2).add_(p.emergency_margin)
    ahead = (px * nb.row(c)).add_(py * nb.row(s)) > 0.0
    closing = ahead & (dot < 0) & nb.valid
    d2 = dx * dx + dy * dy
    threat = (d2 < reach.mul_(reach)) & closing
    if conflicts is None:
        return any_along(threat, nb.dim)
    # Crossing neighbours: the boxes (this car's grown by the margin on every side) at the closest
    # approach, for the closing pairs within the sum of the bounding radii plus the margin whose
    # routes conflict, that cross at more than 30 degrees and whose neighbour moves and does not
    # yield. Large eager batches filter the (few) near pairs first and test those only; the
    # dense form (compiled engines, small batches) makes the same decisions pair by pair.
    m = p.emergency_margin
    r_n = conflicts.exists.shape[0]
    radius = 0.5 * torch.sqrt(st.length * st.length + st.width * st.width)
    near = nb.gather(radius).add_(nb.row(radius)).add_(m)
    cand = closing & (d2 < near.mul_(near))
    half_l, half_w = st.length / 2, st.width / 2

    def crossing(
        i_: Callable[[torch.Tensor], torch.Tensor],
        j_: Callable[[torch.Tensor], torch.Tensor],
        dx_: torch.Tensor,
        dy_: torch.Tensor,
    ) -> torch.Tensor:  # i_ / j_: per-slot lookups at the cars i (row) and j (neighbour)
        c_i, s_i, c_j, s_j = i_(c), i_(s), j_(c), j_(s)
        ok = take(conflicts.exists, i_(st.route) * r_n + j_(st.route))
        ok &= (s_j * c_i - c_j * s_i).abs() > 0.5
        ok &= j_(st.speed) > 0.5
        if yielding is not None:
            ok &= ~j_(yielding)
        boxes = overlap_parts(dx_, dy_, i_(half_l) + m, i_(half_w) + m, j_(half_l), j_(half_w), c_i, s_i, c_j, s_j)
        return ok & boxes

    compiling = torch.compiler.is_compiling()
    rows = compaction.rows(cand.numel(), CROSSING_ROWS) if compaction is not None and compiling else None
    if rows is not None:  # compiled: the first candidates, in a list of a fixed size
        n = cand.numel()
        sel, ok = compaction.select(cand, rows)  # type: ignore[union-attr]
        row, col = nb.pair_slots(sel, st.x.shape[1])
        hit = crossing(lambda x: take(x, row), lambda x: take(x, col), take(dx, sel), take(dy, sel)) & ok
        return any_along(threat | compaction.mark(n, sel, hit).view(threat.shape), nb.dim)  # type: ignore[union-attr]
    if compiling or cand.numel() < 4096:  # dense (no data-dependent sizes)
        return any_along(threat | (cand & crossing(nb.row, nb.gather, dx, dy)), nb.dim)
    sel = cand.reshape(-1).nonzero().squeeze(1)
    if sel.numel():
        row, col = nb.pair_slots(sel, st.x.shape[1])
        hit = crossing(lambda x: take(x, row), lambda x: take(x, col), take(dx, sel), take(dy, sel))
        flat = threat.reshape(-1).clone()
        flat[sel[hit]] = True
        threat = flat.view(threat.shape)
    return any_along(threat, nb.dim)


def _native_brake(
    st: VehicleState,
    p: IDMParams,
    nb: Neighbors,
    conflicts: ConflictTable | None,
    yielding: torch.Tensor | None,
    c: torch.Tensor,
    s: torch.Tensor,
) -> torch.Tensor:
    """:func:`emergency_brake` through ``torch.ops.mazone_native.brake_pairs`` (the same decisions)."""
    w_n, v_n = st.x.shape
    k_n = nb.idx.shape[0]
    m = p.emergency_margin
    radius = 0.5 * torch.sqrt(st.length * st.length + st.width * st.width)
    if yielding is None:
        yielding = torch.zeros_like(st.alive)
    crossing = conflicts is not None
    exists = conflicts.exists if conflicts is not None else torch.zeros((1, 1), dtype=torch.bool, device=st.x.device)
    flat = (
        st.x,
        st.y,
        c,
        s,
        st.speed,
        st.speed.clamp(min=p.emergency_min_speed),
        st.width,
        radius,
        st.length / 2,
        st.width / 2,
        st.route,
        yielding,
    )
    out = torch.ops.mazone_native.brake_pairs(
        nb.idx.reshape(k_n, -1).contiguous(),
        nb.valid.reshape(k_n, -1).contiguous(),
        *(t.reshape(-1).contiguous() for t in flat),
        exists,
        v_n,
        float(m),
        float(p.emergency_horizon),
        crossing,
    )
    return out.view(w_n, v_n)


def longitudinal(
    st: VehicleState,
    routes: RouteSet,
    p: IDMParams,
    d_front: torch.Tensor,
    j_front: torch.Tensor,
    hold_s: torch.Tensor,
) -> torch.Tensor:
    """IDM acceleration behind the path leader ``j_front`` (at centre distance ``d_front``) and
    before the hold point ``hold_s`` [m] (a stop line or an occupied conflict zone; ``INF``: none)."""
    v_des = st.v0 * routes.gather(routes.speed_profile, st.route, routes.point_index(st.s + 2.0))
    a = idm_free(st.speed, v_des, p)
    v_front = st.speed.gather(1, j_front) * torch.cos(st.heading.gather(1, j_front) - st.heading)
    inter = idm_interaction(st.speed, st.speed - v_front, d_front, st.time_wanted, p.distance_wanted, p)
    a_follow = torch.where(d_front < INF, a - inter, a)
    d_stop = (hold_s - st.s).clamp(min=0.05)
    inter_stop = idm_interaction(st.speed, st.speed, d_stop, st.time_wanted, st.length / 2 + p.stop_margin, p)
    a_stop = torch.where(hold_s < INF / 2, a - inter_stop, INF)
    return torch.minimum(a_follow, a_stop)


def mobil(
    st: VehicleState,
    routes: RouteSet,
    lane_neighbors: torch.Tensor,
    p: IDMParams,
    nb: Neighbors,
    active: torch.Tensor,
    dense: bool = False,
) -> torch.Tensor:
    """MOBIL lane-change decision (highway-env's ``IDMVehicle.mobil``), batched over cars.

    Args:
        lane_neighbors: ``[R, 2]`` route of the lane to the left / right of each route (-1: none).
        nb: neighbour lists (leaders and followers are searched among them).
        active: ``[W, V]`` bool, cars allowed to decide this step.
        dense: evaluate both candidate lanes without first checking (a host sync) whether any
            car can use them (for ``torch.compile``; the same decisions).

    Returns:
        ``[W, V]`` the route each car drives on after the decision.
    """
    coords = lane_coordinates(st, routes)
    d_of, k_of, d_or, k_or = leaders(nb.valid_f, path_positions(st, routes, st.route, nb, coords), st.s, nb.dim)
    j_of, j_or = pick(nb, k_of), pick(nb, k_or)
    self_a = _idm_of(st, routes, p, None, j_of, d_of)
    old_f_a = _idm_of(st, routes, p, j_or, None, d_or)
    old_f_pred = _idm_of(st, routes, p, j_or, j_of, d_or + d_of)
    best_gain = torch.full_like(st.s, -INF)
    choice = st.route.clone()
    for side in range(2):  # the two candidate lanes, not a loop over vehicles
        cand = lane_neighbors[st.route, side]
        ok = active & (cand >= 0)
        if not dense and not bool(ok.any()):
            continue
        cand_c = cand.clamp(min=0)
        d_nf, k_nf, d_nr, k_nr = leaders(nb.valid_f, path_positions(st, routes, cand_c, nb, coords), st.s, nb.dim)
        j_nf, j_nr = pick(nb, k_nf), pick(nb, k_nr)
        has_rear = d_nr < INF
        new_f_a = _idm_of(st, routes, p, j_nr, j_nf, d_nr + d_nf)
        new_f_pred = _idm_of(st, routes, p, j_nr, None, d_nr)
        safe = ~has_rear | (new_f_pred >= -p.lane_change_max_braking)
        self_pred = _idm_of(st, routes, p, None, j_nf, d_nf)
        polite = torch.where(has_rear, new_f_pred - new_f_a, 0.0) + torch.where(d_or < INF, old_f_pred - old_f_a, 0.0)
        gain = self_pred - self_a + p.politeness * polite
        clear = (d_nf > st.length + 2.0) & (d_nr > st.length + 2.0)
        # A car two lanes over could merge into the same gap in the same step: keep clear of it.
        far = lane_neighbors[cand_c, side]
        if dense or bool((far >= 0).any()):
            s_far = path_positions(st, routes, far.clamp(min=0), nb, coords) - nb.row(st.s)
            beside = nb.valid & (s_far.abs() < nb.row(st.length) + 8.0)
            clear &= ~(beside.any(nb.dim) & (far >= 0))
        take = ok & safe & clear & (gain >= p.lane_change_min_gain) & (gain > best_gain)
        best_gain = torch.where(take, gain, best_gain)
        choice = torch.where(take, cand_c, choice)
    return choice


def _idm_of(
    st: VehicleState,
    routes: RouteSet,
    p: IDMParams,
    who: torch.Tensor | None,
    front: torch.Tensor | None,
    d: torch.Tensor,
) -> torch.Tensor:
    """IDM acceleration of car ``who`` (``None``: each row's own car) behind car ``front``
    (``None``: the row's own car) at centre distance ``d`` (``>= INF / 2``: free road)."""

    def take(x: torch.Tensor, j: torch.Tensor | None) -> torch.Tensor:
        return x if j is None else x.gather(1, j)

    v, h = take(st.speed, who), take(st.heading, who)
    v_des = take(st.v0, who) * routes.gather(
        routes.speed_limit, take(st.route, who), routes.point_index(take(st.s, who))
    )
    a = idm_free(v, v_des, p)
    v_f = take(st.speed, front) * torch.cos(take(st.heading, front) - h)
    inter = idm_interaction(v, v - v_f, d, take(st.time_wanted, who), p.distance_wanted, p)
    return torch.where(d < INF / 2, a - inter, a)
