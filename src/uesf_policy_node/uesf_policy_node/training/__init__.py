"""Training SeekFollow-VLA on the simulator's episodes.

* ``dataset``       - ``ExpertDataset``, ``ChunkBatchSampler``: gen_data's episodes on disk;
* ``perception``    - the tiny towers pretrained on single frames against the simulator's labels;
* ``feature_cache`` - every frame's tokens from the frozen towers, once per dataset;
* ``optim``         - ``OptimConfig``, the hyper-parameter presets, the schedule, AdamW's state on disk;
* ``distributed``   - the torchrun rank of this process;
* ``batches``       - samples -> model inputs, in this process or in DataLoader workers;
* ``trainer``       - ``Trainer`` (``TrainConfig``): the training loop, its checkpoints and metrics;
* ``train``         - ``ros2 run uesf_policy_node train`` (the command line);
* ``analysis``      - where a checkpoint has learnt: L_wp by stage and visibility, command agreement;
* ``memory_plan``   - memory per rank of a configuration, without weights.

Depends on ``model`` and ``controller``.  No rclpy.
"""

__all__ = ["analysis", "batches", "dataset", "distributed", "feature_cache", "memory_plan", "optim", "perception",
           "train", "trainer"]
