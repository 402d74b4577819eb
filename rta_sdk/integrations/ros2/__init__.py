"""ROS 2 interoperability (extra ``ros2``): the bridge over rmw_zenoh, and MCAP export of
decision records (extra ``mcap``). See docs/ros2.md.

Nothing is imported here: ``messages`` needs rosbags, ``mcap`` the mcap library.
"""

__all__ = ["codec", "mcap", "messages", "rmw", "transport"]
