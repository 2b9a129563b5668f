"""
Bag replay: a bag's velocity commands run offline through the core, outputs written to a bag.

One robot (``replay BAG -o OUT``, what ``base_node`` would do) and a fleet (``--topic`` globs or
a ``fleet_node`` parameter file, what ``fleet_node`` would do) take the same path; one robot is
the fleet case with N = 1:

* :mod:`.commands`: the command topics of a bag, decoded, with the one stamp policy
  (:func:`diffdrive_ros.core.stamps.command_times`) and the notes on what was dropped;
* :mod:`.timeline`: the robots, the one tick timeline they share, and their simulation;
* :mod:`.write`: the output topics and the one slab writer;
* :mod:`.run`: :func:`~.run.replay` and :func:`~.run.fleet_replay`, the library entry points.

The ``replay`` command line (one bag, a fleet, or many bags in a batch) is
:mod:`diffdrive_ros.tools.replay`: a tool on top of this library, as the layer rule has it.
"""
