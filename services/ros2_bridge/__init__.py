"""ROS 2 bridge: pinnbot on rmw_zenoh's wire format, no ROS installed."""
