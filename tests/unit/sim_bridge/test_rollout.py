"""The one episode step loop (task/rollout.py): bench, gen_data and the bridge core run the
same episode step for step, and the loop holds its order (observe, act, step, score)."""
from __future__ import annotations

import numpy as np
import pytest

from uesf_sim_bridge.cli import bench, gen_data
from uesf_sim_bridge.expert.expert import Expert
from uesf_sim_bridge.ros.bridge_core import SimEpisode
from uesf_sim_bridge.task.episodes import generate_episode
from uesf_sim_bridge.task.metrics import EpisodeLimitsConfig
from uesf_sim_bridge.task.rollout import Action, Episode, StepHook, run

pytestmark = pytest.mark.sim

# test-multi-0001: the expert finds the target at step 23 (three distractors around), so a
# 40-step seek budget and 20 following steps cover both stages in ~43 steps.
SPEC_ID = ("test", "multi", 1)
SEEK_BUDGET, FOLLOW_STEPS = 40, 20
SIZE = 32   # px: small frames, the physics does not depend on them


class Trace(StepHook):
    """Per step: the state the command answered, the command, the state it led to and the
    evaluator's running metrics there; the episode's result at its end."""

    def __init__(self):
        self.steps: list[dict] = []
        self.frames: list[np.ndarray] = []
        self.result: dict | None = None

    def before_step(self, episode, step):
        assert episode.world.step_count == step.index == len(self.steps)
        if step.frame is not None:
            self.frames.append(step.frame.copy())
        self._before = {"k": step.index, "pose": tuple(episode.world.robot_pose()),
                        "people": np.asarray(episode.world.people_poses()).tolist(),
                        "command": (step.action.v, step.action.omega)}

    def after_step(self, episode, step):
        assert episode.world.step_count == step.index + 1
        self.steps.append({**self._before, "pose_after": tuple(episode.world.robot_pose()),
                           "metrics": episode.evaluator.evaluator.result(), "done": episode.done})
        if episode.done:
            self.result = episode.result()


def _via_bench(spec) -> Trace:
    trace = Trace()
    opts = bench.BenchConfig(image_size=(SIZE, SIZE),
                             limits=EpisodeLimitsConfig(seek_budget=SEEK_BUDGET, follow_steps=FOLLOW_STEPS))
    result = bench.run_episode(spec, bench.ExpertPolicy(), opts, hooks=(trace,))
    assert {k: result[k] for k in trace.result} == trace.result
    return trace


def _via_gen_data(spec, out) -> Trace:
    trace = Trace()
    opts = gen_data.GenDataConfig(out=str(out), image_size=SIZE, seek_budget=SEEK_BUDGET, follow_steps=FOLLOW_STEPS,
                                  teacher="expert", labels=False)
    record = gen_data.rollout(spec, opts, hooks=(trace,))
    # what the dataset stores is what the loop did
    np.testing.assert_array_equal(record.poses[1:], [s["pose_after"] for s in trace.steps])
    np.testing.assert_array_equal(record.actions, np.asarray([s["command"] for s in trace.steps], np.float32))
    np.testing.assert_array_equal(record.frames, np.stack(trace.frames))
    assert (record.meta["outcome"], record.meta["found_step"]) == (trace.result["outcome"],
                                                                   trace.result["found_step"])
    return trace


def _via_bridge_core(spec) -> Trace:
    """As bridge_node drives it: publish frame k and the scan, the command that answers it, step."""
    trace = Trace()
    ep = SimEpisode(spec, (SIZE, SIZE), seek_budget=SEEK_BUDGET, follow_steps=FOLLOW_STEPS, hooks=(trace,))
    expert = Expert(ep.world, spec, follow_steps=FOLLOW_STEPS)   # stands in for the policy node
    try:
        while not ep.done:
            ep.frame()
            ep.scan()
            ep.step(*expert.act())
        assert ep.end_event()["metrics"] == trace.result
    finally:
        ep.close()
    return trace


@pytest.mark.slow
def test_bench_gen_data_and_bridge_run_the_same_steps(tmp_path):
    spec = generate_episode(*SPEC_ID)
    paths = {"bench": _via_bench(spec), "gen_data": _via_gen_data(spec, tmp_path),
             "bridge": _via_bridge_core(spec)}
    ref = paths["bench"]
    assert ref.result["found"] and ref.result["follow_steps_done"] > 0, ref.result   # both stages ran
    assert not ref.frames                      # bench's expert needs no camera: rendering is not physics
    for name, trace in paths.items():
        assert len(trace.steps) == len(ref.steps), name
        for mine, theirs in zip(trace.steps, ref.steps):
            assert mine == theirs, f"{name} differs from bench at step {theirs['k']}"
        assert trace.result == ref.result, name
    np.testing.assert_array_equal(np.stack(paths["gen_data"].frames), np.stack(paths["bridge"].frames))


def test_episode_keeps_the_step_order():
    spec = generate_episode("test", "single", 0)
    ep = Episode(spec, image_size=(SIZE, SIZE), limits=EpisodeLimitsConfig(seek_budget=3, follow_steps=1))
    try:
        with pytest.raises(RuntimeError, match="observe"):
            ep.step(Action(0.0, 0.0))                          # a command answers a frame
        frame = ep.observe()
        assert frame.shape == (SIZE, SIZE, 3) and ep.observe() is frame   # one frame per state
        assert not ep.step(Action(0.5, 0.0))
        assert ep.steps == 1 and ep.world.step_count == 1
        result = run(ep, lambda f: Action(0.0, 0.0))
        assert ep.done and result["outcome"] == "not_found" and result["steps"] == 3
        with pytest.raises(RuntimeError, match="already ended"):
            ep.observe()
        with pytest.raises(RuntimeError, match="already ended"):
            ep.step(Action(0.0, 0.0))
    finally:
        ep.close()
    blind = Episode(spec, image_size=(SIZE, SIZE), render=False)
    assert blind.observe() is None and not blind.step(Action(0.0, 0.0))
