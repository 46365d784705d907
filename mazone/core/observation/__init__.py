"""Observation sets (``observation``), batched over ``[W, L]`` learned slots: one module each.

| ``observation`` | module | per agent | features |
|---|---|---|---|
| ``default`` | :mod:`.default` | ``Box(-1, 1, (F,))`` | the engine's vector (:mod:`.observer`) |
| ``carintersect`` | :mod:`.carintersect` | ``Box(-1, 1, (F,))`` | CarIntersect's groups (``carintersect_features``) |
| ``highway_paper`` | :mod:`.highway_paper` | ``Box(-1, 1, (F,))`` | the highway paper's ego / objects / lane markers |
| ``bev`` | :mod:`.bev` | ``Box(0, 1, (4, H, W))`` | top-down raster: road, route, other vehicles, ego |
| ``vector+bev`` | :mod:`.bev` | ``Dict(vector=Box, bev=Box)`` | the default vector and the raster |

Every vector feature has a declared raw range ``[low, high]`` in physical units and is normalised
as ``obs = 2 (raw - low) / (high - low) - 1`` (clipped to ``[-1, 1]``); the raw ("real") values are
returned beside it (``VectorEnv.raw_observation()``). Image sets report the raw values of the
default vector. ``feature_names`` / ``observation_layout`` name every vector entry (for a ``bev``
set, the channels: ``bev_road`` ... with layout ``{"bev": slice(0, 4)}``). :mod:`.sets` maps the
names to the sets.
"""
