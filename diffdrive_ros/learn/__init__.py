"""
Learning environments on the simulator's core (issue 29), ROS-free.

- :mod:`.observation` (numpy only): the observation, shared with ``policy_node``;
- :mod:`.maps`: generated rooms and corridors, the atlas of several maps, free places;
- :mod:`.config`: the environments' config from the nodes' parameter files, the reward and task;
- :mod:`.batch`: the one engine (N robots, one core step), gymnasium-free;
- :mod:`.nav` (``DiffDriveNav-v0``), :mod:`.vector` (its ``VectorEnv``) and :mod:`.fleet`
  (``DiffDriveFleet``, PettingZoo), which need the optional ``gymnasium`` and ``pettingzoo``
  (:mod:`.optional`: without them, one line saying ``pip install gymnasium pettingzoo``).

Importing this package registers ``DiffDriveNav-v0`` with Gymnasium when it is installed (entry
points as strings, so nothing heavy is imported): ``gymnasium.make('DiffDriveNav-v0',
config='config/base.yaml')`` and ``gymnasium.make_vec('DiffDriveNav-v0', num_envs=1000,
vectorization_mode='vector_entry_point')``. Without Gymnasium, nothing is registered and the
numpy parts still import.
"""

from importlib.util import find_spec

#: The Gymnasium id of the one-robot environment.
ENV_ID = 'DiffDriveNav-v0'


def register() -> bool:
    """
    Register :data:`ENV_ID` with Gymnasium if it is installed (again is harmless).

    :returns: whether Gymnasium was there to register with.
    """
    try:
        if find_spec('gymnasium') is None:
            return False
        import gymnasium
    except (ImportError, ValueError):  # ValueError: sys.modules['gymnasium'] is None
        return False
    if ENV_ID not in gymnasium.registry:
        gymnasium.register(id=ENV_ID, entry_point='diffdrive_ros.learn.nav:DiffDriveNav',
                           vector_entry_point='diffdrive_ros.learn.vector:DiffDriveNavVector')
    return True


register()
