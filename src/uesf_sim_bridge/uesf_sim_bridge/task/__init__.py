"""The task: deterministic episodes and how they are scored.

* ``episodes``     - ``EpisodeSpec``, ``generate_episode``, ``episode_list``,
  ``build_world``, ``validate_episode``, ``publish_manifest``;
* ``instructions`` - ``make_instruction``, ``PhrasingSet``, ``load_phrasings``;
* ``modes``        - ``MODES`` and ``follow_variant`` (the follow-only twin);
* ``metrics``      - ``EpisodeEvaluator``, ``EpisodeLimitsConfig``, ``aggregate``, the
  constants of the spec (``SEEK_BUDGET``, ``FOLLOW_STEPS``, ...);
* ``rollout``      - the episode step loop bench, gen_data and the bridge drive:
  ``Episode``, ``Action``, ``Step``, ``StepHook``, ``run``.

Depends on ``world`` only.  No rclpy.
"""

__all__ = ["episodes", "instructions", "metrics", "modes", "rollout"]
