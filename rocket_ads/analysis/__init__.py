"""Consistency (NEES/NIS/whiteness) and observability analysis (MODEL.md section 9).

* :mod:`.consistency`: NEES, NIS, chi-square bounds, whiteness, :class:`ConsistencyReport`.
* :mod:`.observability`: transition products, observability Gramian, measurement rows,
  Cramer-Rao-type attitude lower bound.
"""
