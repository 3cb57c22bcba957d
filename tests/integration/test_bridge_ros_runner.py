"""`bench --ros` agrees with the in-process runner: the real bridge (lockstep) and
the real policy node over DDS give the same per-episode metrics as
bench.run_in_process on the same episodes and the shipped checkpoint.

The episodes are shortened (seek budget, follow steps) so the run takes
seconds; equality of the driven path length to 1e-4 m shows that every frame
and every command matched step by step.
"""
from __future__ import annotations

import pytest

pytestmark = [pytest.mark.ros, pytest.mark.sim]

SEEK_BUDGET, FOLLOW_STEPS = 25, 10
# Fields that are measured, not simulated: they cannot agree.
NOT_COMPARED = {"wall_s"}


def test_ros_run_matches_in_process(ros2_cmd, tmp_path):
    from uesf_sim_bridge.cli import bench
    from uesf_sim_bridge.ros import ros_runner
    from uesf_sim_bridge.task.episodes import episode_list
    from uesf_sim_bridge.task.metrics import EpisodeLimitsConfig

    specs = episode_list("test", "single", 1) + episode_list("test", "multi", 1)
    policy = bench.make_policy("default")
    opts = bench.BenchConfig(image_size=(policy.image_size, policy.image_size),
                             limits=EpisodeLimitsConfig(seek_budget=SEEK_BUDGET, follow_steps=FOLLOW_STEPS))
    local = bench.run_in_process(specs, policy, opts, progress=False)

    events = []
    cfg = ros_runner.RosRunConfig(checkpoint=None, image_size=opts.image_size,
                                  seek_budget=SEEK_BUDGET, follow_steps=FOLLOW_STEPS,
                                  log_dir=str(tmp_path / "ros_run"))
    remote = ros_runner.run_episodes_ros(specs, cfg, progress=events.append)

    assert [e["episode_id"] for e in events] == [s.episode_id for s in specs]
    assert [r["episode_id"] for r in remote] == [s.episode_id for s in specs]
    for a, b in zip(local, remote):
        assert set(a) == set(b), (set(a) ^ set(b))
        for key in set(a) - NOT_COMPARED:
            assert a[key] == b[key], (a["episode_id"], key, a[key], b[key])
        assert a["path_length"] > 0.0        # the policy drove: the comparison has teeth
    # The run really went through the nodes.
    bridge_log = (tmp_path / "ros_run" / "bridge.log").read_text()
    assert "mode lockstep" in bridge_log and "re-publishing" not in bridge_log


def test_ros_run_reports_a_failing_node(ros2_cmd, tmp_path):
    from uesf_sim_bridge.ros import ros_runner
    from uesf_sim_bridge.task.episodes import episode_list

    cfg = ros_runner.RosRunConfig(checkpoint=str(tmp_path / "no_such_checkpoint"),
                                  seek_budget=5, follow_steps=5, timeout_s=120)
    with pytest.raises(ros_runner.RosRunError, match="policy node exited"):
        ros_runner.run_episodes_ros(episode_list("test", "single", 1), cfg)
