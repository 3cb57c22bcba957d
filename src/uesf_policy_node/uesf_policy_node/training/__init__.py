"""Training SeekFollow-VLA on the simulator's episodes.

* ``dataset``       - ``ExpertDataset``, ``ChunkBatchSampler``: gen_data's episodes on disk;
* ``perception``    - the tiny towers pretrained on single frames against the simulator's labels;
* ``feature_cache`` - every frame's tokens from the frozen towers, once per dataset;
* ``train``         - ``Trainer`` and ``ros2 run uesf_policy_node train``;
* ``analysis``      - where a checkpoint has learnt: L_wp by stage and visibility, command agreement;
* ``memory_plan``   - memory per rank of a configuration, without weights.

Depends on ``model`` and ``controller``.  No rclpy.
"""

__all__ = ["analysis", "dataset", "feature_cache", "memory_plan", "perception", "train"]
