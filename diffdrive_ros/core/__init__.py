"""
The ROS-free core: numpy only (and the standard library), scalars or arrays alike.

Equation numbers are those of Phayuth, *My Lecture Note: Mobile Robot*, 2023. Modules:
:mod:`.kinematics` (eqs. 1.2-1.9), :mod:`.integrators` (eqs. 1.10-1.11 and the exact arc),
:mod:`.limits` (velocity and acceleration limits), :mod:`.base` (the simulated base the node and
replay both step), :mod:`.dynamics` (eqs. 2.1-2.14), :mod:`.controllability` (§1.4),
:mod:`.trajectories` and :mod:`.tracking` (eqs. 1.12-1.13, Kanayama feedback and the tick
policy of the trajectory node), :mod:`.geometry` (angle wrapping, yaw <-> quaternion, pose
errors), :mod:`.analysis` (tracking metrics) and :mod:`.units`. The core takes plain values
(``BaseConfig``, trajectory objects); :mod:`diffdrive_ros.params` builds them from parameters,
and ``test/core/test_imports.py`` checks that nothing else is imported.
"""
