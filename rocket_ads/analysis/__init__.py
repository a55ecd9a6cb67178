"""Consistency (NEES/NIS/whiteness) and observability analysis (MODEL.md section 9).

* :mod:`.consistency`: NEES, NIS, chi-square bounds, whiteness, :class:`ConsistencyReport`.
* :mod:`.observability`: transition products, observability Gramian, measurement rows,
  Cramer-Rao-type attitude lower bound.
* :mod:`.montecarlo`: Monte Carlo NEES over seeds (process pool, optional Dask).
* :mod:`.baselines`: the 6-state filter, gyro-only propagation, truth-linearised bounds.
* :mod:`.report`, :mod:`.figures`: ``rocket-ads report`` (REPORT.md and the paper's figures).
"""
