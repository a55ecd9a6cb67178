"""Safe ROS 2 process environment, applied before ``rclpy`` is initialised.

Default DDS discovery multicasts on the external interface; every ROS process this project
starts therefore keeps discovery on this machine (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``
unless the user set it) and logs to a writable ``ROS_LOG_DIR``.  Values the user already set
are respected.

It also keeps a Ctrl-C quiet (:func:`install_ctrl_c_filter`): a KeyboardInterrupt that lands
inside ``rclpy.task.Future.__init__`` leaves the future without ``_exception``, and its
``__del__`` then prints "Exception ignored in ... AttributeError" with a traceback of
rclpy's (seen on the player's Ctrl-C test: rare, a matter of timing).
"""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path
from typing import Any


def apply_safe_defaults(log_dir: str | os.PathLike[str] | None = None) -> None:
    """Set ``ROS_AUTOMATIC_DISCOVERY_RANGE`` and ``ROS_LOG_DIR`` where they are unset, and
    :func:`install_ctrl_c_filter`."""
    install_ctrl_c_filter()
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    if "ROS_LOG_DIR" not in os.environ:
        base = (
            Path(log_dir)
            if log_dir is not None
            else Path(tempfile.gettempdir()) / "rocket_ads_ros_log"
        )
        base.mkdir(parents=True, exist_ok=True)
        os.environ["ROS_LOG_DIR"] = str(base)


def _is_rclpy_future_del(unraisable: Any) -> bool:
    obj = unraisable.object
    return (
        unraisable.exc_type is AttributeError
        and getattr(obj, "__module__", None) == "rclpy.task"
        and getattr(obj, "__qualname__", None) == "Future.__del__"
    )


def install_ctrl_c_filter() -> None:
    """Drop the one unraisable exception a Ctrl-C leaves behind in rclpy, pass on the rest.

    ``sys.unraisablehook`` is wrapped once (idempotent): an ``AttributeError`` raised by
    ``rclpy.task.Future.__del__`` (a future whose ``__init__`` a KeyboardInterrupt cut short)
    is ignored; every other unraisable exception goes to the previous hook unchanged.
    """
    prev = sys.unraisablehook
    if getattr(prev, "_rocket_ads_ctrl_c_filter", False):
        return

    def hook(unraisable: Any) -> None:
        if not _is_rclpy_future_del(unraisable):
            prev(unraisable)

    hook._rocket_ads_ctrl_c_filter = True  # type: ignore[attr-defined]
    sys.unraisablehook = hook
