"""Cars entering the road: scripted arrivals, learned spawns and respawns, and their placement.

Scripted cars arrive at every entry as a Poisson process (``traffic_density`` per entry and
second) and enter when the entry is clear and a scripted slot is free. Learned cars are placed
into spawn cells clear of the cars already on the road (:meth:`Spawner.learned`). Every random
number comes from the world's generator, in a fixed order, so the same seed places the same cars
eager and compiled.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import torch

from mazone.core.neighbors import path_positions
from mazone.core.state import VehicleState

if TYPE_CHECKING:
    from mazone.core.protocols import WorldView

WARMUP_ARRIVAL_RATE = 3.0
"""Factor on ``traffic_density`` during the warm-up [-] (the road fills faster)."""
TIME_WANTED = 1.5
"""IDM desired time headway [s] (highway-env ``IDMVehicle.TIME_WANTED``), randomised per car."""

SPAWN_CANDIDATES = 4
"""Spawn cells a respawning learned car tries (:meth:`Spawner.learned`)."""

DENSE_SPAWN_ROWS = 512
"""A compiled engine checks the spawns of every learned slot in one graph (fixed shapes) up to this
many learned slots (``num_worlds * num_learned``); above it, the few slots that respawn are
checked on their own (the eager code: the same cars), which costs less than every slot."""

SPAWN_BUCKET_ROWS = 256
"""Above :data:`DENSE_SPAWN_ROWS` learned slots, a compiled engine checks up to this many
respawning slots in one graph of this fixed size (the respawning slots first, then other slots,
computed and dropped); more at once are checked eagerly (the graph's fixed cost is the
placement's passes over every slot)."""

ARRIVAL_BUCKET_WORLDS = 128
"""A compiled engine with more worlds checks the scripted arrivals of up to this many worlds with
an arrival in one graph of this fixed size (those worlds first, then worlds without one, which
place nothing); more at once are checked in the graph over every world."""

SPAWN_STOP_ROOM = 15.0
"""[m] of a scripted arrival's centre distance to the car ahead that its stop may not use (a car
length and the IDM's minimum gap): the arrival's speed is at most
``sqrt(v_lead^2 + 2 b (d_lead - SPAWN_STOP_ROOM))`` with ``b`` the IDM's comfortable deceleration."""

ENTRY_CLEAR_BEHIND = 12.0
"""[m] behind and ahead of a scripted arrival's entry point that must be free of cars on its path
(ahead also :data:`ENTRY_CLEAR_AHEAD_S` at the speed limit)."""
ENTRY_CLEAR_AHEAD_S = 1.5
"""[s] of driving at the speed limit added to the room a scripted arrival needs ahead."""
ENTRY_FOLLOW_RANGE = 60.0
"""[m] within which a scripted arrival enters no faster than the car ahead."""
LEARNED_ENTRY_SPEED = 0.7
"""A learned car enters at this fraction of the speed limit [-] (or its leader's speed)."""
LEARNED_FOLLOW_RANGE = 40.0
"""[m] within which a learned car enters no faster than the car ahead."""
LEARNED_CLEAR_RADIUS = 10.0
"""[m] around a learned spawn point that must be free of cars."""
LEARNED_CLEAR_BEHIND = 12.0
"""[m] behind a learned spawn point on its path that must be free of cars (plus
:data:`LEARNED_CLEAR_BEHIND_S` of closing speed)."""
LEARNED_CLEAR_BEHIND_S = 1.5
"""[s] of closing speed of a car behind added to :data:`LEARNED_CLEAR_BEHIND`."""
LEARNED_CLEAR_AHEAD = 14.0
"""[m] ahead of a learned spawn point on its path that must be free of cars (or a car length plus
1 s at the entry speed, where that is more)."""
CAR_LENGTH = 5.0
"""Length of every car [m] (:meth:`mazone.core.state.VehicleState.empty`)."""

_SPAWN_FIELDS = ("alive", "x", "y", "speed", "length", "route", "prev_route", "s")
"""The state fields the spawn checks read (:func:`mazone.core.neighbors.path_positions` and the gaps)."""


def flagged_first(flags: torch.Tensor, dim: int = -1) -> torch.Tensor:
    """Indices along ``dim`` that put the ``True`` entries of the bool ``flags`` first and the
    others after them, each in their order: a stable sort of ``~flags``, computed as a stable
    partition (each entry's rank among its kind, scattered: linear, where a sort is not). Small
    masks keep the one sort (fewer ops)."""
    if flags.numel() < 1024:
        return torch.argsort((~flags).to(torch.int8), dim=dim, stable=True)
    f = flags.long()
    n_true = f.sum(dim, keepdim=True)
    pos = torch.where(flags, f.cumsum(dim) - 1, n_true + (1 - f).cumsum(dim) - 1)
    shape = [1] * flags.dim()
    shape[dim] = flags.shape[dim]
    idx = torch.arange(flags.shape[dim], device=flags.device).view(shape).expand_as(pos)
    return torch.empty_like(pos).scatter_(dim, pos, idx)


def _select_worlds(st: VehicleState, idx: torch.Tensor) -> VehicleState:
    """The rows ``idx`` of the spawn fields of ``st`` (a partial state: copies, not views)."""
    sub = object.__new__(VehicleState)
    for name in _SPAWN_FIELDS:
        setattr(sub, name, getattr(st, name)[idx])
    return sub


class Spawner:
    """The spawns of one :class:`mazone.core.world.World` (which owns the state and the generator).

    With ``compile``, the checks of the learned spawns and of the scripted arrivals run as compiled
    graphs of fixed shapes (built by :meth:`compile`); the placement writes every row of such a
    graph (the rows placed nothing keep their values), where the eager code writes the placed rows
    only.
    """

    def __init__(self, world: WorldView) -> None:
        self.world = world
        self.cfg = world.cfg
        self.scenario = world.scenario
        self.routes = world.routes
        self.device = world.device
        self.num_worlds, self.num_learned, self.num_slots = world.num_worlds, world.num_learned, world.num_slots
        self.dt = world.dt
        self._entry_count = (self.scenario.entry_routes >= 0).sum(1)
        self._learned_count = (self.scenario.learned_routes >= 0).sum(1)
        self._learned_graph: Callable[..., torch.Tensor] = self._learned_rows
        """:meth:`_learned_rows` over fixed rows (compiled with ``compile``)."""
        self._scripted_graph: Callable[..., tuple[torch.Tensor, torch.Tensor]] = self._scripted_rows
        """:meth:`_scripted_rows` over fixed rows (compiled with ``compile``)."""

    def compile(self, compile_fn: Callable[[Callable], Callable]) -> None:
        """Compile the fixed-shape spawn checks with ``compile_fn`` and build their graphs now (with
        nothing to place), not at the first arrival or respawn inside some later step."""
        self._learned_graph = compile_fn(self._learned_rows_fixed)
        self._scripted_graph = compile_fn(self._scripted_rows)
        self.precompile()

    def _learned_rows_fixed(self, *args: torch.Tensor | bool) -> torch.Tensor:
        """:meth:`_learned_rows` with the fixed-shape placement (the compiled graph's)."""
        return self._learned_rows(*args, fixed=True)

    def _rand(self, *shape: int) -> torch.Tensor:
        return torch.rand(*shape, generator=self.world.gen, device=self.device)

    def scripted(self, rate: float = 1.0) -> None:
        """Poisson arrivals at every entry (``traffic_density`` per second); an arrival enters when
        its entry is clear and a scripted slot is free. Eager, only worlds with an arrival are
        examined; with ``compile``, every world in one compiled graph (when any has an arrival), or,
        above :data:`ARRIVAL_BUCKET_WORLDS` worlds, that many worlds, those with an arrival first."""
        n_s = self.num_slots - self.num_learned
        if n_s == 0 or self.cfg.traffic_density <= 0:
            return
        w_n, e_n = self.num_worlds, self.scenario.entry_routes.shape[0]
        u = self._rand(4, w_n, e_n)
        arrive = u[0] < self.cfg.traffic_density * self.dt * rate
        if self.cfg.compile:
            has = arrive.any(1)
            n_a = int(has.sum())
            if n_a == 0:
                return
            if w_n > ARRIVAL_BUCKET_WORLDS and n_a <= ARRIVAL_BUCKET_WORLDS:  # the worlds with one first
                worlds = flagged_first(has)[:ARRIVAL_BUCKET_WORLDS]
                arrive, u = arrive[worlds], u[:, worlds]
            else:
                worlds = torch.arange(w_n, device=self.device)
            spawned, mask = self._scripted_graph(worlds, arrive, u, dense=True)
            spawned = int(spawned)
            if spawned:  # drawn only when a car enters, as eager
                self.lane_change_phases(mask)
        else:
            wsel = arrive.any(1).nonzero().flatten()
            if wsel.numel() == 0:
                return
            spawned = int(self._scripted_rows(wsel, arrive[wsel], u[:, wsel], dense=False)[0])
        self.world.stats["scripted_spawned"] += spawned

    def _scripted_rows(
        self, wsel: torch.Tensor, arrive: torch.Tensor, u: torch.Tensor, dense: bool
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """:meth:`scripted` in the worlds ``wsel`` (``arrive [A, E]``, random numbers
        ``u [4, A, E]``); returns the number of cars placed and their slots ``[W, V]``. ``dense``
        (the compiled call, on every world): no data-dependent early exit, and the lane-change
        phases of the new cars are left to the caller (drawn only when a car enters, as eager).
        The semantics do not depend on whether the call runs compiled (dynamo may run it eager)."""
        st, routes, sd = self.world.state, self.routes, self.scenario
        e_n = sd.entry_routes.shape[0]
        sub = _select_worlds(st, wsel)
        pick = (u[1] * self._entry_count).long().clamp(max=sd.entry_routes.shape[1] - 1)
        route = sd.entry_routes[torch.arange(e_n, device=self.device).expand_as(pick), pick]
        s0 = routes.spawn_s[route]
        gap = path_positions(sub, routes, route) - s0.unsqueeze(-1)  # [A, E, V]
        alive = sub.alive.unsqueeze(1) & ~torch.isnan(gap)
        v_lim = routes.gather(routes.speed_limit, route, routes.point_index(s0))
        near = (
            alive & (gap > -ENTRY_CLEAR_BEHIND) & (gap < ENTRY_CLEAR_BEHIND + ENTRY_CLEAR_AHEAD_S * v_lim.unsqueeze(-1))
        )
        arrive = arrive & ~near.any(-1)
        d_lead, j_lead = torch.where(alive & (gap > 0), gap, 1e6).min(-1)
        v_lead = sub.speed.gather(1, j_lead)
        spread = self.cfg.behavior_randomization
        v0 = 1.0 - 2 * spread * u[2]
        speed = torch.where(d_lead < ENTRY_FOLLOW_RANGE, torch.minimum(v_lead, v0 * v_lim), v0 * v_lim)
        # Never faster than the car can stop behind the car ahead at the IDM's comfortable
        # deceleration (a leader farther than ENTRY_FOLLOW_RANGE may stand at the end of a queue, e.g. one
        # backed up along a merge ramp); binds only where that leader is slow.
        room = (d_lead - SPAWN_STOP_ROOM).clamp(min=0.0)
        speed = torch.minimum(speed, torch.sqrt(v_lead * v_lead - 2 * self.world.params.comfort_acc_min * room))
        tw = TIME_WANTED * (1 + spread * (2 * u[3] - 1))
        empty = ~sub.alive
        empty[:, : self.num_learned] = False
        rank = torch.cumsum(empty.long(), 1) - 1
        take = empty & (rank < arrive.sum(1, keepdim=True))
        if not dense and not bool(take.any()):
            return take.sum(), take
        entry = flagged_first(arrive, dim=1).gather(1, rank.clamp(0, e_n - 1))

        a_n, v_n = take.shape
        w_rows = wsel.repeat_interleave(v_n)
        j_rows = torch.arange(v_n, device=self.device).repeat(a_n)

        def rows(t: torch.Tensor) -> torch.Tensor:
            return t.gather(1, entry).reshape(-1)

        mask = self.place_rows(
            w_rows,
            j_rows,
            take.reshape(-1),
            rows(route),
            rows(s0),
            rows(speed),
            rows(v0),
            rows(tw),
            None,
            phases=not dense,
            fixed=dense,
        )
        return take.sum(), mask

    def place_rows(
        self,
        w: torch.Tensor,
        j: torch.Tensor,
        ok: torch.Tensor,
        route: torch.Tensor,
        s0: torch.Tensor,
        speed: torch.Tensor,
        v0: torch.Tensor,
        time_wanted: torch.Tensor,
        goal: torch.Tensor | None,
        phases: bool = True,
        fixed: bool = False,
    ) -> torch.Tensor:
        """New cars in the distinct slots ``(w, j)`` (``[P]`` each) where ``ok [P]``, the other
        rows keeping their slots' values (written back); the other arguments are ``[P]`` per row.
        Returns the mask ``[W, V]`` of the new cars. Only the ``P`` slots of each state field are
        read and written (the centreline sampled there), not every slot. ``fixed`` (a compiled
        graph's fixed shapes): every row is written, the rows not placed with their own values;
        else the placed rows only. ``phases=False``: the lane-change timers' random phases are left
        to the caller (:meth:`lane_change_phases` after a compiled placement, whose graph draws
        nothing)."""
        st, routes = self.world.state, self.routes
        if fixed:

            def put(field: torch.Tensor, value: torch.Tensor | float | bool) -> None:
                cur = field[w, j]
                new = value.to(field.dtype) if isinstance(value, torch.Tensor) else torch.full_like(cur, value)
                field.index_put_((w, j), torch.where(ok, new, cur))

            mask = torch.zeros_like(st.alive).index_put((w, j), ok)
        else:  # the rows placed only, through flat indices (fewer and cheaper ops than 2-D indexing)
            sel = ok.nonzero().squeeze(1)
            w, j, route, s0, speed, v0, time_wanted = (
                t.index_select(0, sel) for t in (w, j, route, s0, speed, v0, time_wanted)
            )
            goal = None if goal is None else goal.index_select(0, sel)
            flat = w * st.alive.shape[1] + j

            def put(field: torch.Tensor, value: torch.Tensor | float | bool) -> None:
                if isinstance(value, torch.Tensor):
                    field.view(-1).index_copy_(0, flat, value.to(field.dtype))
                else:
                    field.view(-1).index_fill_(0, flat, value)

            mask = torch.zeros_like(st.alive)
            mask.view(-1).index_fill_(0, flat, True)
        new_ids = self.world.next_vid.unsqueeze(1) + torch.cumsum(mask.long(), 1) - 1
        self.world.next_vid.add_(mask.long().sum(1))

        pos, head = routes.sample(route, s0)
        put(st.x, pos[:, 0])
        put(st.y, pos[:, 1])
        put(st.heading, head)
        put(st.speed, speed)
        for f in (st.accel, st.prev_accel, st.steer, st.lateral, st.heading_err, st.wait, st.odometer):
            put(f, 0.0)
        put(st.route, route)
        put(st.prev_route, route)
        put(st.s, s0)
        put(st.start_s, s0)
        put(st.goal_s, goal if goal is not None else routes.arrive_s[route])
        put(st.vid, new_ids[w, j])
        put(st.age, 0)
        put(st.v0, v0)
        put(st.time_wanted, time_wanted)
        put(st.crashed, False)
        put(st.alive, True)
        if phases:
            self.lane_change_phases(mask)
        self.world.zero_control(mask)
        return mask

    def learned(self, mask: torch.Tensor, candidates: int = SPAWN_CANDIDATES, dense: bool | None = None) -> None:
        """Place new learned cars into the learned slots ``mask [W, L]``.

        Simultaneous spawns in one world draw from disjoint spawn cells (so they never overlap each
        other); each slot tries ``candidates`` cells and takes the first one clear of the cars
        already on the road: no car within 10 m, none on its path from 12 m (plus 1.5 s of closing
        speed) behind to ``max(14 m, 5 m + 1 s x entry speed)`` ahead. When none is clear the
        candidate with the most room is used (counted in ``stats["spawn_conflicts"]``).
        :meth:`mazone.core.world.World.reset` places the learned slots one after the other, each
        trying every cell.

        Eager, the checks run on the slots in ``mask`` only; with ``compile`` and at most
        :data:`DENSE_SPAWN_ROWS` learned slots (or ``dense=True``), on every learned slot (fixed
        shapes, one compiled graph) with the eager engine's random numbers: the same cars. With
        ``compile`` and more learned slots, up to :data:`SPAWN_BUCKET_ROWS` respawning slots are
        checked in one compiled graph of that many rows (:meth:`_learned_bucket`), more
        eagerly. Reset's placements run eager (another candidate count would compile a second graph).
        """
        n_p = int(mask.sum())
        if n_p == 0:
            return
        n_c, w_n, n_l = self.scenario.learned_cells.shape[0], self.num_worlds, self.num_learned
        perm_u = self._rand(w_n, n_c)
        bucket = dense is None and n_p <= self._bucket_rows()  # (0 rows: no bucket graph)
        if dense is None:
            dense = self._dense_learned()
        if bucket:
            conflicts = self._learned_bucket(mask, perm_u, candidates, n_p)
        elif dense:
            # The eager draws ([spawns, candidates] each), placed at the rows of their slots.
            flat = mask.reshape(-1)
            u = torch.zeros(2, w_n * n_l, candidates, device=self.device)
            u[0, flat] = self._rand(n_p, candidates)
            u[1, flat] = self._rand(n_p, candidates)
            conflicts = self._learned_all(mask, perm_u, u)
            self.lane_change_phases(mask)
        else:
            w_idx, l_idx = mask.nonzero(as_tuple=True)
            u_s0 = self._rand(len(w_idx), candidates)
            conflicts = self._learned_rows(mask, w_idx, l_idx, perm_u, u_s0, self._rand(*u_s0.shape), True)
        self.world.stats["spawn_conflicts"] += int(conflicts)

    def learned_at_reset(self) -> None:
        """Every learned slot, one after the other (batched over worlds): each car's clearance check
        sees the learned cars placed before it, and it may try every cell."""
        n_cells = int(self.scenario.learned_cells.shape[0])
        for slot in range(self.num_learned):
            mask = torch.zeros(self.num_worlds, self.num_learned, dtype=torch.bool, device=self.device)
            mask[:, slot] = True
            self.learned(mask, candidates=n_cells, dense=False)

    def _bucket_rows(self) -> int:
        """Rows of the compiled respawn graph over the respawning slots (0: none; compiled
        engines with more than :data:`DENSE_SPAWN_ROWS` learned slots)."""
        rows = self.num_worlds * self.num_learned
        if not self.cfg.compile or rows <= DENSE_SPAWN_ROWS:
            return 0
        return min(SPAWN_BUCKET_ROWS, rows)

    def _learned_bucket(self, mask: torch.Tensor, perm_u: torch.Tensor, cands: int, n_p: int) -> torch.Tensor:
        """:meth:`_learned_rows` on :meth:`_bucket_rows` distinct learned slots: the
        ``n_p`` slots of ``mask`` first (in the eager engine's order, with its random numbers for
        ``cands`` candidates each),
        then slots outside it (computed and dropped: their rows write nothing, as in the graph
        over every slot). Compiled with ``compile``; the same cars as eager."""
        rows = self._bucket_rows()
        flat = mask.reshape(-1)
        order = flagged_first(flat)[:rows]
        n_l = self.num_learned
        u = torch.zeros(2, rows, cands, device=self.device)
        u[0, :n_p] = self._rand(n_p, cands)
        u[1, :n_p] = self._rand(n_p, cands)
        conflicts = self._learned_graph(mask, order // n_l, order % n_l, perm_u, u[0], u[1], False)
        self.lane_change_phases(mask)
        return conflicts

    def _dense_learned(self) -> bool:
        """Respawns run as the compiled graph over every learned slot: ``compile`` and at most
        :data:`DENSE_SPAWN_ROWS` learned slots."""
        return self.cfg.compile and self.num_worlds * self.num_learned <= DENSE_SPAWN_ROWS

    def lane_change_phases(self, mask: torch.Tensor) -> None:
        """Random phases of the lane-change timers of the new cars in ``mask`` (``[W, V]``, or the
        learned slots' ``[W, L]``), so that neighbours do not decide in lockstep. None without lane
        changes (no lane neighbours, as at the intersection): the timers are never read there, and
        the draw of ``[W, V]`` numbers, eager in every step that places a car, is saved."""
        if self.scenario.lane_neighbors is None:
            return
        if mask.shape[1] < self.num_slots:  # the learned slots' mask
            mask = torch.nn.functional.pad(mask, (0, self.num_slots - mask.shape[1]))
        phase = self._rand(*mask.shape) * self.world.params.lane_change_delay
        self.world.state.lc_timer.copy_(torch.where(mask, phase, self.world.state.lc_timer))

    def _learned_all(self, mask: torch.Tensor, perm_u: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """:meth:`_learned_rows` on every learned slot (compiled with ``compile``; the
        caller draws the lane-change phases)."""
        rows = torch.arange(self.num_worlds * self.num_learned, device=self.device)
        w_idx, l_idx = rows // self.num_learned, rows % self.num_learned
        return self._learned_graph(mask, w_idx, l_idx, perm_u, u[0], u[1], False)

    def precompile(self) -> None:
        """``compile``: build the spawn graphs now (with nothing to place: no state changes), not
        at the first arrival or respawn, which would take seconds inside some later step (the step's
        own graphs compile at the first reset and step)."""
        w_n, n_l, v_n = self.num_worlds, self.num_learned, self.num_slots
        if n_l and self._dense_learned():
            mask = torch.zeros(w_n, n_l, dtype=torch.bool, device=self.device)
            n_c = self.scenario.learned_cells.shape[0]
            perm_u = torch.zeros(w_n, n_c, device=self.device)
            u = torch.zeros(2, w_n * n_l, SPAWN_CANDIDATES, device=self.device)
            self._learned_all(mask, perm_u, u)
        elif n_l and self._bucket_rows():
            mask = torch.zeros(w_n, n_l, dtype=torch.bool, device=self.device)
            perm_u = torch.zeros(w_n, self.scenario.learned_cells.shape[0], device=self.device)
            state = self.world.gen.get_state()
            self._learned_bucket(mask, perm_u, SPAWN_CANDIDATES, 0)
            self.world.gen.set_state(state)  # (its lane-change phases drew numbers: nothing was placed)
        if v_n > n_l and self.cfg.traffic_density > 0:
            e_n = self.scenario.entry_routes.shape[0]
            u = torch.zeros(4, w_n, e_n, device=self.device)
            arrive = torch.zeros(w_n, e_n, dtype=torch.bool, device=self.device)
            self._scripted_graph(torch.arange(w_n, device=self.device), arrive, u, dense=True)
            if w_n > ARRIVAL_BUCKET_WORLDS:
                b = ARRIVAL_BUCKET_WORLDS
                self._scripted_graph(torch.arange(b, device=self.device), arrive[:b], u[:, :b], dense=True)

    def _learned_rows(
        self,
        mask: torch.Tensor,
        w_idx: torch.Tensor,
        l_idx: torch.Tensor,
        perm_u: torch.Tensor,
        u_s0: torch.Tensor,
        u_pick: torch.Tensor,
        phases: bool,
        fixed: bool = False,
    ) -> torch.Tensor:
        """:meth:`learned` on the rows ``(w_idx, l_idx)`` (the slots of ``mask``, or every
        learned slot: rows outside ``mask`` are computed and dropped). ``perm_u [W, C]`` and
        ``u_s0``/``u_pick [P, M]`` are its random numbers; ``phases`` and ``fixed`` as in
        :meth:`place_rows`.
        Returns the number of spawns without a clear candidate."""
        st, routes, sd = self.world.state, self.routes, self.scenario
        n_c = sd.learned_cells.shape[0]
        perm = torch.argsort(perm_u[w_idx], dim=1)  # [P, C] (the rows' worlds only: the same orders)
        rank = (torch.cumsum(mask.long(), 1) - 1)[w_idx, l_idx]
        n_sp = mask.long().sum(1)[w_idx]
        m = torch.arange(u_s0.shape[1], device=self.device)
        c_idx = rank.unsqueeze(1) + n_sp.unsqueeze(1) * m  # [P, M]
        c_ok = c_idx < n_c
        cell = perm.gather(1, c_idx.clamp(0, n_c - 1))
        info = sd.learned_cells[cell]  # [P, M, 3]
        entry = info[..., 0].long()
        s0 = info[..., 1] + (info[..., 2] - info[..., 1]) * u_s0
        cnt = self._learned_count[entry]
        pick = (u_pick * cnt).long().clamp(max=sd.learned_routes.shape[1] - 1)
        route = sd.learned_routes[entry, pick]
        # Clearance against the cars on the road (excluding the slots being refilled).
        sub = _select_worlds(st, w_idx)
        sub.alive[torch.arange(len(w_idx), device=self.device), l_idx] = False
        s_j = path_positions(sub, routes, route)  # [P, M, V]
        gap = s_j - s0.unsqueeze(-1)
        # A car behind needs room to brake from its speed down to the new car's (which enters at
        # 0.7 of the speed limit, or its leader's speed).
        v_new = LEARNED_ENTRY_SPEED * routes.gather(routes.speed_limit, route, routes.point_index(s0)).unsqueeze(-1)
        closing = (sub.speed.unsqueeze(1) - v_new).clamp(min=0.0)
        alive = sub.alive.unsqueeze(1)
        on_path = alive & ~torch.isnan(gap)
        # Room on the path: behind 12 m (plus 1.5 s of closing speed); ahead 14 m, or 1 s at the
        # entry speed plus a car length where that is more (the highway's 21 m/s). The same 1 s
        # behind doubled the spawn conflicts in dense highway traffic (and the collisions after them).
        room_ahead = (CAR_LENGTH + v_new).clamp(min=LEARNED_CLEAR_AHEAD)
        blocked = on_path & (gap > -(LEARNED_CLEAR_BEHIND + LEARNED_CLEAR_BEHIND_S * closing)) & (gap < room_ahead)
        pos, _ = routes.sample(route, s0)
        dx = sub.x.unsqueeze(1) - pos[..., 0:1]
        dy = sub.y.unsqueeze(1) - pos[..., 1:2]
        dist2 = torch.where(alive, dx * dx + dy * dy, float("inf"))
        blocked |= dist2 < LEARNED_CLEAR_RADIUS**2
        clear = ~blocked.any(-1) & c_ok
        # When no candidate is clear, take the one whose nearest car is farthest away.
        room = torch.where(c_ok, dist2.amin(-1), -1.0)
        first = torch.where(clear.any(1), clear.float().argmax(1), room.argmax(1))
        conflicts = (~clear.any(1) & mask[w_idx, l_idx]).sum()
        sel = first.unsqueeze(1)
        route_p, s0_p = route.gather(1, sel).squeeze(1), s0.gather(1, sel).squeeze(1)
        ahead = torch.where(alive & ~torch.isnan(gap) & (gap > 0), gap, torch.full_like(gap, 1e6))
        d_lead, j_lead = ahead.gather(1, sel.unsqueeze(-1).expand(-1, 1, ahead.shape[-1])).squeeze(1).min(-1)
        v_lead = sub.speed.gather(1, j_lead.unsqueeze(1)).squeeze(1)
        v_lim = routes.gather(routes.speed_limit, route_p, routes.point_index(s0_p))
        v_entry = LEARNED_ENTRY_SPEED * v_lim
        speed = torch.where(d_lead < LEARNED_FOLLOW_RANGE, torch.minimum(v_lead, v_entry), v_entry)
        goal = routes.arrive_s[route_p] if sd.trip_length is None else s0_p + sd.trip_length
        ones = torch.ones_like(s0_p)
        self.place_rows(
            w_idx,
            l_idx,
            mask[w_idx, l_idx],
            route_p,
            s0_p,
            speed,
            ones,
            ones * TIME_WANTED,
            goal,
            phases=phases,
            fixed=fixed,
        )
        return conflicts


__all__ = ["Spawner", "flagged_first"]
