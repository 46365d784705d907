"""Attribution analysis of driving policies (the highway paper, Pankiewicz & Kowalczyk 2022).

- :mod:`mazone.explain.ig`: batched Integrated Gradients (captum-equal) and policy outputs.
- :mod:`mazone.explain.attribution`: baselines (``empty_road``, ``zeros``, user) and per-object
  (neighbour-slot) attribution.
- :mod:`mazone.explain.collect`: thinned policy rollouts and their attribution (:class:`Samples`).
- :mod:`mazone.explain.stats`: t-tests, Welch's ANOVA, Games-Howell, correlations, mutual
  information.
- :mod:`mazone.explain.checks`: dead inputs, mis-normalized inputs, expectations.
- :mod:`mazone.explain.analysis`: everything above on one sample set (``stats.json``).
- :mod:`mazone.explain.report`: ``report.html``, ``stats.json``, ``samples.csv``, figures.
- :mod:`mazone.explain.cli`: ``mazone explain``.
"""
