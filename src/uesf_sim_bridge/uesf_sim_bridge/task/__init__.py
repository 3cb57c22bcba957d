"""The task: deterministic episodes and how they are scored.

* ``spec``         - ``EpisodeSpec``, ``PersonEntry``, episode ids, the JSON-lines files;
* ``sampling``     - ``generate_episode``, ``episode_list``, ``spec_from_id``: episodes from seeds;
* ``episodes``     - ``build_world``, ``check_episode``, ``validate_episode``, the published
  manifest (``publish_manifest``), and the names of ``spec`` and ``sampling`` re-exported:
  the episode API in one import;
* ``instructions`` - ``make_instruction``, ``PhrasingSet``, ``load_phrasings``;
* ``modes``        - ``MODES`` and ``follow_variant`` (the follow-only twin);
* ``metrics``      - ``EpisodeEvaluator``, ``EpisodeLimitsConfig``, ``aggregate``, the
  constants of the spec (``SEEK_BUDGET``, ``FOLLOW_STEPS``, ...);
* ``rollout``      - the episode step loop bench, gen_data and the bridge drive:
  ``Episode``, ``Action``, ``Step``, ``StepHook``, ``run``.

Depends on ``world`` only.  No rclpy.
"""

__all__ = ["episodes", "instructions", "metrics", "modes", "rollout", "sampling", "spec"]
