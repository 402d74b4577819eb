"""ROS 2 interoperability (extra ``ros2``): the bridge over rmw_zenoh, and MCAP export of
decision records (extra ``mcap``). See docs/ros2.md.

Nothing is imported here: ``messages`` needs rosbags, ``mcap_export`` the mcap library.
"""

__all__ = ["cli", "codec", "config", "mcap_export", "messages", "rmw", "transport"]
