"""The privileged expert: waypoint labels, and whole episodes in the real MuJoCo world."""
from __future__ import annotations

import math

import numpy as np
import pytest

from uesf_sim_bridge.expert.expert import Expert, ExpertConfig, future_waypoints
from uesf_sim_bridge.task import episodes as ep
from uesf_sim_bridge.task.metrics import EpisodeEvaluator


def test_future_waypoints_in_the_robot_frame():
    # Robot at (1, 1) facing +y, driving straight ahead 0.1 m per step.
    poses = np.array([[1.0, 1.0 + 0.1 * k, math.pi / 2] for k in range(15)])
    wps, mask = future_waypoints(poses, 0)
    assert wps.shape == (10, 3) and mask.all()
    np.testing.assert_allclose(wps[:, 0], 0.1 * np.arange(1, 11), atol=1e-9)   # x forward
    np.testing.assert_allclose(wps[:, 1:], 0.0, atol=1e-9)
    # A left turn shows up as +y and +theta; the trajectory's end masks the rest.
    turn = np.array([[0, 0, 0], [0.1, 0.02, 0.2], [0.2, 0.06, 0.4]])
    w2, m2 = future_waypoints(turn, 0)
    assert w2[1, 1] > 0 and w2[1, 2] == pytest.approx(0.4) and m2.tolist() == [True, True] + [False] * 8
    assert (w2[2:] == 0).all()
    with pytest.raises(ValueError):
        future_waypoints(turn, 3)


def test_expert_config_is_validated():
    with pytest.raises(ValueError, match="collision distance"):
        ExpertConfig(person_safe=0.4)
    with pytest.raises(ValueError, match="success band"):
        ExpertConfig(follow_distance=3.5)


def _run(spec):
    world = ep.build_world(spec, image_size=(32, 32))
    expert = Expert(world, spec)
    ev = EpisodeEvaluator(spec, world)
    stages = []
    done = False
    while not done:
        v, omega = expert.act()
        assert -0.3 <= v <= 1.2 and abs(omega) <= 2.0
        stages.append((expert.stage, ev.stage))
        world.step(v, omega)
        done = ev.update()
    return ev.result(), stages


@pytest.mark.parametrize("setting,index", [("single", 1), ("multi", 5)])
def test_expert_solves_a_test_episode(setting, index):
    spec = ep.generate_episode("test", setting, index)
    result, stages = _run(spec)
    assert result["success"], result
    assert result["found"] and result["follow_successes"] > result["follow_steps_planned"] // 2
    assert not result["follow_collision"]
    # The expert's stage label is the metric's z_t of the same state.
    assert stages[0] == (0, 0)
    assert [s for s, _ in stages] == [m for _, m in stages]
