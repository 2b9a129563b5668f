"""Units shared by every layer: ROS times are integer nanoseconds, the core works in seconds."""

#: Nanoseconds per second (``builtin_interfaces/Time``: ``sec * NS_PER_S + nanosec``).
NS_PER_S = 1_000_000_000
#: The span of ``builtin_interfaces/Time`` (every stamp): ``sec`` is an int32, ``0 <= nanosec <
#: 1e9``.
STAMP_MIN_NS = -2 ** 31 * NS_PER_S
STAMP_MAX_NS = (2 ** 31 - 1) * NS_PER_S + NS_PER_S - 1
