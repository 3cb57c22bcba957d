"""Privileged solvers of the task and what they label.

* ``expert``         - ``Expert`` (seek with the true target position, then
  follow), ``ExpertConfig``, ``future_waypoints``;
* ``follow_planner`` - ``FollowPlanner`` (keep the target in view at 1.5-3 m),
  ``view_grid``;
* ``teacher``        - ``Teacher`` and ``ServoTeacher``, the camera-imitable data
  teachers; ``TeacherConfig``, ``in_camera_view``;
* ``labels``         - ``FrameLabeler``: per-frame perception labels, with the
  teacher's view model deciding what is visible.

Depends on ``world`` and ``task``.  No rclpy.
"""

__all__ = ["expert", "follow_planner", "labels", "teacher"]
