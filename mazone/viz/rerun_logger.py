"""Rerun logging of mazone episodes: road, vehicles, events, attribution overlays, time series.

Entity paths (the recording contract; every temporal row is on the ``step`` sequence timeline)::

    world/road/surface            static  LineStrips2D  one lane-wide strip per lane
    world/road/intersection       static  LineStrips2D  the junction area, filled by scanlines
    world/road/centers            static  LineStrips2D  lane center lines
    world/road/markings/continuous static LineStrips2D  solid lane edges
    world/road/markings/striped   static  LineStrips2D  one strip per dash
    world/vehicles/learned        step    LineStrips2D  closed body outlines, labelled by agent name
    world/vehicles/scripted       step    LineStrips2D  closed body outlines, labelled ``#<id>``
    world/vehicles/headings       step    Arrows2D      centre -> front of every car
    world/vehicles/trails         step    LineStrips2D  the last ``trail_length`` positions
    world/vehicles/routes         step    LineStrips2D  learned cars' routes (on change)
    world/events/<kind>           step    Points2D      recent collision / off_road / arrived ...
    world/events/log              step    TextLog       one line per event
    world/attribution/<agent>/links     step LineStrips2D ego -> neighbour, width/colour = share
    world/attribution/<agent>/attended  step Points2D     tint disc on each attended car
    attribution/features          step    BarChart      per-feature attribution, selected agent
    attribution/feature_names     static  TextDocument  bar index -> feature name
    attribution/decision          step    TextLog       "<agent>: <decision> | top features"
    agents/<agent>/speed          step    Scalars       [m/s]
    agents/<agent>/action/<name>  step    Scalars       each action component
    agents/<agent>/action_prob/<name> step Scalars      each action probability
    agents/<agent>/reward/<term>  step    Scalars       each raw reward term, and ``total``

A default blueprint (top-down view of ``world``, time series of ``agents``, the bar chart and the
text logs) is sent with the recording.
"""

from __future__ import annotations

import os
import uuid
import warnings
from collections import defaultdict, deque
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import TracebackType

import numpy as np
import rerun as rr

from mazone.viz.blueprint import default_blueprint
from mazone.viz.frame import RoadDrawing, VehicleEvent, VehicleFrame
from mazone.viz.overlays import (
    EVENT_MARKER_RADIUS_M,
    EVENT_RGB,
    TRAIL_LEARNED_RGBA,
    TRAIL_SCRIPTED_RGBA,
    vehicle_trails,
)
from mazone.viz.render import (
    LEARNED_RGB,
    SCRIPTED_RGB,
)
from mazone.viz.rerun_layers import Z_EVENT, Z_ROUTE, Z_TRAIL, Z_VEHICLE, log_attention, log_road

FILE_BATCHER = rr.ChunkBatcherConfig(flush_tick=2.0, flush_num_bytes=16 * 1024 * 1024)
"""Chunk batching of file recordings (the default flushes every 200 ms: many tiny chunks)."""
_WARN_EVENTS = frozenset({"collision", "off_road"})


def _closed_outlines(corners: np.ndarray) -> np.ndarray:
    """``[M, 4, 2]`` corners -> ``[M, 5, 2]`` closed loops."""
    return np.concatenate([corners, corners[:, :1]], axis=1)


def _as_vector(value: object, name: str) -> np.ndarray:
    v = np.asarray(value, dtype=np.float64).reshape(-1)
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{name} must be finite, got {v}")
    return v


def _check_labels(labels: Sequence[str], values: np.ndarray, agent: str, key: str) -> None:
    if len(labels) != values.shape[0]:
        raise ValueError(f"agents[{agent!r}][{key!r}] has {len(labels)} names for {values.shape[0]} values")


def partial_path(path: str | Path) -> Path:
    """``NAME.partial.rrd`` beside ``path``: where an interrupted recording of ``path`` goes."""
    path = Path(path)
    return path.with_name(f"{path.stem}.partial.rrd")


class RerunLogger:
    """Write one mazone episode (or several, on one ``step`` timeline) to Rerun.

    Args:
        path: ``.rrd`` file to write. Data is streamed to a temporary file next to it and moved
            into place by :meth:`close`, so readers never see a partial recording and an
            interrupted run never replaces an earlier file (what it logged goes to
            :attr:`partial_path`, ``NAME.partial.rrd``, instead). ``None``: no
            file; attach a sink yourself (``logger.recording.spawn()``, ``.connect_grpc()``) or
            pass ``recording``.
        application_id: Rerun application id of the recording (blueprints are per application).
        recording: an existing stream to log into, instead of ``path`` (its sinks and settings
            stay the caller's; :meth:`close` only flushes it); default: a fresh stream of this
            logger's own (never the global one).
        trail_length: positions kept per vehicle trail [steps], ``>= 2``.
        max_trail_jump_m: a move longer than this in one step [m] starts a new trail.
        event_persist_steps: how long an event marker stays on screen [steps], ``>= 1``.
        selected_agent: the agent whose per-feature bar chart is logged; default: the first agent
            attributed, then the next one each time the selected car leaves.
        action_names: names of the action components (e.g. ``("acceleration", "steering")``);
            default ``a0, a1, ...``. A per-agent ``"action_names"`` entry overrides it.
        series_flush_steps: the ``agents/...`` scalars are buffered and sent as columns every
            this many steps (and on :meth:`close`): one ``rr.log`` per scalar costs more than the
            whole simulation step. A live viewer sees them up to this many steps late.

    """

    def __init__(
        self,
        path: str | os.PathLike[str] | None = None,
        application_id: str = "mazone",
        recording: rr.RecordingStream | None = None,
        trail_length: int = 30,
        max_trail_jump_m: float = 15.0,
        event_persist_steps: int = 20,
        selected_agent: str | None = None,
        action_names: Sequence[str] | None = None,
        series_flush_steps: int = 50,
    ) -> None:
        if not (isinstance(trail_length, int) and trail_length >= 2):
            raise ValueError(f"trail_length must be an int >= 2 [steps], got {trail_length!r}")
        if not (isinstance(event_persist_steps, int) and event_persist_steps >= 1):
            raise ValueError(f"event_persist_steps must be an int >= 1 [steps], got {event_persist_steps!r}")
        if not (isinstance(series_flush_steps, int) and series_flush_steps >= 1):
            raise ValueError(f"series_flush_steps must be an int >= 1 [steps], got {series_flush_steps!r}")
        if not max_trail_jump_m > 0:
            raise ValueError(f"max_trail_jump_m must be > 0 [m], got {max_trail_jump_m!r}")
        if path is not None and recording is not None:
            raise ValueError("pass path (a file of the logger's own) or recording, not both")
        self.path = Path(path) if path is not None else None
        if self.path is not None and self.path.suffix != ".rrd":
            raise ValueError(f"path must end in .rrd, got {str(self.path)!r}")
        self._tmp_path: Path | None = None
        if recording is None:
            # a file is read after the run: big chunks load much faster than 200 ms slices
            batcher = FILE_BATCHER if self.path is not None else None
            recording = rr.RecordingStream(application_id, recording_id=uuid.uuid4(), batcher_config=batcher)
            recording.set_log_time_enabled(False)
        self.recording = recording
        if self.path is not None:
            if self.path.is_dir():  # found late otherwise: when the finished file is moved there
                raise IsADirectoryError(f"the recording path {str(self.path)!r} is a folder (name a .rrd file)")
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._tmp_path = self.path.with_name(f".{self.path.name}.{uuid.uuid4().hex[:8]}.tmp")
            try:
                self.recording.save(self._tmp_path)
            except RuntimeError as exc:  # rerun's own error for a file it cannot create
                raise OSError(f"cannot write the recording {str(self.path)!r}: {exc}") from None
        self.trail_length = trail_length
        self.max_trail_jump_m = float(max_trail_jump_m)
        self.event_persist_steps = event_persist_steps
        self.selected_agent = selected_agent
        self._fixed_selection = selected_agent is not None
        self.action_names = tuple(action_names) if action_names is not None else None
        self._blueprint_sent = False
        self._steps_logged = 0
        self._view_bounds: tuple[float, float, float, float] | None = None
        self._closed = False
        self._history: deque[tuple[np.ndarray, np.ndarray]] = deque(maxlen=trail_length)
        self._route_key: tuple[int, ...] | None = None
        self._events: deque[tuple[int, VehicleEvent]] = deque()
        self._event_kinds: set[str] = set()
        self._live_agents: set[str] = set()
        self._overlaid: set[str] = set()
        self._feature_names: tuple[str, ...] | None = None
        self._names_of: dict[int, str] = {}
        self.series_flush_steps = series_flush_steps
        self._series: defaultdict[str, list[tuple[int, float]]] = defaultdict(list)
        self._series_rows = 0

    # -- lifecycle ---------------------------------------------------------------------------
    def __enter__(self) -> RerunLogger:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if exc_type is None:
            self.close()
        elif self._steps_logged == 0:
            self.abort()
        else:
            try:
                self.close(partial=True)
            except OSError as move_exc:  # the block's own exception goes on; say where the data is
                warnings.warn(f"RerunLogger: {move_exc}", RuntimeWarning, stacklevel=2)

    @property
    def partial_path(self) -> Path | None:
        """Where an interrupted recording goes (``NAME.partial.rrd`` beside ``path``)."""
        return None if self.path is None else partial_path(self.path)

    def close(self, partial: bool = False) -> None:
        """Flush, finalise the file and move it to ``path`` (idempotent).

        Args:
            partial: the run stopped early: the file goes to :attr:`partial_path` instead, so
                that an earlier complete recording at ``path`` survives. Leaving a ``with`` block
                by an exception (Ctrl-C included) once steps were logged does this: the steps
                logged so far are kept (a crashed training run leaves its recording). An
                exception before the first :meth:`log_step` calls :meth:`abort` instead.
        """
        if self._closed:
            return
        self._ensure_blueprint()
        self.flush_series()
        self._closed = True
        self.recording.flush()
        if self._tmp_path is not None and self.path is not None:
            self.recording.disconnect()
            target = self.partial_path if partial else self.path
            try:
                os.replace(self._tmp_path, target)
            except OSError as exc:  # e.g. a folder made at the path meanwhile: keep the data, say where
                kept = str(self._tmp_path)
                raise OSError(f"cannot move the recording to {str(target)!r} ({exc}); it is kept in {kept!r}") from None

    def abort(self) -> None:
        """Stop without writing ``path`` (the temporary file is deleted; idempotent)."""
        if self._closed:
            return
        self._closed = True
        if self._tmp_path is not None:
            self.recording.disconnect()
            self._tmp_path.unlink(missing_ok=True)

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError("RerunLogger is closed")

    def _ensure_blueprint(self, agents: Sequence[str] = ()) -> None:
        if not self._blueprint_sent:
            self.recording.send_blueprint(default_blueprint(self._view_bounds, agents))
            self._blueprint_sent = True

    def _set_step(self, step: int) -> None:
        if not (isinstance(step, int | np.integer) and step >= 0):
            raise ValueError(f"step must be an int >= 0, got {step!r}")
        self.recording.set_time("step", sequence=int(step))

    # -- static road -------------------------------------------------------------------------
    def log_road(
        self,
        drawing: RoadDrawing,
        view_bounds: tuple[float, float, float, float] | None = None,
    ) -> None:
        """Log the static road under ``world/road``.

        Args:
            drawing: the road.
            view_bounds: ``(x_min, y_min, x_max, y_max)`` [m] the top-down view opens on
                (default ``drawing.bounds``). The blueprint is sent with the first
                :meth:`log_step` (it gives the agents there a time-series tab each).

        """
        self._check_open()
        drawing.validate()
        if not self._blueprint_sent:
            self._view_bounds = view_bounds if view_bounds is not None else drawing.bounds
        log_road(self.recording, drawing)

    # -- per step ----------------------------------------------------------------------------
    def log_step(
        self,
        step: int,
        frame: VehicleFrame,
        agents: Mapping[str, Mapping[str, object]] | None = None,
        events: Sequence[VehicleEvent] | None = None,
    ) -> None:
        """Log the vehicles, the per-agent time series and the events of one step.

        Args:
            step: the ``step`` timeline value, ``>= 0``.
            frame: all vehicles of the world.
            agents: agent name -> values of this step; every key is optional:
                ``"vehicle_id"`` (int, labels the car), ``"speed"`` [m/s], ``"action"`` (vector),
                ``"action_names"``, ``"action_probs"`` (vector), ``"action_labels"``,
                ``"reward_terms"`` (name -> raw term), ``"reward"`` (weighted total),
                ``"done"`` (``True``: the agent finished on the transition into this step and
                only its last reward is logged). Attribution overlays of agents that are not
                listed, or are done, are cleared.
            events: what happened this step.

        """
        self._check_open()
        frame.validate()
        self._set_step(step)
        self._steps_logged += 1
        agents = agents or {}
        self._ensure_blueprint(list(agents))
        for name, values in agents.items():
            if "vehicle_id" in values:
                self._names_of[int(values["vehicle_id"])] = name
        self._log_vehicles(frame)
        self._log_agents(int(step), agents)
        self._update_live_agents({n for n, v in agents.items() if not v.get("done", False)})
        self._log_events(int(step), events or ())

    def reset_trails(self) -> None:
        """Forget the position history (call at an episode boundary)."""
        self._history.clear()

    def log_message(self, step: int, text: str, level: str = "INFO") -> None:
        """Add a line to the event log ``world/events/log`` (e.g. ``"episode 2 starts"``)."""
        self._check_open()
        self._set_step(step)
        self.recording.log("world/events/log", rr.TextLog(text, level=level))

    def _log_vehicles(self, frame: VehicleFrame) -> None:
        rec = self.recording
        outlines = _closed_outlines(frame.corners())
        learned = frame.learned
        ids = frame.id
        names = [self._names_of.get(int(i), f"#{int(i)}") for i in ids[learned]]
        rec.log(
            "world/vehicles/learned",
            rr.LineStrips2D(
                outlines[learned],
                radii=0.3,
                colors=LEARNED_RGB,
                labels=names,
                draw_order=Z_VEHICLE,
            ),
        )
        rec.log(
            "world/vehicles/scripted",
            rr.LineStrips2D(
                outlines[~learned],
                radii=0.15,
                colors=SCRIPTED_RGB,
                labels=[f"#{int(i)}" for i in ids[~learned]],
                draw_order=Z_VEHICLE,
            ),
        )
        centers = np.stack([frame.x, frame.y], axis=-1)
        fwd = np.stack([np.cos(frame.heading), np.sin(frame.heading)], axis=-1)
        colors = np.where(learned[:, None], LEARNED_RGB, SCRIPTED_RGB).astype(np.uint8)
        rec.log(
            "world/vehicles/headings",
            rr.Arrows2D(
                origins=centers,
                vectors=fwd * (frame.length / 2)[:, None],
                radii=0.12,
                colors=colors,
                draw_order=Z_VEHICLE,
            ),
        )
        self._history.append((ids.copy(), centers))
        trail_ids, trails = vehicle_trails(
            np.concatenate([h[0] for h in self._history]),
            np.concatenate([h[1] for h in self._history]),
            ids,
            self.max_trail_jump_m,
        )
        trail_colors = np.where(
            np.isin(trail_ids, ids[learned])[:, None], TRAIL_LEARNED_RGBA, TRAIL_SCRIPTED_RGBA
        ).astype(np.uint8)
        rec.log(
            "world/vehicles/trails",
            rr.LineStrips2D(trails, radii=0.1, colors=trail_colors, draw_order=Z_TRAIL),
        )
        route_key = tuple(sorted(frame.route))
        if route_key != self._route_key:
            self._route_key = route_key
            rec.log(
                "world/vehicles/routes",
                rr.LineStrips2D(
                    [frame.route[k] for k in route_key],
                    radii=0.25,
                    colors=(*LEARNED_RGB, 110),
                    labels=[self._names_of.get(k, f"#{k}") for k in route_key],
                    show_labels=False,
                    draw_order=Z_ROUTE,
                ),
            )

    def _log_agents(self, step: int, agents: Mapping[str, Mapping[str, object]]) -> None:
        series = self._series
        for name, values in agents.items():
            base = f"agents/{name}"
            if "speed" in values:
                series[f"{base}/speed"].append((step, float(values["speed"])))
            if "action" in values:
                action = _as_vector(values["action"], f"agents[{name!r}]['action']")
                labels = values.get("action_names", self.action_names)
                labels = labels or [f"a{i}" for i in range(action.shape[0])]
                _check_labels(labels, action, name, "action_names")
                for label, v in zip(labels, action, strict=True):
                    series[f"{base}/action/{label}"].append((step, float(v)))
            if "action_probs" in values:
                probs = _as_vector(values["action_probs"], f"agents[{name!r}]['action_probs']")
                labels = values.get("action_labels") or [str(i) for i in range(probs.shape[0])]
                _check_labels(labels, probs, name, "action_labels")
                for label, v in zip(labels, probs, strict=True):
                    series[f"{base}/action_prob/{label}"].append((step, float(v)))
            terms = values.get("reward_terms") or {}
            for term, v in terms.items():
                series[f"{base}/reward/{term}"].append((step, float(v)))
            if "reward" in values:
                series[f"{base}/reward/total"].append((step, float(values["reward"])))
        self._series_rows += 1
        if self._series_rows >= self.series_flush_steps:
            self.flush_series()

    def flush_series(self) -> None:
        """Send the buffered ``agents/...`` scalars, one columnar chunk per series."""
        for path, points in self._series.items():
            if points:
                steps, values = zip(*points, strict=True)
                self.recording.send_columns(
                    path,
                    indexes=[rr.TimeColumn("step", sequence=steps)],
                    columns=rr.Scalars.columns(scalars=values),
                )
        self._series.clear()
        self._series_rows = 0

    def _update_live_agents(self, live: set[str]) -> None:
        for gone in sorted(self._overlaid - live):
            self.recording.log(f"world/attribution/{gone}", rr.Clear(recursive=True))
        self._overlaid &= live
        self._live_agents = live
        if not self._fixed_selection and self.selected_agent not in live:
            self.selected_agent = None

    def _log_events(self, step: int, events: Sequence[VehicleEvent]) -> None:
        rec = self.recording
        for e in events:
            self._events.append((step, e))
            who = e.agent if e.agent is not None else f"#{e.vehicle_id}"
            level = "WARN" if e.kind in _WARN_EVENTS else "INFO"
            rec.log("world/events/log", rr.TextLog(f"{who}: {e.kind}", level=level))
        changed = bool(events)
        while self._events and self._events[0][0] <= step - self.event_persist_steps:
            self._events.popleft()
            changed = True
        if not changed:
            return
        kinds = sorted({e.kind for _, e in self._events} | self._event_kinds)
        for kind in kinds:
            recent = [e for _, e in self._events if e.kind == kind]
            rec.log(
                f"world/events/{kind}",
                rr.Points2D(
                    [(e.x, e.y) for e in recent] if recent else np.zeros((0, 2)),
                    radii=EVENT_MARKER_RADIUS_M,
                    colors=EVENT_RGB.get(kind, (255, 255, 255)),
                    labels=[e.agent or f"#{e.vehicle_id}" for e in recent],
                    draw_order=Z_EVENT,
                ),
            )
        self._event_kinds = {k for k in kinds if any(e.kind == k for _, e in self._events)}

    # -- attribution -------------------------------------------------------------------------
    def log_attribution(
        self,
        step: int,
        agent_name: str,
        ego_xy: Sequence[float] | np.ndarray,
        neighbor_xy: np.ndarray,
        neighbor_shares: np.ndarray,
        feature_names: Sequence[str],
        feature_attr: np.ndarray,
        decision_text: str,
        convergence_delta: float | None = None,
    ) -> None:
        """Log one learned car's attribution overlay, bar chart and decision text.

        Args:
            step: the ``step`` timeline value.
            agent_name: the agent (``learned_<n>``).
            ego_xy: its position ``(x, y)`` [m].
            neighbor_xy: ``[K, 2]`` [m] position of each observed neighbour slot; rows of
                empty slots may be NaN.
            neighbor_shares: ``[K]`` share of the decision's total absolute attribution carried
                by each neighbour slot, in ``[0, 1]`` (NaN = empty slot).
            feature_names: ``[F]`` names of the observation features.
            feature_attr: ``[F]`` attribution of each feature.
            decision_text: what the policy decided, e.g. ``"accel +1.2 m/s2, steer -0.01 rad"``.
            convergence_delta: the IG completeness error of this attribution, shown in the text.

        """
        self._check_open()
        self._set_step(step)
        ego = _as_vector(ego_xy, "ego_xy")
        nb = np.asarray(neighbor_xy, dtype=np.float64).reshape(-1, 2)
        shares = np.asarray(neighbor_shares, dtype=np.float64).reshape(-1)
        attr = np.asarray(feature_attr, dtype=np.float64).reshape(-1)
        if ego.shape != (2,):
            raise ValueError(f"ego_xy must be (x, y), got shape {ego.shape}")
        if shares.shape[0] != nb.shape[0]:
            raise ValueError(
                f"neighbor_shares has {shares.shape[0]} entries, neighbor_xy has "
                f"{nb.shape[0]} rows; expected one share per neighbour"
            )
        if np.any(shares[np.isfinite(shares)] < -1e-6) or np.any(shares[np.isfinite(shares)] > 1 + 1e-6):
            raise ValueError(f"neighbor_shares must lie in [0, 1], got {shares}")
        if len(feature_names) != attr.shape[0]:
            raise ValueError(
                f"feature_names has {len(feature_names)} entries, feature_attr has "
                f"{attr.shape[0]}; expected one name per feature"
            )
        rec = self.recording
        log_attention(rec, f"world/attribution/{agent_name}", ego, nb, shares)
        self._overlaid.add(agent_name)
        if self.selected_agent is None and (not self._live_agents or agent_name in self._live_agents):
            self.selected_agent = agent_name
        names = tuple(feature_names)
        if names != self._feature_names:
            self._feature_names = names
            table = "\n".join(f"| {i} | {n} |" for i, n in enumerate(names))
            rec.log(
                "attribution/feature_names",
                rr.TextDocument(f"| bar | feature |\n|---|---|\n{table}", media_type="text/markdown"),
                static=True,
            )
        if agent_name == self.selected_agent:
            rec.log("attribution/features", rr.BarChart(attr))
        top = np.argsort(-np.abs(attr))[:3]
        text = f"{agent_name}: {decision_text} | top: " + ", ".join(f"{names[i]} {attr[i]:+.3f}" for i in top)
        if convergence_delta is not None:
            text += f" | IG delta {convergence_delta:+.1e}"
        rec.log("attribution/decision", rr.TextLog(text))
