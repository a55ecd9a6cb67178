"""Postflight products: the solution container and the writers of INTERFACES.md's ``DIR``.

* :class:`PostflightSolution` (``solution.py``) — plain arrays of the filter, smoother,
  innovations and (optional) truth of one flight, with error and NIS statistics.
* :func:`write_products` (``products.py``) — ``attitude.csv``, ``calibration.csv``,
  ``summary.json``, the ``solution/`` bag, written atomically.
* ``plots.py`` — the PNG plots (matplotlib Agg), imported only when plots are drawn.
"""

from rocket_ads.postflight.products import write_products
from rocket_ads.postflight.solution import PostflightSolution, calibration_constancy

__all__ = ["PostflightSolution", "calibration_constancy", "write_products"]
