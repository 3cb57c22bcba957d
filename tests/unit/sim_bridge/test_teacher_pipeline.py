"""The learnable pipeline on real MuJoCo data: the data teacher, follow-only mode, the simulator's
labels, perception pretraining, frozen-tower feature caches and training from them."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from uesf_sim_bridge.task import episodes as ep
from uesf_sim_bridge.task import modes, sampling
from uesf_sim_bridge.task.metrics import EpisodeEvaluator, EpisodeLimitsConfig, observe

pytestmark = pytest.mark.sim


def _hidden_elsewhere(spec, rng):
    """The same episode with the target starting (and walking) somewhere else out of view."""
    scene = sampling.load_scene(spec.scene_seed)
    los = sampling.grid_line_of_sight(scene)
    start = spec.people[0].route[0]
    for _ in range(500):
        xy = scene.grid.random_free_point(rng)
        if math.dist(xy, start) < 3.0 or not ep.target_out_of_view(spec.robot_start, xy,
                                                                   los(spec.robot_start[:2], xy)):
            continue
        path = scene.grid.shortest_path(xy, start)
        if len(path) >= 2:
            d = spec.to_dict()
            d["people"][0]["route"] = [[float(x), float(y)] for x, y in path]
            return ep.EpisodeSpec.from_dict(d)
    pytest.skip("no other hidden start in this scene")


def _seek_commands(spec, steps):
    from uesf_sim_bridge.expert.teacher import Teacher
    world = ep.build_world(spec, image_size=(32, 32))
    teacher = Teacher(world, spec)
    out = []
    for _ in range(steps):
        cmd = teacher.act()
        if teacher.seen:
            break
        out.append(cmd)
        world.step(*cmd)
    return out


def test_teacher_seeks_without_the_hidden_targets_position():
    """Until the target has been in view, moving it elsewhere changes none of the teacher's commands
    (the privileged expert heads for it from the first step)."""
    spec = ep.generate_episode("train", "single", 3)
    a = _seek_commands(spec, 120)
    rng = np.random.default_rng(3)
    for _ in range(8):   # a place the teacher does not come across within the first 30 steps either
        other = _hidden_elsewhere(spec, rng)
        b = _seek_commands(other, 120)
        n = min(len(a), len(b))
        if n >= 30:
            break
    assert n >= 30, (len(a), len(b))
    np.testing.assert_allclose(np.array(a[:n]), np.array(b[:n]), atol=1e-9)
    from uesf_sim_bridge.expert.expert import Expert
    w1, w2 = ep.build_world(spec, (32, 32)), ep.build_world(other, (32, 32))
    assert not np.allclose(Expert(w1, spec).act(), Expert(w2, other).act())


def test_teacher_finds_and_follows_a_single_person():
    from uesf_sim_bridge.cli.bench import BenchConfig, TeacherPolicy, run_episode
    spec = ep.generate_episode("test", "single", 2)
    res = run_episode(spec, TeacherPolicy(), BenchConfig(image_size=(32, 32),
                                                         limits=EpisodeLimitsConfig(follow_steps=30)))
    assert res["found"] and res["outcome"] == "success", res


def test_servo_teacher_follows_without_the_planner(monkeypatch):
    """The visual-servo teacher follows a single person (follow-only) with its reactive law
    alone: the follow planner, which forecasts where people will walk, is never asked."""
    from uesf_sim_bridge.cli.bench import BenchConfig, TeacherPolicy, run_episode
    from uesf_sim_bridge.expert import follow_planner

    def refuse(*args, **kwargs):
        raise AssertionError("the servo teacher asked the follow planner")
    monkeypatch.setattr(follow_planner.FollowPlanner, "act", refuse)
    spec = modes.follow_variant(ep.generate_episode("test", "single", 0))
    res = run_episode(spec, TeacherPolicy("teacher-servo"), BenchConfig(image_size=(32, 32), limits=modes.limits_for(
        "follow", EpisodeLimitsConfig(follow_steps=60))))
    assert res["found_step"] == 0 and res["outcome"] == "success", res


def test_distance_servo_teacher_speed_follows_the_distance_alone():
    """teacher-servo-d: in view, v = gain * (d - distance) whatever the target's speed (what one
    frame shows); the feed-forward servo's v moves with that speed.  It still follows a person."""
    from uesf_sim_bridge.cli.bench import BenchConfig, TeacherPolicy, run_episode
    from uesf_sim_bridge.expert import teacher as tm
    from uesf_sim_bridge.expert.expert import ExpertConfig

    with pytest.raises(ValueError, match="speed_feedforward"):
        ExpertConfig(speed_feedforward=1.5)
    spec = modes.follow_variant(ep.generate_episode("test", "single", 0))
    world = ep.build_world(spec, image_size=(32, 32))
    pose = tuple(float(x) for x in world.robot_pose())
    ahead = np.array([pose[0] + 2.2 * math.cos(pose[2]), pose[1] + 2.2 * math.sin(pose[2]), 0.0])
    dist = tm.DistanceServoTeacher(world, spec, found_at=0)
    servo = tm.ServoTeacher(world, spec, found_at=0)
    v_d = [dist._follow(pose, ahead, True, s)[0] for s in (-0.5, 0.0, 0.3)]
    v_s = [servo._follow(pose, ahead, True, s)[0] for s in (-0.5, 0.0, 0.3)]
    assert v_d == pytest.approx([tm.DISTANCE_SERVO_GAIN * (2.2 - tm.DISTANCE_SERVO_DISTANCE_M)] * 3)
    assert v_s[2] - v_s[0] == pytest.approx(0.8)
    res = run_episode(spec, TeacherPolicy("teacher-servo-d"), BenchConfig(image_size=(32, 32), limits=modes.limits_for(
        "follow", EpisodeLimitsConfig(follow_steps=60))))
    assert res["found_step"] == 0 and res["outcome"] == "success", res


def test_servo_teacher_regains_an_occluded_target_from_where_the_camera_last_showed_it(monkeypatch):
    """regain "last-seen": with no line of sight and the last seen point still ahead, the command
    comes from the path to that point alone; the Expert's regain (which reads the target's current
    position) is asked only once the robot is within regain_arrive of it."""
    import math

    from uesf_sim_bridge.cli.bench import BenchConfig, TeacherPolicy, run_episode
    from uesf_sim_bridge.expert.teacher import ServoTeacher, TeacherConfig

    with pytest.raises(ValueError, match="regain"):
        TeacherConfig(regain="guess")
    calls, pursuits = [], []
    follow, pursuit = ServoTeacher._follow, ServoTeacher._pursuit

    def spy_follow(self, pose, target_pose, visible, speed):
        far = self.last_seen is not None and math.dist(pose[:2], self.last_seen) >= self.tcfg.regain_arrive
        calls.append((visible, far))
        return follow(self, pose, target_pose, visible, speed)

    def spy_pursuit(self, pose, path):
        pursuits.append(tuple(path[-1]) if len(path) else None)
        return pursuit(self, pose, path)
    monkeypatch.setattr(ServoTeacher, "_follow", spy_follow)
    monkeypatch.setattr(ServoTeacher, "_pursuit", spy_pursuit)
    spec = modes.follow_variant(ep.generate_episode("test", "single", 6))   # occluded by a wall at step ~19
    run_episode(spec, TeacherPolicy("teacher-servo"), BenchConfig(image_size=(32, 32), limits=modes.limits_for(
        "follow", EpisodeLimitsConfig(follow_steps=60))))
    assert pursuits, "the episode never lost the line of sight: pick one that does"
    assert not [c for c in calls if not c[0] and c[1]]


def test_camera_teacher_never_reads_the_target_out_of_view(monkeypatch):
    """regain "camera" (teacher-servo-c): out of the camera's view every command comes from the last
    sighting (the path to it carried on at its last seen velocity, then a turn on the spot); the
    follow law, which reads the target's pose, and the Expert's viewpoint search are asked only
    while the target is in view."""
    from uesf_sim_bridge.cli.bench import BenchConfig, TeacherPolicy, run_episode
    from uesf_sim_bridge.expert.teacher import CameraServoTeacher

    follows, regains = [], []
    follow, regain = CameraServoTeacher._follow, CameraServoTeacher._camera_regain

    def spy_follow(self, pose, target_pose, visible, speed):
        follows.append(self.visible)
        return follow(self, pose, target_pose, visible, speed)

    def spy_regain(self, pose):
        regains.append((self.visible, self._unseen_steps))
        return regain(self, pose)

    def no_viewpoint(self, pose, target_xy):
        raise AssertionError("the camera teacher searched for a place that sees the hidden target")
    monkeypatch.setattr(CameraServoTeacher, "_follow", spy_follow)
    monkeypatch.setattr(CameraServoTeacher, "_camera_regain", spy_regain)
    monkeypatch.setattr(CameraServoTeacher, "_viewpoint", no_viewpoint)
    spec = modes.follow_variant(ep.generate_episode("test", "single", 6))   # occluded by a wall at step ~19
    r = run_episode(spec, TeacherPolicy("teacher-servo-c"), BenchConfig(image_size=(32, 32), limits=modes.limits_for(
        "follow", EpisodeLimitsConfig(follow_steps=60))))
    assert regains, "the target never left the view: pick an episode where it does"
    assert all(follows) and not any(v for v, _ in regains) and all(n >= 1 for _, n in regains)
    assert r["outcome"] in ("success", "lost", "final_step_fail")


def _run_blind_to_routes(monkeypatch, teacher_cls, policy, names: tuple[str, ...]) -> dict:
    """A 30-step follow-only episode (test-single-0006) with the named methods of teacher_cls raising:
    the privileged forecasts that a camera teacher must never read."""
    from uesf_sim_bridge.cli.bench import BenchConfig, run_episode

    def privileged(self, *a, **k):
        raise AssertionError(f"{teacher_cls.__name__} read where people will walk")
    for name in names:
        monkeypatch.setattr(teacher_cls, name, privileged)
    spec = modes.follow_variant(ep.generate_episode("test", "single", 6))
    return run_episode(spec, policy, BenchConfig(image_size=(32, 32), limits=modes.limits_for(
        "follow", EpisodeLimitsConfig(follow_steps=30))))


def test_forecast_teacher_extrapolates_what_it_saw_and_never_reads_the_routes(monkeypatch):
    """teacher-servo-cv: its safety filter forecasts each person at the velocity of the last step,
    never from the world's routes or exact forecast (which no frame shows)."""
    from uesf_sim_bridge.cli.bench import TeacherPolicy
    from uesf_sim_bridge.expert.teacher import ForecastServoTeacher

    forecasts = []
    cv = ForecastServoTeacher._constant_velocity_forecast

    def spy(self, steps):
        people = np.asarray(self.world.people_poses(), dtype=float)[:, :2]
        out = cv(self, steps)
        forecasts.append((int(self.world.step_count), people, out))
        return out

    monkeypatch.setattr(ForecastServoTeacher, "_constant_velocity_forecast", spy)
    r = _run_blind_to_routes(monkeypatch, ForecastServoTeacher, TeacherPolicy("teacher-servo-cv"), ("_exact_people",))
    assert len(forecasts) >= 10 and r["outcome"] in ("success", "lost", "final_step_fail")
    for (k0, p0, _), (k1, p1, out) in zip(forecasts, forecasts[1:]):
        if k1 > k0:   # the velocity since the previous call, per step, carried on
            step = (p1 - p0) / (k1 - k0)
            np.testing.assert_allclose(out[0], p1 + step, atol=1e-9)
            np.testing.assert_allclose(out[-1], p1 + len(out) * step, atol=1e-9)
    assert any(np.abs(f[2][-1] - f[1]).max() > 0.05 for f in forecasts[1:])   # the target walks


def test_yield_teacher_slows_for_the_people_it_sees_and_keeps_its_steering(monkeypatch):
    """teacher-servo-r (safety "yield"): the fastest speed up to the nominal one that keeps every
    person in view reactive_radius away, each walking on as it walks; the nominal steering kept."""
    from uesf_sim_bridge.expert.teacher import ReactiveServoTeacher
    spec = modes.follow_variant(ep.generate_episode("test", "single", 6))
    world = ep.build_world(spec, image_size=(32, 32))
    teacher = ReactiveServoTeacher(world, spec)
    pose = tuple(float(x) for x in world.robot_pose())
    ahead = np.array([math.cos(pose[2]), math.sin(pose[2])])
    steps = int(round(teacher.tcfg.reactive_horizon / world.dt))

    def walking(start_m: float, speed: float):      # one person on the robot's heading, walking along it
        xy = np.asarray(pose[:2]) + ahead * start_m
        t = np.arange(1, steps + 1)[:, None] * world.dt
        return lambda n: (xy + ahead * speed * t)[:n, None, :]
    monkeypatch.setattr(teacher, "_seen_people", lambda pose: np.array([0]))
    monkeypatch.setattr(teacher, "_constant_velocity_forecast", walking(2.0, 1.0))
    assert teacher._yield_command(pose, 1.0, 0.3) == (1.0, 0.3)          # walking away: the servo's command
    monkeypatch.setattr(teacher, "_constant_velocity_forecast", walking(1.5, 0.0))
    v, omega = teacher._yield_command(pose, 1.0, 0.0)                    # standing 1.5 m ahead
    assert omega == 0.0 and 0.2 < v <= (1.5 - teacher.tcfg.reactive_radius) / teacher.tcfg.reactive_horizon
    monkeypatch.setattr(teacher, "_constant_velocity_forecast", walking(2.0, -1.0))
    assert teacher._yield_command(pose, 1.0, 0.3) == (pytest.approx(-0.3), 0.3)   # coming at it: back off
    monkeypatch.setattr(teacher, "_seen_people", lambda pose: np.array([], dtype=int))
    assert teacher._yield_command(pose, 1.0, 0.3) == (1.0, 0.3)          # nobody in view: nothing changes


def test_short_horizon_teacher_is_the_camera_servo_with_a_shorter_safety_look_ahead():
    """teacher-servo-h: teacher-servo-c's follow law, regain and filter, the filter's rollouts
    SHORT_HORIZON_S long; gen_data --teacher and bench --policy know it by one name."""
    import dataclasses

    from uesf_sim_bridge.cli.bench import make_policy
    from uesf_sim_bridge.cli.gen_data import TEACHERS
    from uesf_sim_bridge.expert.teacher import SHORT_HORIZON_S, CameraServoTeacher, ShortHorizonServoTeacher
    spec = modes.follow_variant(ep.generate_episode("test", "single", 6))
    world = ep.build_world(spec, image_size=(32, 32))
    h, c = ShortHorizonServoTeacher(world, spec, found_at=0), CameraServoTeacher(world, spec, found_at=0)
    assert h.cfg.horizon == SHORT_HORIZON_S < c.cfg.horizon
    assert dataclasses.replace(h.cfg, horizon=c.cfg.horizon) == c.cfg and h.tcfg == c.tcfg
    assert TEACHERS["teacher-servo-h"] is ShortHorizonServoTeacher
    assert make_policy("teacher-servo-h").driver_class is ShortHorizonServoTeacher


def test_braking_teacher_never_speeds_up_to_dodge():
    """teacher-servo-b: teacher-servo-h whose people-safety filter only chooses among commands no
    faster than the servo's own (or standing still when the servo backs off); the nominal stays first."""
    from uesf_sim_bridge.cli.bench import make_policy
    from uesf_sim_bridge.cli.gen_data import TEACHERS
    from uesf_sim_bridge.expert.teacher import BrakingServoTeacher, ShortHorizonServoTeacher
    spec = modes.follow_variant(ep.generate_episode("test", "single", 6))
    world = ep.build_world(spec, image_size=(32, 32))
    b, h = BrakingServoTeacher(world, spec, found_at=0), ShortHorizonServoTeacher(world, spec, found_at=0)
    assert b.cfg == h.cfg and b.tcfg == h.tcfg
    for v0, omega0 in ((-0.3, 0.4), (0.0, -0.2), (0.5, 0.1)):
        cb, ch = b._candidates(v0, omega0), h._candidates(v0, omega0)
        assert tuple(cb[0]) == (v0, omega0, v0)
        assert cb[:, 0].max() <= max(v0, 0.0) + 1e-9 < ch[:, 0].max()
        assert set(map(tuple, cb)) <= set(map(tuple, ch))            # a subset: only the faster ones go
        assert np.isclose(cb[:, 1], omega0).any() and np.isclose(cb[:, 0], min(v0, 0.0)).any()
    assert TEACHERS["teacher-servo-b"] is BrakingServoTeacher
    assert make_policy("teacher-servo-b").driver_class is BrakingServoTeacher


def test_yield_teacher_never_reads_where_people_will_walk(monkeypatch):
    from uesf_sim_bridge.cli.bench import TeacherPolicy
    from uesf_sim_bridge.expert.teacher import ReactiveServoTeacher
    r = _run_blind_to_routes(monkeypatch, ReactiveServoTeacher, TeacherPolicy("teacher-servo-r"),
                             ("_exact_people", "_predict_people"))
    assert r["outcome"] in ("success", "lost", "final_step_fail")


def test_on_policy_round_labels_the_drivers_states_with_the_teacher(tmp_path):
    """gen_data --driver: the checkpoint drives (beta 0) or the teacher does (beta 1); either way
    the teacher's command at each visited state is the label, as waypoints the controller inverts."""
    from uesf_policy_node.controller import waypoints_to_velocity
    from uesf_policy_node.model.checkpoint import DEFAULT_CHECKPOINT_DIR
    from uesf_policy_node.training.dataset import ExpertDataset
    from uesf_sim_bridge.cli.gen_data import main
    common = ["--split", "train", "--setting", "single", "--episodes", "1", "--mode", "follow",
              "--teacher", "teacher-servo", "--follow-steps", "15", "--no-progress", "--no-labels"]
    runs = {}
    for name, extra in (("teacher", []), ("beta1", ["--driver", str(DEFAULT_CHECKPOINT_DIR), "--beta", "1"]),
                        ("beta0", ["--driver", str(DEFAULT_CHECKPOINT_DIR), "--beta", "0", "--round", "3"])):
        assert main(common + ["--out", str(tmp_path / name)] + extra) == 0
        runs[name] = ExpertDataset([tmp_path / name]).episodes[0]
    assert runs["teacher"].episode_id == "train-single-0000-follow"
    assert runs["beta1"].episode_id == "train-single-0000-follow-d1"
    assert runs["beta0"].episode_id == "train-single-0000-follow-d3"
    np.testing.assert_allclose(runs["beta1"].poses, runs["teacher"].poses, atol=1e-9)   # the teacher drove
    n = min(len(runs["beta0"]), len(runs["teacher"]))
    assert not np.allclose(runs["beta0"].poses[:n + 1], runs["teacher"].poses[:n + 1], atol=1e-3)
    for e in (runs["beta1"], runs["beta0"]):
        assert e.entry["driver"] == str(DEFAULT_CHECKPOINT_DIR) and e.waypoint_mask.all()
        for t in range(len(e)):
            np.testing.assert_allclose(waypoints_to_velocity(e.waypoints[t]), e.actions[t], atol=1e-5)
    assert main(common + ["--out", str(tmp_path / "bad"), "--driver", str(tmp_path / "nowhere")]) == 2


def test_noise_injection_drives_off_the_teachers_path_and_labels_its_clean_command(tmp_path, capsys):
    """gen_data --noise (DART): the teacher's command plus held Gaussian noise drives, the clean
    command is the label; the noise comes from the episode seed (a rerun is identical) and a
    finished episode is skipped on resume."""
    from uesf_policy_node.controller import waypoints_to_velocity
    from uesf_policy_node.training.dataset import ExpertDataset
    from uesf_sim_bridge.cli.gen_data import main
    common = ["--split", "train", "--setting", "single", "--episodes", "1", "--mode", "follow",
              "--teacher", "teacher-servo", "--follow-steps", "20", "--no-progress", "--no-labels"]
    assert main(common + ["--out", str(tmp_path / "clean")]) == 0
    noisy = common + ["--noise", "0.3", "0.8", "--noise-hold", "3"]
    for name in ("a", "b"):
        assert main(noisy + ["--out", str(tmp_path / name)]) == 0
    clean, a, b = (ExpertDataset([tmp_path / n]).episodes[0] for n in ("clean", "a", "b"))
    assert a.episode_id == "train-single-0000-follow-dart" and a.entry["noise"] == [0.3, 0.8]
    assert a.entry["noise_hold"] == 3 and a.waypoint_mask.all()
    np.testing.assert_allclose(a.poses, b.poses, atol=1e-9)                 # the episode seed fixes the noise
    n = min(len(a), len(clean))
    assert not np.allclose(a.poses[:n + 1], clean.poses[:n + 1], atol=1e-3)  # the noise moved the robot
    for t in range(len(a)):   # the label is the teacher's own command at the visited state
        np.testing.assert_allclose(waypoints_to_velocity(a.waypoints[t]), a.actions[t], atol=1e-5)
    capsys.readouterr()
    assert main(noisy + ["--out", str(tmp_path / "a")]) == 0
    assert "0 generated, 1 skipped" in capsys.readouterr().out
    assert main(common + ["--out", str(tmp_path / "bad"), "--noise", "-0.1", "0.5"]) == 2
    both = ["--noise", "0.1", "0.5", "--driver", str(tmp_path / "a")]
    assert main(common + ["--out", str(tmp_path / "bad"), *both]) == 2


def test_follow_variant_starts_in_view_and_counts_from_step_zero():
    spec = ep.generate_episode("test", "multi", 1)
    fol = modes.follow_variant(spec)
    assert fol.episode_id == spec.episode_id and fol.people == spec.people
    assert fol.instruction != spec.instruction and "follow" in fol.instruction.lower()
    assert modes.follow_variant(spec).to_dict() == fol.to_dict()          # deterministic
    world = ep.build_world(fol, (32, 32))
    obs = observe(world)
    d = math.dist(world.robot_pose()[:2], obs.target_torso[:2])
    assert 1.4 <= d <= 3.1 and obs.line_of_sight
    ev = EpisodeEvaluator(fol, world, limits=modes.limits_for("follow", EpisodeLimitsConfig(follow_steps=5)))
    assert ev.stage == 1
    for _ in range(5):
        world.step(0.0, 0.0)
        if ev.update():
            break
    r = ev.result()
    assert r["found"] and r["found_step"] == 0 and r["follow_steps_done"] >= 1


def test_bench_follow_mode_json(tmp_path):
    from uesf_sim_bridge.cli.bench import main
    out = tmp_path / "f.json"
    assert main(["--split", "test", "--setting", "single", "--episodes", "1", "--policy", "expert",
                 "--mode", "follow", "--follow-steps", "20", "--json", str(out), "--no-progress"]) == 0
    got = json.loads(out.read_text())
    assert got["mode"] == "follow" and got["per_episode"][0]["found_step"] == 0
    assert got["per_episode"][0]["steps"] <= 20


def test_bench_trace_has_one_row_per_step_scored_like_the_evaluator(tmp_path):
    import csv

    from uesf_sim_bridge.cli.bench import main
    from uesf_sim_bridge.task.metrics import FAILURE_CAUSES
    out, trace = tmp_path / "f.json", tmp_path / "trace"
    assert main(["--split", "test", "--setting", "single", "--episodes", "1", "--policy", "teacher-servo",
                 "--mode", "follow", "--follow-steps", "25", "--json", str(out), "--trace", str(trace),
                 "--no-progress"]) == 0
    ep = json.loads(out.read_text())["per_episode"][0]
    with open(ep["trace"], newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == ep["steps"] and [int(r["step"]) for r in rows] == list(range(ep["steps"]))
    assert all(r["stage"] == "1" for r in rows)             # follow-only: found at step 0
    # row k is state k; the evaluator scored states 1..K, so rows 1.. and its count agree
    # up to the state after the last command, which has no row
    ok = [int(r["following_ok"]) for r in rows]
    assert abs(sum(ok[1:]) - ep["follow_successes"]) <= 1
    for r in rows:
        d, b = float(r["target_distance_m"]), abs(float(r["target_bearing_deg"]))
        assert int(r["following_ok"]) == int(1.0 <= d <= 3.0 and b <= 30.0 and r["line_of_sight"] == "1")
    # a policy that loses the target: each lost episode says why, the summary counts them
    lost_json = tmp_path / "lost.json"
    assert main(["--split", "test", "--setting", "single", "--episodes", "3", "--policy", "random",
                 "--mode", "follow", "--follow-steps", "80", "--json", str(lost_json), "--trace", str(trace),
                 "--no-progress"]) == 0
    got = json.loads(lost_json.read_text())
    lost = [e for e in got["per_episode"] if e["outcome"] == "lost"]
    assert lost and all(e["lost_cause"] in FAILURE_CAUSES for e in lost)
    assert sum(got["lost_causes"].values()) == len(lost)
    for e in lost:      # the trace's rows from the cause's onset on all fail (row k + 1 = scored state k + 1)
        with open(e["trace"], newline="") as fh:
            ok = [r["following_ok"] for r in csv.DictReader(fh)]
        assert "1" not in ok[-30:]
    with pytest.raises(SystemExit) as exit_:                                 # a file where the folder goes
        main(["--split", "test", "--setting", "single", "--episodes", "1", "--policy", "random",
              "--trace", str(out), "--no-progress"])
    assert exit_.value.code == 2


@pytest.fixture(scope="module")
def labelled(tmp_path_factory):
    """Two short teacher episodes with labels: one seek-follow, one follow-only."""
    from uesf_sim_bridge.cli.gen_data import main
    out = tmp_path_factory.mktemp("labelled") / "data"
    for mode in ("seek-follow", "follow"):
        assert main(["--split", "train", "--setting", "single", "--episodes", "1", "--out", str(out), "--mode", mode,
                     "--no-progress", "--seek-budget", "40", "--follow-steps", "12"]) == 0
    return out


def test_gen_data_stores_labels_that_match_the_scene(labelled):
    from uesf_policy_node.training.dataset import ExpertDataset
    data = ExpertDataset([labelled])
    assert sorted(e.episode_id for e in data.episodes) == ["train-single-0000", "train-single-0000-follow"]
    fol = next(e for e in data.episodes if e.episode_id.endswith("-follow"))
    assert fol.entry["mode"] == "follow" and fol.entry["teacher"] == "teacher" and fol.stages.all()
    classes = fol.entry["label_classes"]
    lab = fol.labels
    assert lab["patch_class"].shape == (len(fol), 8, 8)
    # the robot starts facing the target at 1.5-3 m: it is visible, with person patches of person 0
    assert lab["target_visible"][0] and abs(float(lab["target_bearing"][0])) < 0.2
    assert 1.3 <= float(lab["target_distance"][0]) <= 3.2
    person = lab["patch_class"][0] == classes.index("person")
    assert person.any() and (lab["patch_person"][0][person] == 0).all()
    assert (lab["patch_person"][0][~person] == -1).all()
    floor = classes.index("floor")
    # the camera looks level from 1.1 m: the bottom row sees floor, the top row never does
    assert (lab["patch_class"][:, -1] == floor).mean() > 0.3 and (lab["patch_class"][:, 0] == floor).mean() < 0.02
    depth = lab["patch_depth"].astype(float)
    assert (depth > 0).all() and depth[:, -1].mean() < depth[:, 3].mean()        # the floor is nearer


def test_speed_probe_fits_the_teachers_speed(tmp_path, capsys):
    """probes speed: the least-squares fits of the speed on the labels; the teacher's executed speed
    follows its previous one (a smooth command), and a missing directory is refused in one line."""
    from uesf_policy_node.training import probes
    from uesf_sim_bridge.cli.gen_data import main
    out = tmp_path / "data"
    assert main(["--split", "train", "--setting", "single", "--episodes", "1", "--out", str(out), "--mode", "follow",
                 "--teacher", "teacher-servo-d", "--no-progress", "--follow-steps", "40", "--image-size", "32"]) == 0
    r = probes.speed_sources([out])
    assert r["steps"] >= 10 and 1.0 <= r["distance_mean"] <= 3.2
    assert set(r["label_v"]) == set(r["executed_v"]) == {"distance", "target speed", "distance + target speed",
                                                       "previous command"}
    assert r["executed_v"]["previous command"] > 0.5
    assert r["label_v"]["distance + target speed"] >= max(r["label_v"]["distance"], r["label_v"]["target speed"]) - 1e-9
    assert probes.main(["speed", "--data", str(tmp_path / "nothing")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_person_head_reads_only_each_persons_patches():
    import torch

    from uesf_policy_node.training import perception
    torch.manual_seed(0)
    head = perception.PersonHeads(8, [3, 2])
    tokens = torch.randn(2, 6, 8)
    who = torch.tensor([[0, 0, 1, -1, -1, -1], [2, -1, -1, -1, -1, 2]])
    logits, present = head(tokens, who, 3)
    assert [tuple(lg.shape) for lg in logits] == [(2, 3, 3), (2, 3, 2)]
    assert present.tolist() == [[True, True, False], [False, False, True]]
    # another person's patches and the background do not move person 0's reading
    changed = tokens.clone()
    changed[0, 2:] += torch.randn(4, 8)     # (a constant shift would vanish in the LayerNorm)
    again, _ = head(changed, who, 3)
    assert torch.allclose(again[0][0, 0], logits[0][0, 0]) and not torch.allclose(again[0][0, 1], logits[0][0, 1])
    assert torch.isfinite(torch.stack([lg.sum() for lg in logits])).all()
    # the loss counts only the people present; nobody present -> zero, no NaN
    targets = torch.tensor([[[2, 1], [0, 0], [1, 1]], [[0, 0], [1, 1], [2, 0]]])
    loss = perception.person_loss(logits, present, targets)
    assert loss > 0 and torch.isfinite(loss)
    none = perception.person_loss(logits, torch.zeros_like(present), targets)
    assert float(none) == 0.0
    # a person patch is one whose class is person
    cls = torch.tensor([[5, 5, 1, 5, 5, 5]])
    assert perception.person_mask(torch.tensor([[0, 0, 1, 0, -1, 2]]), cls, 5).tolist() == [[0, 0, -1, 0, -1, 2]]


def test_perception_person_head_trains_saves_and_scores(labelled, tmp_path, capsys):
    import torch
    from safetensors.torch import load_file

    from uesf_policy_node.training import perception

    perc = tmp_path / "perc"
    args = ["--data", str(labelled), "--val", str(labelled), "--steps", "3", "--batch", "4", "--val-every", "3",
            "--threads", "1", "--no-progress"]
    assert perception.main([*args, "--out", str(perc), "--person-weight", "1"]) == 0
    report = json.loads((perc / "perception.json").read_text())
    assert report["config"]["person_weight"] == 1.0
    assert report["val_metrics"]["person_head_n"] > 0      # the target is in view
    keys = load_file(str(perc / perception.HEADS_FILE)).keys()
    assert any(k.startswith(perception.PERSON_PREFIX) for k in keys)
    capsys.readouterr()
    assert perception.main(["--eval-only", "--init", str(perc), "--val", str(labelled), "--threads", "1"]) == 0
    scored = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert scored["person_head_n"] == scored["person_votes"] > 0    # the same persons and frames
    for f in perception.ATTRIBUTE_FIELDS:
        assert scored[f"person_head_acc_{f}"] == pytest.approx(report["val_metrics"][f"person_head_acc_{f}"])
    # resumed, the person head and its optimizer state come back
    assert perception.main([*args[:5], "6", *args[6:], "--out", str(perc), "--person-weight", "1", "--resume"]) == 0
    assert json.loads((perc / "perception.json").read_text())["state"]["step"] == 6
    # a run without it has no person keys; --init from it with --person-weight starts a fresh person head
    plain = tmp_path / "plain"
    assert perception.main([*args, "--out", str(plain)]) == 0
    assert not any(k.startswith(perception.PERSON_PREFIX) for k in load_file(str(plain / perception.HEADS_FILE)))
    assert "person_head_n" not in json.loads((plain / "perception.json").read_text())["val_metrics"]
    grown = tmp_path / "grown"
    assert perception.main([*args, "--out", str(grown), "--init", str(plain), "--person-weight", "0.5"]) == 0
    assert json.loads((grown / "perception.json").read_text())["val_metrics"]["person_head_n"] > 0
    assert perception.main([*args, "--out", str(tmp_path / "bad"), "--person-weight", "-1"]) == 2
    assert "person_weight" in capsys.readouterr().err
    # --freeze-towers: a probe; the towers stay those of --init, the heads learn
    probe = tmp_path / "probe"
    assert perception.main([*args, "--out", str(probe), "--init", str(plain), "--person-weight", "1",
                            "--freeze-towers"]) == 0
    before, after = load_file(str(plain / "model.safetensors")), load_file(str(probe / "model.safetensors"))
    towers = [k for k in before if k.startswith("vision.")]
    assert towers and all(torch.equal(before[k], after[k]) for k in towers)
    init_heads = load_file(str(plain / perception.HEADS_FILE))
    assert not all(torch.equal(v, init_heads[k]) for k, v in load_file(str(probe / perception.HEADS_FILE)).items()
                   if not k.startswith(perception.PERSON_PREFIX))
    assert perception.main([*args, "--out", str(probe), "--person-weight", "1", "--resume"]) == 2
    assert "--freeze-towers" in capsys.readouterr().err


def test_perception_cache_and_frozen_training(labelled, tmp_path, capsys):
    from uesf_policy_node.training import feature_cache, perception, train
    from uesf_policy_node.training.batches import FeatureBatchMaker
    from uesf_policy_node.training.dataset import ExpertDataset

    perc = tmp_path / "perc"
    assert perception.main(["--data", str(labelled), "--val", str(labelled), "--out", str(perc), "--steps", "4",
                            "--batch", "4", "--val-every", "2", "--threads", "1", "--no-progress"]) == 0
    report = json.loads((perc / "perception.json").read_text())
    assert report["state"]["step"] == 4 and 0.0 <= report["val_metrics"]["class_acc"] <= 1.0
    assert report["val_metrics"]["person_depth_mae_m"] >= 0.0      # the target is in view: person patches
    assert (perc / "last" / "state.json").is_file() and (perc / "metrics.csv").stat().st_size > 0
    # --eval-only scores the saved towers and heads as the run's last validation did, writing nothing
    capsys.readouterr()
    before = sorted(p.name for p in perc.rglob("*"))
    assert perception.main(["--eval-only", "--init", str(perc), "--val", str(labelled), "--threads", "1"]) == 0
    scored = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    for key, value in report["val_metrics"].items():
        assert scored[key] == pytest.approx(value, rel=1e-4, abs=1e-6), key
    assert sorted(p.name for p in perc.rglob("*")) == before
    # ... and adds one vote per person and frame (the target is in view: there are votes)
    assert scored["person_votes"] > 0 and all(0.0 <= scored[f"person_acc_{f}"] <= 1.0
                                              for f in perception.ATTRIBUTE_FIELDS)
    assert perception.main(["--eval-only", "--init", str(labelled), "--val", str(labelled)]) == 2
    assert "has no perception_heads.safetensors" in capsys.readouterr().err
    # killed between the two renames of the state swap: --resume takes last.old and goes on
    again = tmp_path / "again"
    import shutil
    shutil.copytree(perc, again)
    (again / "last").rename(again / "last.old")
    assert perception.main(["--data", str(labelled), "--out", str(again), "--steps", "6", "--batch", "4",
                            "--threads", "1", "--no-progress", "--resume"]) == 0
    assert json.loads((again / "perception.json").read_text())["state"]["step"] == 6
    assert feature_cache.main(["--checkpoint", str(perc), "--data", str(labelled), "--no-progress"]) == 0
    e = ExpertDataset([labelled]).episodes[0]
    path = feature_cache.features_path(labelled, e.episode_id)
    assert feature_cache.read_hash(path) == report["encoder_hash"]

    # training from the cache never runs the towers
    def boom(*a, **k):
        raise AssertionError("the towers ran during frozen-vision training")

    out = tmp_path / "ckpt"
    import uesf_policy_node.model.modeling_seekfollow as mod
    orig = mod.VisionTowers.forward
    mod.VisionTowers.forward = boom
    try:
        assert train.main(["--head", "dual-td", "--data", str(labelled), "--val", str(labelled), "--out", str(out),
                           "--init", str(perc),
                           "--freeze-vision", "--aux-heads", "--grid-pos-embed", "--data-repeat", "2",
                           "--token-noise", "0.5", "--token-dropout", "0.2", "--history-dropout", "0.5",
                           "--history-dropout-scope", "in-view", "--memory-bins", "8",
                           "--token-order", "text_then_visual", "--target-patch-weight", "0.5",
                           "--steps", "6", "--val-every", "3", "--val-batches", "1",
                           "--batch", "8", "--threads", "1", "--no-progress", "--log-every", "2"]) == 0
    finally:
        mod.VisionTowers.forward = orig
    meta = json.loads((out / "training.json").read_text())
    assert meta["freeze_vision"] and meta["encoder_hash"] == report["encoder_hash"] and meta["aux_heads"]
    assert meta["token_noise"] == 0.5 and meta["token_dropout"] == 0.2 and meta["history_dropout"] == 0.5
    assert meta["data"]["train_repeat"] == [2]
    assert meta["memory_bins"] == 8 and meta["history_dropout_scope"] == "in-view"
    assert meta["token_order"] == "text_then_visual" and meta["target_patch_weight"] == 0.5
    import csv
    with open(out / "metrics.csv", newline="") as fh:
        val_rows = [r for r in csv.DictReader(fh) if r["phase"] == "val"]
    assert val_rows and all(0.0 <= float(r[f]) <= 1.0 for r in val_rows
                            for f in ("aux_bearing_acc", "aux_memory_bearing_acc", "aux_memory_distance_acc"))
    assert all(0.0 <= float(r[f]) <= 1.0 for r in val_rows for f in ("aux_patch_recall", "aux_patch_precision")
               if r[f])   # blank where the validation windows show no target patch
    # the best checkpoint is picked on the paper's loss (10 L_wp + CE), below the total with the aux terms
    assert meta["select_on"] == "paper" and meta["state"]["select_on"] == "paper"
    paper = [float(r["paper_loss"]) for r in val_rows]
    assert all(p < float(r["loss"]) for p, r in zip(paper, val_rows))
    assert all(abs(p - (10 * float(r["l_wp"]) + float(r["ce"]))) < 1e-4 for p, r in zip(paper, val_rows))
    picked = min((p, int(r["step"])) for p, r in zip(paper, val_rows) if int(r["step"]) > 0)
    assert meta["state"]["best_val"] == pytest.approx(min(paper), rel=1e-4) and \
        (meta["state"]["best_step"] == picked[1] or picked[0] > paper[0])
    assert meta["state"]["kept"] == ("best" if picked[0] < paper[0] else "last")
    # a resume that would pick on the other figure is refused in one line
    capsys.readouterr()
    assert train.main(["--head", "dual-td", "--data", str(labelled), "--out", str(out), "--resume",
                       "--select-on", "total", "--freeze-vision", "--steps", "8", "--threads", "1",
                       "--no-progress"]) == 2
    assert "resume with --select-on paper" in capsys.readouterr().err
    # --vision-from: the towers of another perception run, the policy of --init
    import torch

    from uesf_policy_node.model.checkpoint import load_checkpoint as load
    from uesf_policy_node.training.trainer import _swap_vision
    policy, other = load(out, "cpu")[0], load(again, "cpu")[0]
    head_before = {k: v.clone() for k, v in policy.state_dict().items() if not k.startswith("vision.")}
    _swap_vision(policy, str(again))
    for k, v in policy.state_dict().items():
        want = other.state_dict()[k] if k.startswith("vision.") else head_before[k]
        assert torch.equal(v, want), k
    assert any(not torch.equal(v, load(out, "cpu")[0].state_dict()[k])
               for k, v in policy.state_dict().items() if k.startswith("vision."))
    # the data is cached with perc's towers, so training on again's is refused; no --init is refused too
    for extra in (["--init", str(out), "--vision-from", str(again)], ["--vision-from", str(again)]):
        assert train.main(["--head", "dual-td", "--data", str(labelled), "--out", str(tmp_path / "swap"),
                           "--freeze-vision", "--steps", "1", "--threads", "1", "--no-progress", *extra]) == 2
    err = capsys.readouterr().err
    assert "give --init too" in err and "encoder" in err
    # the augmentation changes training batches only; validation batches are the cached tokens
    from uesf_policy_node.model.checkpoint import load_checkpoint
    model, tok, cfg = load_checkpoint(out, "cpu")
    data = ExpertDataset([labelled])
    samples = [(0, 3), (1, 5)]
    plain = FeatureBatchMaker(data, tok, cfg, "cpu", report["encoder_hash"], 0.5, 0.2, training=False)
    noisy = FeatureBatchMaker(data, tok, cfg, "cpu", report["encoder_hash"], 0.5, 0.2, training=True)
    a, b = plain(samples)[0]["fine"], noisy(samples)[0]["fine"]
    np.testing.assert_allclose(a.numpy(), np.stack([plain.fine[e][t] for e, t in samples]).astype(np.float32))
    assert not np.allclose(a.numpy(), b.numpy()) and (b.abs().sum(-1) == 0).any()
    # history dropout: a dropped window's history is the current frame repeated (an episode's first step)
    still = FeatureBatchMaker(data, tok, cfg, "cpu", report["encoder_hash"], training=True, history_dropout=1.0)
    h = still(samples)[0]["coarse"].numpy()
    for k, (e, t) in enumerate(samples):
        np.testing.assert_allclose(h[k], np.repeat(plain.coarse[e][t][None], cfg.window - 1, 0).astype(np.float32))
    assert not np.allclose(h, plain(samples)[0]["coarse"].numpy())
    val_maker = FeatureBatchMaker(data, tok, cfg, "cpu", report["encoder_hash"], history_dropout=1.0)
    assert val_maker.still_windows(samples * 2) == [False] * 4   # validation batches keep their history
    # scope in-view: only windows whose current frame shows the target are stilled; a still window's
    # memory label is what its current frame shows (invalid when hidden)
    every = [(e, t) for e, ep_ in enumerate(data.episodes) for t in range(len(ep_))]
    seen = [bool(data.episodes[e].labels["target_visible"][t]) for e, t in every]
    assert any(seen) and not all(seen)
    in_view = FeatureBatchMaker(data, tok, cfg, "cpu", report["encoder_hash"], training=True, history_dropout=1.0,
                                history_dropout_scope="in-view")
    assert in_view.still_windows(every) == seen
    assert cfg.memory_bins == 8 and "memory_head.weight" in dict(model.named_parameters())
    mem = still(every)[0]["memory_bearing_bin"].numpy()
    assert ((mem == cfg.memory_bins) == ~np.array(seen)).all()
    # the target-patch labels are the current frame's patches of person 0, row-major like the fine tokens
    patches = plain(every)[0]["target_patch"].numpy()
    want = np.stack([data.episodes[e].labels["patch_person"][t] == 0 for e, t in every]).reshape(len(every), 64)
    assert cfg.token_order == "text_then_visual" and "target_patch_head.weight" in dict(model.named_parameters())
    assert np.array_equal(patches, want.astype(np.float32)) and patches[np.array(seen)].sum() > 0
    with pytest.raises(ValueError, match="scope"):
        FeatureBatchMaker(data, tok, cfg, "cpu", report["encoder_hash"], history_dropout_scope="hidden")
    from safetensors.torch import load_file
    before, after = load_file(str(perc / "model.safetensors")), load_file(str(out / "model.safetensors"))
    towers = [k for k in before if k.startswith("vision.")]
    assert towers and all(np.array_equal(before[k].numpy(), after[k].numpy()) for k in towers)
    assert any(not np.array_equal(before[k].numpy(), after[k].numpy()) for k in before if k.startswith("projector."))
    assert meta["grid_pos_embed"] and "fine_pos" in after and "fine_pos" not in before and cfg.grid_pos_embed

    # the loss split reads the same cache and sets each group beside the image-blind baseline
    from uesf_policy_node.training.analysis import format_table, loss_split
    split = loss_split(out, [labelled], [labelled], stride=3)
    assert split["source"] == "feature cache" and "follow/visible" in split["groups"]
    assert all(r["entries"] > 0 and r["l_wp"] >= 0 and r["ratio"] > 0 for r in split["groups"].values())
    assert "| all |" in format_table(split)
    assert split["commands"]["all"]["windows"] >= 2 and "R^2 omega" in format_table(split)
    # the target-patch head scored against the labels, per setting
    from helpers import load_benchmark
    patches_row = load_benchmark("target_patches").score(out, [labelled], stride=2)["single"]
    assert patches_row["windows"] > 2 and patches_row["target_patches"] > 0
    assert all(0.0 <= patches_row[k] <= 1.0 for k in ("recall", "precision", "other_person"))
    assert patches_row["other_person"] == 0.0          # a single-person episode has no one else
    # the copycat probe: a still history changes the command only where the history was not still already
    from uesf_policy_node.training.probes import copycat
    first = copycat(out, [labelled], stride=100, min_step=0)          # the first step of each episode
    later = copycat(out, [labelled], stride=1, min_step=6)
    assert first["windows"] == 2 and first["mean_abs_change"] == pytest.approx([0.0, 0.0], abs=1e-6)
    assert later["windows"] > 2 and max(later["mean_abs_change"]) > 1e-4
    assert [set(v) for k, v in later.items() if k.endswith("_r2")][0] == {"recorded", "still"}
    # the current-frame probe reads the same cache; scores after each epoch
    from uesf_policy_node.training.probes import frame_probe
    fr = frame_probe([labelled], [labelled], epochs=2, batch=8)
    assert [c["epoch"] for c in fr["epochs"]] == [1, 2] and fr["train_frames"] == fr["val_frames"] >= 2
    assert 0.0 <= fr["epochs"][-1]["in_view_acc"] <= 1.0 and "in_view" in fr["epochs"][-1]


    # a cache of another encoder is refused with one line
    other = tmp_path / "other"
    assert train.main(["--head", "dual-td", "--data", str(labelled), "--out", str(other), "--freeze-vision",
                       "--steps", "1",
                       "--batch", "8", "--threads", "1", "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "made by encoder" in err[0] and "feature_cache" in err[0]
    # the token augmentations act on the cache: without --freeze-vision they are refused, not ignored
    assert train.main(["--head", "dual-td", "--data", str(labelled), "--out", str(tmp_path / "px"),
                       "--history-dropout", "0.3", "--steps", "1", "--batch", "8", "--threads", "1",
                       "--no-progress"]) == 2
    assert "--freeze-vision" in capsys.readouterr().err


def test_command_agreement_scores_a_policy_that_does_not_turn_at_zero():
    from uesf_policy_node.training.analysis import command_agreement
    rng = np.random.default_rng(0)
    label = np.stack([rng.uniform(0, 1, 200), rng.normal(0, 0.5, 200)], axis=1)
    exact = command_agreement(np.concatenate([label, label], axis=1))
    assert exact["omega"]["r2"] == pytest.approx(1.0) and exact["omega"]["corr"] == pytest.approx(1.0)
    mean_turn = np.concatenate([label[:, :1], np.full((200, 1), label[:, 1].mean()), label], axis=1)
    flat = command_agreement(mean_turn)
    assert flat["omega"]["r2"] == pytest.approx(0.0, abs=1e-9) and flat["omega"]["std_model"] < 1e-12
    assert flat["v"]["r2"] == pytest.approx(1.0) and flat["omega"]["std_label"] == pytest.approx(0.5, abs=0.06)
