"""Units shared by every layer: ROS times are integer nanoseconds, the core works in seconds."""

#: Nanoseconds per second (``builtin_interfaces/Time``: ``sec * NS_PER_S + nanosec``).
NS_PER_S = 1_000_000_000
