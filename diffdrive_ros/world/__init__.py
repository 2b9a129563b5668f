"""
The world's I/O: map files and OccupancyGrid messages in, a core ``Grid`` out.

Beside :mod:`diffdrive_ros.params`: it reads files and message fields (YAML, images) and
hands the ROS-free core plain arrays. :mod:`.mapfile` reads and writes map_server's YAML + PGM
or PNG; :mod:`.occupancy` turns an ``OccupancyGrid``'s fields (from a ``map`` topic) into the
same grid, and back.
"""
