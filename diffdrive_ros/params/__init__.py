"""
Parameters: declared once, shared by the nodes, ``replay``, ``demo`` and the docs. ROS-free.

This layer owns the parameter tables and turns their values into the plain objects the core
takes (the core never sees a table):

* :mod:`.spec`: :class:`~.spec.ParamSpec` (name, default, range, meaning),
  :class:`~.spec.ParameterError` and :func:`~.spec.resolve` (defaults plus overrides, each
  value validated once);
* :mod:`.files`: ROS 2 parameter YAML files and ``-p name:=value`` overrides, read as a node
  reads them (:func:`~.files.load_parameters`);
* :mod:`.tables`: the Markdown tables of ``docs/parameters.md``, rendered from the specs;
* :mod:`.base`: the ``base_node`` table and :func:`~.base.base_config`, which builds
  :class:`diffdrive_ros.core.base.BaseConfig`;
* :mod:`.trajectory`: the ``trajectory_node`` table and its factories of trajectories and
  tracking gains.
"""
