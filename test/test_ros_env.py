"""The ROS process set-up (rocket_ads.ros_env): the Ctrl-C filter of rclpy's Future.__del__."""

from __future__ import annotations

import gc
import sys
from typing import Any

import pytest

from rocket_ads import ros_env


def test_ctrl_c_filter_drops_only_rclpy_future_del(monkeypatch: pytest.MonkeyPatch) -> None:
    from rclpy.task import Future

    seen: list[Any] = []
    monkeypatch.setattr(sys, "unraisablehook", seen.append)
    ros_env.install_ctrl_c_filter()
    ros_env.install_ctrl_c_filter()  # idempotent: wrapped once
    assert getattr(sys.unraisablehook, "_rocket_ads_ctrl_c_filter", False)

    # what a KeyboardInterrupt inside Future.__init__ leaves behind: no _exception attribute
    f = Future.__new__(Future)
    del f
    gc.collect()
    assert seen == []

    class Other:
        def __del__(self) -> None:
            raise AttributeError("not rclpy's")

    o = Other()
    del o
    gc.collect()
    assert len(seen) == 1 and seen[0].exc_type is AttributeError
    assert "not rclpy's" in str(seen[0].exc_value)


def test_ctrl_c_filter_is_part_of_the_safe_defaults(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(sys, "unraisablehook", lambda u: None)
    monkeypatch.setenv("ROS_LOG_DIR", "/tmp/rocket_ads_test_ros_log")
    ros_env.apply_safe_defaults()
    assert getattr(sys.unraisablehook, "_rocket_ads_ctrl_c_filter", False)
