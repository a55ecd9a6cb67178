"""rocket_ads: attitude reconstruction and in-flight calibration for spinning sounding rockets.

The estimation core (``attitude``, ``sensors``, ``reference``, ``estimation``, ``simulation``,
``analysis``) is free of ROS: numpy/scipy functions on arrays.  ``nodes`` holds the thin rclpy
adapters, ``bag_io`` all rosbag2 reading and writing, ``cli`` the ``rocket-ads`` command.
"""

__version__ = "0.1.0"
