"""uesf_policy_node: SeekFollow-VLA, its real-time runtime, training, and the ROS 2 nodes.

Subpackages and modules, each depending only on those above it:

* ``model``             - the network (model.md): ``SeekFollowConfig``, ``SeekFollowVLA``,
  the presets, the instruction tokenizer, frame pre-processing, checkpoints;
* ``controller``        - waypoints -> (v, omega), the one conversion;
* ``conversions``       - message-field conversions as plain numpy;
* ``collision_monitor`` - the collision monitor's plain-Python core;
* ``runtime``           - ``PolicyRuntime``: window, frame cache, model and controller;
* ``training``          - datasets, perception pretraining, feature caches, the trainer,
  the loss analysis and the memory planner;
* ``ros``               - the ROS 2 edge: the policy node, the collision-monitor node and
  their shared entry point.

``default_checkpoint/`` is the shipped checkpoint.  Only ``ros`` imports rclpy.
"""

__all__ = ["collision_monitor", "controller", "conversions", "model", "ros", "runtime", "training"]
