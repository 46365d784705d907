"""The PettingZoo ParallelEnv over one world of the batched engine.

Agents are the learned cars, named ``learned_<n>`` with a fresh ``<n>`` for every car that enters
(names are never reused in an episode). An agent leaves when its car collides, leaves the road,
arrives (terminated) or reaches ``max_steps`` (truncated). With ``respawn=False`` (default) the
episode ends when every learned car has left; with ``respawn=True`` a new agent enters each freed
slot and the episode ends after ``max_steps`` environment steps (all agents truncated).

``possible_agents`` is bounded by what an episode can hold: ``num_learned`` names without respawn;
with it, ``num_learned * (1 + (max_steps - 1) // trip_steps)``, where ``trip_steps`` is the
shortest trip (the shortest distance from a learned spawn cell to its goal, at the top speed
:data:`mazone.core.dynamics.MAX_SPEED`), i.e. every slot refilled after each of its cars arrives
as fast as a car can. Cars that crash or leave the road early can use the names up sooner: a step
whose respawns would need a name beyond the bound ends the episode instead (every agent
truncated, as at ``max_steps``).
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import gymnasium
import numpy as np
import torch
from pettingzoo import ParallelEnv

from mazone.core.args import check_seed
from mazone.core.config import ScenarioConfig
from mazone.core.dynamics import MAX_SPEED
from mazone.core.outcome import EVENT_NAMES
from mazone.core.variant import Variant
from mazone.core.world import World
from mazone.scenarios.registry import build_scenario
from mazone.vector import resolve_config

if TYPE_CHECKING:
    from pygame.time import Clock

    from mazone.viz.frame import RoadDrawing, VehicleFrame

STATE_FEATURES = ("present", "x", "y", "cos_h", "sin_h", "speed", "learned")
"""Per-vehicle-slot features of :meth:`DrivingParallelEnv.state` (a centralised critic's input):
presence flag (1, or -1 for an empty slot), position normalised over the scenario's extent,
heading as cosine and sine, speed normalised over the observation's ``ego_speed`` range, learned
flag (1 learned, -1 scripted). An empty slot is all zeros but ``present`` -1."""


FOLLOW_ASPECT = 4.0
"""A road this many times longer than wide (highway, merge) is rendered around the learned cars,
at a larger scale; a shorter one (intersection, roundabout) whole."""


NO_DISPLAY_DRIVERS = ("offscreen", "dummy")
"""SDL video drivers that show nothing (SDL falls back to them without a display)."""

_HUMAN_ENVS: set[int] = set()
"""``id`` of the open ``render_mode="human"`` envs (they share pygame's one display window)."""


class DrivingParallelEnv(ParallelEnv):
    """One world of ``num_learned`` learned cars among scripted traffic.

    Args:
        scenario: a registered scenario name (:func:`mazone.scenarios.registry.scenario_names`), a
            ``.toml`` file or a config object.
        num_learned: number of learned cars (agents) on the road at once.
        render_mode: ``None``, ``"rgb_array"`` (``render()`` returns a top-down image) or
            ``"human"`` (the image in a pygame window, refreshed by every reset and step at
            ``render_fps``; without a display, a warning and nothing shown).
        **config: scenario config keys (see :mod:`mazone.scenarios.config`; ``max_cycles``,
            PettingZoo's name, is accepted for ``max_steps``).
    """

    metadata = {
        "render_modes": ["human", "rgb_array"],
        "name": "mazone_driving_v0",
        "is_parallelizable": True,
        "render_fps": 10,
    }

    def __init__(
        self,
        scenario: str | os.PathLike[str] | ScenarioConfig,
        num_learned: int = 4,
        render_mode: str | None = None,
        **config: object,
    ) -> None:
        if render_mode not in (None, "rgb_array", "human"):
            raise ValueError(f"render_mode must be None, 'rgb_array' or 'human' (got {render_mode!r})")
        number = isinstance(num_learned, (int, float)) and not isinstance(num_learned, bool)
        if number and num_learned < 1:  # other types: the config check names them
            raise ValueError(f"num_learned must be >= 1 for a PettingZoo env (got {num_learned!r})")
        if render_mode is not None:  # else the config's (a scenario file or config object may set it)
            config["render_mode"] = render_mode
        self.config = resolve_config(scenario, num_learned=num_learned, **config)
        self.render_mode = self.config.render_mode
        self.world = World(self.config, 1, "cpu", seed=0, scenario=build_scenario(self.config))
        self.variant = Variant(self.world)
        spec = self.variant.obs_set.spec
        self.feature_names = spec.names
        self.observation_layout = dict(spec.layout)
        self.feature_low, self.feature_high = spec.low.copy(), spec.high.copy()
        self.metadata = dict(
            self.metadata, name=f"mazone_{self.config.scenario}_v0", render_fps=int(round(1 / self.config.dt))
        )
        n_l = self.config.num_learned
        self._max_cars = n_l * (1 + (self.config.max_steps - 1) // self._trip_steps()) if self.config.respawn else n_l
        self.possible_agents = [f"learned_{i}" for i in range(self._max_cars)]
        obs_set = self.variant.obs_set
        vec = gymnasium.spaces.Box(-1.0, 1.0, (spec.size,), np.float32)
        space: gymnasium.Space = vec
        if obs_set.kind != "vector":
            assert obs_set.image_shape is not None
            img = gymnasium.spaces.Box(0.0, 1.0, obs_set.image_shape, np.float32)
            space = img if obs_set.kind == "image" else gymnasium.spaces.Dict(vector=vec, bev=img)
        adapter = self.variant.actions
        if self.variant.masked:
            assert adapter.num_actions is not None
            mask_space = gymnasium.spaces.Box(0, 1, (adapter.num_actions,), np.int8)
            space = gymnasium.spaces.Dict(observation=space, action_mask=mask_space)
        self._obs_space = space
        self._act_space = adapter.space
        self.action_names = self.variant.action_names
        # Global state: every vehicle slot of the world (learned slots first), fixed size.
        self.state_feature_names = tuple(f"slot_{v}_{f}" for v in range(self.world.num_slots) for f in STATE_FEATURES)
        self.state_space = gymnasium.spaces.Box(-1.0, 1.0, (len(self.state_feature_names),), np.float32)
        default = self.world.observer.spec
        i_speed = default.names.index("ego_speed")
        self._speed_range = float(default.low[i_speed]), float(default.high[i_speed])
        self.agents: list[str] = []
        self._slot_agent: list[str | None] = [None] * n_l
        self._next_name = 0
        self._t = 0
        self._was_reset = False
        self._drawing: RoadDrawing | None = None
        self._window: bool | None = None  # render_mode "human": the pygame display shown (False: none available)
        self._clock: Clock | None = None  # its frame clock (render_fps)

    # ---------------------------------------------------------------- spaces
    def observation_space(self, agent: str) -> gymnasium.Space:
        return self._obs_space

    def action_space(self, agent: str) -> gymnasium.Space:
        return self._act_space

    # ---------------------------------------------------------------- helpers
    def _trip_steps(self) -> int:
        """The fewest steps a learned car takes from its spawn to its goal (at the top speed): from
        the far end of a spawn cell to its route's ``arrive_s``, or the scenario's ``trip_length``."""
        sd = self.world.scenario
        if sd.trip_length is not None:
            trip = sd.trip_length  # [m]
        else:
            cells = sd.learned_cells
            routes = sd.learned_routes[cells[:, 0].long()]  # [C, K] (-1 pad)
            left = self.world.routes.arrive_s[routes.clamp(min=0)] - cells[:, 2:3]  # [C, K] [m]
            trip = float(left[routes >= 0].min().clamp(min=0.0))
        return max(1, math.ceil(trip / (MAX_SPEED * self.config.dt)))

    def _name_slots(self, slots: list[int]) -> None:
        for s in slots:
            name = f"learned_{self._next_name}"
            self._next_name += 1
            self._slot_agent[s] = name
            self.agents.append(name)

    def _rows(self) -> tuple[Any, torch.Tensor]:
        """``(row -> observation of slot row, neighbor_ids [1, L, K])`` for the current state."""
        obs, _, _, ids = self.variant.observe()
        mask = self.variant.action_mask()
        m = mask[0].numpy().astype(np.int8) if mask is not None else None

        def host(x: Any) -> Any:  # world 0 as numpy, once (views)
            return {k: host(v) for k, v in x.items()} if isinstance(x, dict) else x[0].numpy()

        def one(x: Any, s: int) -> Any:
            if isinstance(x, dict):
                return {k: one(v, s) for k, v in x.items()}
            return x[s].astype(np.float32, copy=True)

        obs = host(obs)

        def row(s: int) -> Any:
            o = one(obs, s)
            return {"observation": o, "action_mask": m[s].copy()} if m is not None else o

        return row, ids

    def _observe(self) -> tuple[dict[str, Any], dict[str, dict[str, Any]]]:
        row, ids = self._rows()
        out, infos = {}, {}
        for s, name in enumerate(self._slot_agent):
            if name is not None and name in self.agents:
                out[name] = row(s)
                infos[name] = {"neighbor_ids": ids[0, s].tolist(), "vehicle_id": int(self.world.state.vid[0, s])}
        return out, infos

    @property
    def agent_vehicle_ids(self) -> dict[str, int]:
        """Agent name -> vehicle id of its car."""
        return {n: int(self.world.state.vid[0, s]) for s, n in enumerate(self._slot_agent) if n in self.agents}

    def state(self) -> np.ndarray:
        """The global state ``[V * 7]`` float32 in ``[-1, 1]``: :data:`STATE_FEATURES` of every
        vehicle slot (names in :attr:`state_feature_names`, space :attr:`state_space`)."""
        st = self.world.state
        xmin, xmax, ymin, ymax = self.world.observer.extent
        lo, hi = self._speed_range
        alive = st.alive[0]
        feats = torch.stack(
            [
                torch.where(alive, 1.0, -1.0),
                2 * (st.x[0] - xmin) / (xmax - xmin) - 1,
                2 * (st.y[0] - ymin) / (ymax - ymin) - 1,
                torch.cos(st.heading[0]),
                torch.sin(st.heading[0]),
                2 * (st.speed[0] - lo) / (hi - lo) - 1,
                st.learned[0].float() * 2 - 1,
            ],
            -1,
        ).clamp(-1.0, 1.0)
        feats[:, 1:] *= alive.unsqueeze(-1)  # an empty slot: zeros but its presence -1
        return feats.reshape(-1).numpy().astype(np.float32, copy=True)

    # ---------------------------------------------------------------- API
    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        seed = check_seed(seed)
        if seed is not None:
            self._obs_space.seed(seed)
            self._act_space.seed(seed)
            self.world.gen.manual_seed(int(seed))
        self.world.reset()
        self.variant.reset()
        self._was_reset = True
        self.agents = []
        self._slot_agent = [None] * self.config.num_learned
        self._next_name = 0
        self._t = 0
        self._name_slots(list(range(self.config.num_learned)))
        obs, infos = self._observe()
        speed = self.world.state.speed[0].tolist()
        for s, name in enumerate(self._slot_agent):
            zero_terms = dict.fromkeys(self.variant.term_names, 0.0)
            infos[name].update({"reward_terms": zero_terms, "event": None, "speed": speed[s]})
        if self.render_mode == "human":
            self.render()
        return obs, infos

    def _check(self, actions: dict[str, Any]) -> torch.Tensor:
        n_l = self.config.num_learned
        live = set(self.agents)
        unknown = [a for a in actions if a not in live]
        if unknown:
            raise ValueError(f"actions given for agents that are not alive: {unknown} (alive: {sorted(live)})")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"missing actions for alive agents {missing}")
        adapter = self.variant.actions
        if adapter.discrete:
            arr = np.zeros(n_l, dtype=np.int64)
        else:
            arr = np.zeros((n_l, adapter.action_dim), dtype=np.float32)
        for s, name in enumerate(self._slot_agent):
            if name in live:
                a = adapter.check_single(actions[name], name)
                arr[s] = a[0] if adapter.discrete else a
        return torch.as_tensor(arr)

    def step(self, actions: dict[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        if not isinstance(actions, Mapping):
            raise ValueError(f"actions must be a dict agent -> action, got {type(actions).__name__}")
        if not self._was_reset:
            raise RuntimeError("call reset() before step()")
        if not self.agents:
            if actions:
                raise ValueError(f"actions given for agents that are not alive: {sorted(actions)} (no agent is alive)")
            return {}, {}, {}, {}, {}
        arr = self._check(actions)
        res = self.variant.step(arr.unsqueeze(0))
        kpis = self.variant.last_kpis
        self._t += 1
        rewards, terms, truncs, infos = {}, {}, {}, {}
        timeout = self.config.respawn and self._t >= self.config.max_steps
        stepped: dict[str, int] = {}
        finished: list[int] = []
        # The [1, L] results as Python lists once (not one tensor index per agent and field).
        event, reward = res.event[0].tolist(), res.reward[0].tolist()
        term_l, trunc_l = res.terminated[0].tolist(), res.truncated[0].tolist()
        speed, vid = res.speed[0].tolist(), res.vid[0].tolist()
        term_vals = {k: v[0].tolist() for k, v in res.terms.items()}
        live = set(self.agents)
        leaving = sum(1 for s, n in enumerate(self._slot_agent) if n in live and (term_l[s] or trunc_l[s]))
        # Respawns beyond the bound of possible_agents end the episode instead (module docstring).
        out_of_names = self.config.respawn and self._next_name + leaving > self._max_cars
        env_over = timeout or out_of_names
        for s, name in enumerate(self._slot_agent):
            if name is None or name not in live:
                continue
            stepped[name] = s
            code = event[s]
            term, trunc = bool(term_l[s]), bool(trunc_l[s])
            if env_over and not term:
                trunc = True
                if timeout:
                    code = code or EVENT_NAMES.index("timeout")
            rewards[name] = reward[s]
            terms[name], truncs[name] = term, trunc
            infos[name] = {
                "reward_terms": {k: v[s] for k, v in term_vals.items()},
                "event": EVENT_NAMES[code] if code else None,
                "speed": speed[s],
                "vehicle_id": vid[s],
            }
            if term or trunc:
                finished.append(s)
                infos[name]["kpis"] = {
                    k: (bool(v[0, s]) if v.dtype == torch.bool else float(v[0, s])) for k, v in kpis.items()
                }
        # Observe before any respawn: finished cars' slots still hold their last state.
        row, ids = self._rows()
        ids_l = ids[0].tolist()
        obs = {}
        for name, s in stepped.items():
            obs[name] = row(s)
            infos[name]["neighbor_ids"] = ids_l[s]
        done_names = {self._slot_agent[s] for s in finished}
        self.agents = [a for a in self.agents if a not in done_names]
        if env_over:
            self.world.state.alive[0, : self.config.num_learned] = False
            self.agents = []
        elif self.config.respawn and finished:
            mask = torch.zeros(1, self.config.num_learned, dtype=torch.bool)
            mask[0, finished] = True
            self.world.spawn_learned(mask)
            self._name_slots(finished)
            new_obs, new_infos = self._observe()
            # The cars that go on see the new cars too (as the vector env's rows do): the state
            # they act on next.
            for name in self.agents:
                if name in stepped:
                    obs[name] = new_obs[name]
                    infos[name]["neighbor_ids"] = new_infos[name]["neighbor_ids"]
            for s in finished:
                name = self._slot_agent[s]
                assert name is not None
                obs[name] = new_obs[name]
                rewards[name], terms[name], truncs[name] = 0.0, False, False
                infos[name] = {
                    **new_infos[name],
                    "reward_terms": dict.fromkeys(self.variant.term_names, 0.0),
                    "event": None,
                    "speed": float(self.world.state.speed[0, s]),
                }
        if self.render_mode == "human":
            self.render()
        return obs, rewards, terms, truncs, infos

    # ---------------------------------------------------------------- extras
    def scripted_actions(self) -> dict[str, int | np.ndarray]:
        """The scripted controller's action for every alive agent (the ``scripted`` baseline):
        ``[accel, steer]`` for ``continuous``, a meta-action index for ``meta``
        (:meth:`mazone.core.actions.meta.MetaActions.expert`)."""
        if self.config.action_type == "meta":
            labels = self.variant.actions.expert()[0].numpy()
            return {n: int(labels[s]) for s, n in enumerate(self._slot_agent) if n in self.agents}
        if self.config.action_type != "continuous":
            raise ValueError(
                "scripted_actions() needs action_type 'continuous' or 'meta' "
                f"(this env has {self.config.action_type!r})"
            )
        a = self.world.scripted_learned_actions()[0].numpy()
        return {n: a[s].astype(np.float32) for s, n in enumerate(self._slot_agent) if n in self.agents}

    def baseline_observation(self, kind: str = "empty_road") -> torch.Tensor:
        """Attribution baseline ``[F]`` (see :func:`mazone.vector.baseline_observation`)."""
        from mazone.vector import baseline_observation

        return baseline_observation(self.world, self.variant, kind)

    def road_drawing(self) -> RoadDrawing:
        """The static road as a :class:`mazone.viz.frame.RoadDrawing` (built once, cached)."""
        if self._drawing is None:
            from mazone.viz.frame import road_drawing_from_network

            area = self.world.scenario.junction_area
            self._drawing = road_drawing_from_network(self.world.scenario.network, intersection_area=area)
        return self._drawing

    def vehicle_frame(self) -> VehicleFrame:
        """The vehicles now, as a :class:`mazone.viz.frame.VehicleFrame`."""
        from mazone.viz.frame import VehicleFrame

        st = self.world.state
        m = st.alive[0]
        return VehicleFrame(
            id=st.vid[0][m].numpy().astype(np.int64),
            x=st.x[0][m].numpy().astype(np.float64),
            y=st.y[0][m].numpy().astype(np.float64),
            heading=st.heading[0][m].numpy().astype(np.float64),
            speed=st.speed[0][m].numpy().astype(np.float64),
            length=st.length[0][m].numpy().astype(np.float64),
            width=st.width[0][m].numpy().astype(np.float64),
            learned=st.learned[0][m].numpy().astype(bool),
            route=self._learned_routes(),
        )

    def _learned_routes(self) -> dict[int, np.ndarray]:
        """Vehicle id -> the centreline ahead of each learned car, up to its goal."""
        st, routes = self.world.state, self.world.routes
        out = {}
        for slot in range(self.config.num_learned):  # a few learned cars, for drawing only
            if bool(st.alive[0, slot]):
                r = int(st.route[0, slot])
                a = int(routes.point_index(st.s[0, slot]))
                b = int(routes.point_index(st.goal_s[0, slot]))
                out[int(st.vid[0, slot])] = routes.points[r, a : b + 1 : 4].numpy().astype(np.float64)
        return out

    def render(self) -> np.ndarray | None:
        """``rgb_array``: the top-down image ``[H, W, 3]`` uint8; ``human``: shows it (returns
        ``None``); ``None``: nothing."""
        if self.render_mode is None:
            return None
        from mazone.viz.render import render_top_down

        frame = self.vehicle_frame()
        xmin, xmax, ymin, ymax = self.world.observer.extent
        if xmax - xmin > FOLLOW_ASPECT * (ymax - ymin):
            from mazone.viz.render import follow_center

            image = render_top_down(self.road_drawing(), frame, center=follow_center(frame), pixels_per_meter=5.0)
        else:
            image = render_top_down(self.road_drawing(), frame)
        if self.render_mode == "rgb_array":
            return image
        self._show(image)
        return None

    def _show(self, image: np.ndarray) -> None:
        """``image`` in the pygame window at ``render_fps``. The window is pygame's one display,
        shared by the human-mode envs of a process (opened by the first, closed with the last)."""
        import warnings

        os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
        if self._window is False:
            return
        try:
            import pygame
        except ImportError as exc:  # highway-env brings pygame; without it nothing can be shown
            warnings.warn(f"render_mode='human' needs pygame ({exc}); frames are not shown", stacklevel=3)
            self._window = False
            return
        size = (image.shape[1], image.shape[0])
        try:
            if not pygame.display.get_init() or pygame.display.get_surface() is None:
                pygame.display.init()
                pygame.display.set_mode(size)
                pygame.display.set_caption(self.metadata["name"])
            driver = pygame.display.get_driver()
        except pygame.error as exc:
            driver, reason = None, str(exc)
        else:
            reason = f"SDL video driver {driver!r}"
        if driver is None or driver in NO_DISPLAY_DRIVERS:
            warnings.warn(f"render_mode='human': no display ({reason}); frames are not shown", stacklevel=3)
            self._window = False
            if not _HUMAN_ENVS and pygame.display.get_init():
                pygame.display.quit()
            return
        self._window = True
        _HUMAN_ENVS.add(id(self))
        window = pygame.display.get_surface()
        if window.get_size() != size:
            window = pygame.display.set_mode(size)
        pygame.event.pump()
        window.blit(pygame.surfarray.make_surface(image.swapaxes(0, 1)), (0, 0))
        pygame.display.flip()
        if self._clock is None:
            self._clock = pygame.time.Clock()
        self._clock.tick(self.metadata["render_fps"])

    def close(self) -> None:
        self._drawing = None
        if self._window:
            _HUMAN_ENVS.discard(id(self))
            if not _HUMAN_ENVS:  # the last human-mode env closes the shared window
                import pygame

                pygame.display.quit()
        self._window = None
