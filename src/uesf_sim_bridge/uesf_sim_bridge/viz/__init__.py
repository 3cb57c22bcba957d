"""Pictures of the world.

* ``draw``  - ``draw_topdown`` (the map panel), ``draw_apartment``, ``with_title``;
* ``video`` - ``EpisodeVideo``: camera | top-down map, one frame per step.

No rclpy.
"""

__all__ = ["draw", "video"]
