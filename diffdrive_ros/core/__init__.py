"""
The ROS-free core: numpy only, scalars or arrays alike.

Modules: :mod:`.kinematics` (eqs. 1.2-1.8), :mod:`.integrators` (eqs. 1.10-1.11 and the exact
arc), :mod:`.limits` (velocity and acceleration limits), :mod:`.base` (the simulated base the
node and replay both step), :mod:`.dynamics` (eqs. 2.1-2.14), :mod:`.controllability` (§1.4),
:mod:`.trajectories` and :mod:`.tracking` (eqs. 1.12-1.13 and feedback).
"""
