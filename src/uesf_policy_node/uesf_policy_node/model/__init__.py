"""The SeekFollow-VLA network (../shared/spec/model.md), plain torch + transformers.

* ``configuration_seekfollow`` - ``SeekFollowConfig`` and the spec's constants;
* ``modeling_seekfollow``      - ``SeekFollowVLA``: towers, projector, backbone, heads, losses;
* ``presets``                  - ``make_config`` for tiny, open and paper;
* ``tokenization``             - the instruction tokenizer (tokenizer.json);
* ``preprocessing``            - ``FramePreprocessor``: resize, scale, normalise per tower;
* ``checkpoint``               - ``load_checkpoint``, ``save_checkpoint``, the shipped default.

No rclpy.
"""

__all__ = ["checkpoint", "configuration_seekfollow", "modeling_seekfollow", "preprocessing", "presets",
           "tokenization"]
