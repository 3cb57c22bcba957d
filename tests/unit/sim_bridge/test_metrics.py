"""UESF metrics on hand-built trajectories (pure evaluator, no world)."""
from __future__ import annotations

import math

import pytest

from uesf_sim_bridge.task import metrics as M
from uesf_sim_bridge.task.metrics import (
    EpisodeLimitsConfig,
    StepObservation,
    TrajectoryEvaluator,
    aggregate,
    facing,
    format_row,
    found,
    wilson_interval,
)


def euclid(a, b):
    return math.dist(a, b)


def obs(robot, target, los=True, others=(), contact=False):
    """Robot (x, y, yaw), target torso (x, y); distances to target + others."""
    people = [target, *others]
    d = tuple(math.hypot(p[0] - robot[0], p[1] - robot[1]) for p in people)
    return StepObservation(robot_pose=tuple(robot), target_torso=tuple(target), line_of_sight=los,
                           person_distances=d, contact=contact)


def new_eval(**limits):
    return TrajectoryEvaluator(start_pose=(0.0, 0.0, 0.0), geodesic=euclid,
                               limits=EpisodeLimitsConfig(**limits), episode_id="t")


def drive_to_found(ev, target=(5.0, 0.0)):
    """Robot drives along +x from 0 towards a static target until found."""
    x = 0.0
    while ev.stage == 0 and not ev.done:
        x += 0.5
        ev.update(obs((x, 0.0, 0.0), target))
    return x


def test_wrap_angle_is_half_open_at_minus_pi():
    """[-pi, pi): a half turn is -pi either way; the metrics and the bridge's odometry rely on it."""
    assert M.wrap_angle(math.pi) == -math.pi
    assert M.wrap_angle(-math.pi) == -math.pi
    assert M.wrap_angle(0.0) == 0.0
    assert M.wrap_angle(1.5 * math.pi) == pytest.approx(-0.5 * math.pi, abs=1e-15)
    assert M.wrap_angle(-7.0) == pytest.approx(-7.0 + 2.0 * math.pi, abs=1e-15)
    for a in (-1e3, -4.0, -3.2, 3.2, 4.0, 1e3):
        assert -math.pi <= M.wrap_angle(a) < math.pi
    assert math.isnan(M.wrap_angle(float("nan")))


def test_facing_and_found_geometry():
    # 25 deg off the heading: facing; 35 deg: not.
    r = (0.0, 0.0, 0.0)
    p25 = (math.cos(math.radians(25)), math.sin(math.radians(25)))
    p35 = (math.cos(math.radians(35)), math.sin(math.radians(35)))
    assert facing(r, p25, True) and not facing(r, p35, True)
    assert not facing(r, p25, False), "a blocked ray is never facing"
    assert found(r, (1.69, 0.0), True) and not found(r, (1.71, 0.0), True)
    # heading wrap-around: yaw pi, target at -x
    assert facing((0.0, 0.0, math.pi), (-2.0, 0.01), True)


def test_never_found_fails_at_seek_budget():
    ev = new_eval(seek_budget=20)
    for i in range(20):
        done = ev.update(obs((0.0, 0.0, 0.0), (10.0, 0.0)))
    assert done and ev.outcome == M.OUTCOME_NOT_FOUND
    r = ev.result()
    assert not r["found"] and not r["success"] and r["spl"] == 0.0
    with pytest.raises(RuntimeError):
        ev.update(obs((0.0, 0.0, 0.0), (10.0, 0.0)))


def test_target_behind_robot_or_blocked_is_not_found():
    ev = new_eval(seek_budget=5)
    ev.update(obs((0.0, 0.0, math.pi), (1.0, 0.0)))     # right next to it, facing away
    ev.update(obs((0.0, 0.0, 0.0), (1.0, 0.0), los=False))  # in front but behind a wall
    assert ev.stage == 0


def test_distractor_never_triggers_found():
    # A distractor right in front of the robot: only person_distances knows it.
    ev = new_eval(seek_budget=3)
    for _ in range(3):
        ev.update(obs((0.0, 0.0, 0.0), (8.0, 8.0), others=[(1.2, 0.0)]))
    assert ev.outcome == M.OUTCOME_NOT_FOUND


def test_full_success_and_spl():
    ev = new_eval(follow_steps=10)
    x = drive_to_found(ev)
    assert ev.stage == 1 and ev.found_step == 7 and x == pytest.approx(3.5)
    # Target walks along +x at 0.5 m/step, robot keeps 2 m behind.
    for i in range(10):
        t = 5.0 + 0.5 * (i + 1)
        ev.update(obs((t - 2.0, 0.0, 0.0), (t, 0.0)))
    r = ev.result()
    assert r["success"] and ev.outcome == M.OUTCOME_SUCCESS
    assert r["follow_successes"] == 10
    # l = |(0,0)-(5,0)| - 1.7 = 3.3; p = 3.5 driven until found.
    assert r["geodesic_to_found"] == pytest.approx(3.3)
    assert r["spl"] == pytest.approx(3.3 / 3.5)


def test_lost_after_more_than_30_failed_following_steps():
    ev = new_eval(follow_steps=200)
    drive_to_found(ev)
    for i in range(30):                 # 30 failures in a row: not yet lost
        ev.update(obs((3.5, 0.0, 0.0), (9.0, 0.0)))   # 5.5 m away
    assert not ev.done
    ev.update(obs((3.5, 0.0, 0.0), (9.0, 0.0)))       # the 31st
    assert ev.done and ev.outcome == M.OUTCOME_LOST
    r = ev.result()
    assert r["follow_steps_done"] == 31 and r["follow_successes"] == 0


def test_failures_interrupted_by_a_success_reset_the_lost_count():
    ev = new_eval(follow_steps=70)
    drive_to_found(ev)
    for _ in range(30):
        ev.update(obs((3.5, 0.0, 0.0), (9.0, 0.0)))
    ev.update(obs((3.5, 0.0, 0.0), (5.5, 0.0)))        # success at 2 m
    for _ in range(30):
        ev.update(obs((3.5, 0.0, 0.0), (9.0, 0.0)))
    assert not ev.done


def test_seek_collision_counted_but_episode_goes_on():
    ev = new_eval(follow_steps=5)
    ev.update(obs((0.0, 0.0, 0.0), (5.0, 0.0), others=[(0.3, 0.0)]))   # distractor at 0.3 m
    ev.update(obs((0.0, 0.0, 0.0), (5.0, 0.0), contact=True))          # MuJoCo contact
    ev.update(obs((0.0, 0.0, 0.0), (5.0, 0.0)))
    ev.update(obs((0.0, 0.0, 0.0), (5.0, 0.0), contact=True))
    assert not ev.done and ev.stage == 0
    drive_to_found(ev)
    for i in range(5):
        ev.update(obs((3.5, 0.0, 0.0), (5.5, 0.0)))
    r = ev.result()
    assert r["success"] and not r["follow_collision"]
    assert r["seek_collision_steps"] == 3 and r["seek_collision_events"] == 2


def test_follow_collision_ends_and_fails():
    ev = new_eval(follow_steps=50)
    drive_to_found(ev)
    ev.update(obs((3.5, 0.0, 0.0), (5.5, 0.0)))
    done = ev.update(obs((3.5, 0.0, 0.0), (5.5, 0.0), others=[(3.9, 0.0)]))  # 0.4 m
    assert done and ev.outcome == M.OUTCOME_COLLISION
    r = ev.result()
    assert r["follow_collision"] and not r["success"]
    ev2 = new_eval(follow_steps=50)
    drive_to_found(ev2)
    assert ev2.update(obs((3.5, 0.0, 0.0), (5.5, 0.0), contact=True))
    assert ev2.outcome == M.OUTCOME_COLLISION


def test_last_following_step_must_succeed():
    ev = new_eval(follow_steps=5)
    drive_to_found(ev)
    for _ in range(4):
        ev.update(obs((3.5, 0.0, 0.0), (5.5, 0.0)))
    ev.update(obs((3.5, 0.0, 0.0), (7.0, 0.0)))        # 3.5 m at the last step
    assert ev.done and ev.outcome == M.OUTCOME_FINAL_FAIL and not ev.result()["success"]


def test_aggregate_counts_early_end_in_fr_and_spl_over_all_episodes():
    F = 10
    # Episode A: full success, 10/10.
    a = new_eval(follow_steps=F)
    drive_to_found(a)
    for _ in range(F):
        a.update(obs((3.5, 0.0, 0.0), (5.5, 0.0)))
    # Episode B: 4 successes, then a follow collision (ends early, 6 steps missing).
    b = new_eval(follow_steps=F)
    drive_to_found(b)
    for _ in range(4):
        b.update(obs((3.5, 0.0, 0.0), (5.5, 0.0)))
    b.update(obs((3.5, 0.0, 0.0), (5.5, 0.0), contact=True))
    # Episode C: never found (does not enter FR's denominator).
    c = new_eval(seek_budget=3, follow_steps=F)
    for _ in range(3):
        c.update(obs((0.0, 0.0, 0.0), (9.0, 9.0)))
    # Episode D: seek collision only, then success.
    d = new_eval(follow_steps=F)
    d.update(obs((0.0, 0.0, 0.0), (5.0, 0.0), others=[(0.2, 0.0)]))
    drive_to_found(d)
    for _ in range(F):
        d.update(obs((3.5, 0.0, 0.0), (5.5, 0.0)))
    agg = aggregate([e.result() for e in (a, b, c, d)])
    assert agg["episodes"] == 4
    assert agg["tsr"] == pytest.approx(2 / 4)
    assert agg["cr"] == pytest.approx(1 / 4)
    assert agg["seek_collisions"] == pytest.approx(1 / 4)
    assert agg["fr"] == pytest.approx((10 + 4 + 10) / (3 * F))
    assert agg["spl"] == pytest.approx((3 * (3.3 / 3.5) + 0.0) / 4)
    lo, hi = agg["tsr_ci95"]
    assert lo < 0.5 < hi
    row = format_row("single", "expert", agg)
    assert row.startswith("| single | expert | 0.50 | 0.25 |")


def test_wilson_interval_properties():
    lo, hi = wilson_interval(95, 100)
    assert 0.88 < lo < 0.95 < hi < 0.99
    assert wilson_interval(0, 10)[0] == pytest.approx(0.0) and wilson_interval(10, 10)[1] == pytest.approx(1.0)
    with pytest.raises(ValueError):
        aggregate([])


def test_bad_observation_is_rejected():
    with pytest.raises(ValueError, match="robot_pose"):
        StepObservation(robot_pose=(0.0, 0.0), target_torso=(1.0, 1.0), line_of_sight=True,
                        person_distances=(1.0,))
    with pytest.raises(ValueError, match="finite"):
        StepObservation(robot_pose=(0.0, math.nan, 0.0), target_torso=(1.0, 1.0),
                        line_of_sight=True, person_distances=(1.0,))


def test_following_failure_cause_is_none_exactly_when_the_step_succeeds():
    import random
    rng = random.Random(3)
    seen = set()
    for _ in range(4000):
        pose = (rng.uniform(-3, 3), rng.uniform(-3, 3), rng.uniform(-math.pi, math.pi))
        torso = (rng.uniform(-5, 5), rng.uniform(-5, 5))
        los = rng.random() < 0.8
        cause = M.following_failure_cause(pose, torso, los)
        d = math.hypot(torso[0] - pose[0], torso[1] - pose[1])   # the spec's rule, written out
        assert (cause is None) == (1.0 <= d <= 3.0 and M.facing(pose, torso, los))
        assert (cause is None) == M.following_success(pose, torso, los)
        assert cause is None or cause in M.FAILURE_CAUSES
        seen.add(cause)
    assert seen == {None, *M.FAILURE_CAUSES}
    assert M.following_failure_cause((0, 0, 0), (2.0, 0.0), False) == "occluded"
    assert M.following_failure_cause((0, 0, 0), (0.0, 2.0), True) == "off_cone"
    assert M.following_failure_cause((0, 0, 0), (0.5, 0.0), True) == "too_near"
    assert M.following_failure_cause((0, 0, 0), (3.5, 0.0), True) == "too_far"
