"""The default Rerun blueprint of a mazone recording (see :mod:`mazone.viz.rerun_logger`)."""

from __future__ import annotations

from collections.abc import Sequence

import rerun.blueprint as rrb

from mazone.viz.render import GRASS_RGB


def default_blueprint(
    bounds: tuple[float, float, float, float] | None = None,
    agents: Sequence[str] = (),
) -> rrb.Blueprint:
    """The layout sent with every recording.

    Left: the top-down view of ``world``. Right: the time series (one tab per agent known when the
    blueprint is made, then a tab with every agent: entity queries only match whole subtrees, so
    "the speed of every agent" cannot be one query), the per-feature attribution bar chart (with
    the bar index -> feature name table in a second tab), and the decision / event log.

    Args:
        bounds: ``(x_min, y_min, x_max, y_max)`` [m] the top-down view opens on; ``None`` lets the
            viewer fit everything.
        agents: agents to give a time-series tab of their own (``agents/<name>``).

    """
    visual_bounds = None
    if bounds is not None:
        x0, y0, x1, y1 = bounds
        visual_bounds = rrb.VisualBounds2D(x_range=[x0, x1], y_range=[y0, y1])
    series = [rrb.TimeSeriesView(origin=f"agents/{a}", name=a) for a in agents]
    series.append(rrb.TimeSeriesView(origin="agents", name="all agents"))
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial2DView(
                origin="world",
                name="top-down",
                background=GRASS_RGB,
                visual_bounds=visual_bounds,
            ),
            rrb.Vertical(
                rrb.Tabs(*series),
                rrb.Tabs(
                    rrb.BarChartView(origin="attribution/features", name="feature attribution"),
                    rrb.TextDocumentView(origin="attribution/feature_names", name="feature index"),
                ),
                rrb.TextLogView(
                    origin="/",
                    contents=["+ /attribution/decision", "+ /world/events/log"],
                    name="decisions and events",
                    columns=rrb.TextLogColumns(text_log_columns=["Body"]),
                ),
            ),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )
