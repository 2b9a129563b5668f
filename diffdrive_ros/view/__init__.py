"""
The live view: a Foxglove WebSocket bridge for the package's topics (``view`` executable).

:mod:`.topics` says which ROS topics are the package's (ROS-free), :mod:`.description` expands
the robot description and turns ``joint_states`` into the wheels' transforms (ROS-free), and
:mod:`.bridge` and :mod:`.player` serve the live graph or a recorded bag on a Foxglove server.
"""
