"""The simulated world: plain data built into one MuJoCo model.

* ``layout`` - ``generate_apartment(seed) -> Apartment`` (rooms, walls, doors,
  furniture), ``walls_grid(apt)``;
* ``furniture`` - ``FOOTPRINT`` and ``PART_BUILDERS`` (each furniture kind's size and
  primitives);
* ``grid``   - ``OccupancyGrid`` (A*, geodesic distance, line of sight);
* ``robot``  - the differential-drive base and its camera (constants, builder);
* ``people`` - a package: ``attributes`` (``PersonAttributes``, ``sample_attributes``),
  ``description`` (``describe``), ``avatar`` (``build_avatar``), ``walker`` (``Walker``);
* ``world``  - ``World(apartment, people, ...)``: step, render, poses;
  ``PersonSpec``;
* ``scan``   - ``LaserScanner`` (the simulated 2-D lidar, ``LaserScanConfig``).

No rclpy.
"""

__all__ = ["furniture", "grid", "layout", "people", "robot", "scan", "world"]
