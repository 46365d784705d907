"""The default Rerun blueprint of a mazone recording (see :mod:`mazone.viz.rerun_logger`)."""

from __future__ import annotations

import rerun.blueprint as rrb

from mazone.viz.render import GRASS_RGB


def default_blueprint(
    bounds: tuple[float, float, float, float] | None = None,
) -> rrb.Blueprint:
    """The layout sent with every recording.

    Args:
        bounds: ``(x_min, y_min, x_max, y_max)`` [m] the top-down view opens on; ``None`` lets the
            viewer fit everything.

    """
    visual_bounds = None
    if bounds is not None:
        x0, y0, x1, y1 = bounds
        visual_bounds = rrb.VisualBounds2D(x_range=[x0, x1], y_range=[y0, y1])
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial2DView(
                origin="world",
                name="top-down",
                background=GRASS_RGB,
                visual_bounds=visual_bounds,
            ),
            rrb.Vertical(
                rrb.TimeSeriesView(origin="agents", name="agents"),
                rrb.Tabs(
                    rrb.BarChartView(origin="attribution/features", name="feature attribution"),
                    rrb.TextDocumentView(origin="attribution/feature_names", name="feature index"),
                ),
                rrb.TextLogView(
                    origin="/",
                    contents=["+ /attribution/decision", "+ /world/events/log"],
                    name="decisions and events",
                ),
            ),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )
