"""
Learning environments on the simulator's core (issue 29), ROS-free.

:mod:`.observation` (numpy only) builds the observation the environments and ``policy_node``
share. The environments need the optional ``gymnasium`` and ``pettingzoo``; with Gymnasium
installed, importing this package registers ``DiffDriveNav-v0``.
"""
