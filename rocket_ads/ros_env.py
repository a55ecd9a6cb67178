"""Safe ROS 2 process environment, applied before ``rclpy`` is initialised.

Default DDS discovery multicasts on the external interface; every ROS process this project
starts therefore keeps discovery on this machine (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``
unless the user set it) and logs to a writable ``ROS_LOG_DIR``.  Values the user already set
are respected.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path


def apply_safe_defaults(log_dir: str | os.PathLike[str] | None = None) -> None:
    """Set ``ROS_AUTOMATIC_DISCOVERY_RANGE`` and ``ROS_LOG_DIR`` where they are unset."""
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    if "ROS_LOG_DIR" not in os.environ:
        base = (
            Path(log_dir)
            if log_dir is not None
            else Path(tempfile.gettempdir()) / "rocket_ads_ros_log"
        )
        base.mkdir(parents=True, exist_ok=True)
        os.environ["ROS_LOG_DIR"] = str(base)
