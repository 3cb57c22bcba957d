"""`ros2 run uesf_sim_bridge bench`: UESF benchmark runs, in-process by default.

    bench --split test --setting single --episodes 100 --policy expert --json out.json

Policies: ``expert`` (privileged, no rendering needed), ``random`` (seeded
uniform (v, omega) within the limits), ``default`` (the shipped checkpoint) or
a checkpoint directory.  Checkpoint policies run through the very
``PolicyRuntime`` the ROS node uses: each step feeds ``world.render()`` to
``rt.step`` and applies its (v, omega).  ``--ros`` runs the same episodes
through the real bridge and policy nodes (uesf_sim_bridge.ros.ros_runner).

Every episode runs through the step loop of task/rollout.py (the bridge's and
gen_data's too): observe / render frame k, the policy answers, ``world.step``
advances 0.1 s, the evaluator scores the new state.

Plain Python; no rclpy (``ros_runner`` loads it only for ``--ros``).
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import random
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..expert.teacher import DRIVERS
from ..ros import ros_runner
from ..task import episodes as ep
from ..task import modes
from ..task.instructions import InstructionFileError, PhrasingSet, load_phrasings, make_instruction
from ..task.metrics import (
    FAILURE_CAUSES,
    EpisodeLimitsConfig,
    aggregate,
    facing,
    following_failure_cause,
    format_row,
    observe,
    planar_distance,
    table_header,
)
from ..task.metrics import bearing as target_bearing
from ..task.rollout import Action, Episode, Step, StepHook, run
from ..viz.video import EpisodeVideo
from ..world.scan import LaserScanner

V_LIMITS = (-0.3, 1.2)        # m/s, the spec
OMEGA_LIMIT = 2.0             # rad/s, the spec
DEFAULT_IMAGE_SIZE = 128      # px, square, when the policy does not fix one
BENCH_SEED = 0                # base seed of the random policy


# --------------------------------------------------------------------------- policies
class ExpertPolicy:
    """A driver that reads the simulator, by its CLI name (teacher.DRIVERS: one table for bench
    --policy and gen_data --teacher): the privileged expert (the benchmark's ceiling row) or one of
    the camera-imitable data teachers.  Subclasses may set ``name`` or override ``_make``."""

    name = "expert"
    needs_frames = False

    def __init__(self, name: str | None = None):
        if name is not None:
            self.name = name
        if self.name not in DRIVERS:
            raise ValueError(f"no simulator driver {self.name!r}: use one of {', '.join(DRIVERS)}")

    @property
    def driver_class(self):
        """What drives: teacher.DRIVERS[name]; the teachers share the Expert's constructor signature."""
        return DRIVERS[self.name]

    def _make(self, world, spec, limits: EpisodeLimitsConfig):
        return self.driver_class(world, spec, follow_steps=limits.follow_steps,
                                 found_at=0 if limits.follow_only else None)

    def reset(self, spec, world, limits: EpisodeLimitsConfig) -> None:
        self.expert = self._make(world, spec, limits)

    def act(self, world, frame) -> tuple[float, float, str]:
        v, omega = self.expert.act()
        return v, omega, "follow" if self.expert.stage else "seek"


class TeacherPolicy(ExpertPolicy):
    """The data teacher (teacher.py): seeks without the hidden target's position; ``TeacherPolicy(name)``
    for the other teachers of teacher.DRIVERS."""

    name = "teacher"


class RandomPolicy:
    name = "random"
    needs_frames = False

    def __init__(self, seed: int = BENCH_SEED):
        self.seed = seed

    def reset(self, spec, world, limits: EpisodeLimitsConfig) -> None:
        self.rng = np.random.default_rng([self.seed, spec.seed])

    def act(self, world, frame) -> tuple[float, float, str]:
        return (float(self.rng.uniform(*V_LIMITS)), float(self.rng.uniform(-OMEGA_LIMIT, OMEGA_LIMIT)),
                "unknown")


class RuntimePolicy:
    """A checkpoint through uesf_policy_node.runtime.PolicyRuntime (the node's code)."""

    needs_frames = True

    def __init__(self, checkpoint: str | None, device: str = "cpu"):
        from uesf_policy_node.runtime import PolicyRuntime
        self.rt = PolicyRuntime.from_checkpoint(checkpoint, device=device)
        self.name = str(self.rt.checkpoint_dir) if self.rt.checkpoint_dir else "default"
        self.router_weights = None

    @property
    def image_size(self) -> int:
        return int(self.rt.config.image_size)

    def reset(self, spec, world, limits: EpisodeLimitsConfig) -> None:
        self.rt.reset(spec.instruction)
        self.router_weights = None

    def act(self, world, frame) -> tuple[float, float, str]:
        res = self.rt.step(frame)
        self.router_weights = res.router_weights     # (p_seek, p_follow) of this command; None: single head
        return float(res.v), float(res.omega), res.phase


class SafePolicy:
    """Any policy behind the collision monitor (``--safety``): the node's core
    (uesf_policy_node.collision_monitor, zones from config/collision_monitor.yaml) on the
    bridge's lidar (scan.py), so CR with and without it compare on the same episodes.

    Per step, as over ROS: the scan of state k, the policy's command for frame k, the
    monitor's answer to it; times are sim seconds (step k at k * dt).
    """

    def __init__(self, inner, params_file=None):
        from uesf_policy_node.collision_monitor import load_params_file
        self.inner, self.config = inner, load_params_file(params_file)
        self.name, self.needs_frames = f"{inner.name}+safety", inner.needs_frames
        self.actions: dict[str, int] = {}      # monitor action -> steps, over the run

    def __getattr__(self, name):               # image_size, rt, ... of the wrapped policy
        if name == "inner":
            raise AttributeError(name)
        return getattr(self.inner, name)

    def reset(self, spec, world, limits: EpisodeLimitsConfig) -> None:
        from uesf_policy_node.collision_monitor import CollisionMonitor
        self.inner.reset(spec, world, limits)
        self.scanner, self.monitor = LaserScanner(world), CollisionMonitor(self.config)

    def act(self, world, frame) -> tuple[float, float, str]:
        from uesf_policy_node.collision_monitor import points_from_scan
        v, omega, phase = self.inner.act(world, frame)
        sc, now = self.scanner.config, world.step_count * world.dt
        self.monitor.update_scan(points_from_scan(self.scanner.scan(), sc.angle_min,
                                                  sc.angle_increment, sc.range_min, sc.range_max),
                                 now)
        state = self.monitor.process(v, omega, now)
        self.actions[state.action] = self.actions.get(state.action, 0) + 1
        return state.v, state.omega, phase


# Policies that read the simulator, not a checkpoint (run in-process only).
SIM_POLICIES = (*DRIVERS, "random")


def make_policy(name: str, device: str = "cpu", seed: int = BENCH_SEED):
    if name in DRIVERS:
        return ExpertPolicy(name)
    if name == "random":
        return RandomPolicy(seed)
    if name != "default" and not Path(name).is_dir():
        _exit_bad_input(f"--policy {name!r} is not {', '.join(SIM_POLICIES)}, default or a checkpoint directory")
    from uesf_policy_node.model.checkpoint import CheckpointError
    try:
        return RuntimePolicy(None if name == "default" else name, device)
    except CheckpointError as exc:
        _exit_bad_input(str(exc))


def _exit_bad_input(line: str):
    """Bad input (a CLI argument, a checkpoint): one line on stderr, exit code 2."""
    print(f"bench: error: {line}", file=sys.stderr)
    raise SystemExit(2)


# --------------------------------------------------------------------------- episodes
@dataclass
class BenchConfig:
    image_size: tuple[int, int] = (DEFAULT_IMAGE_SIZE, DEFAULT_IMAGE_SIZE)
    limits: EpisodeLimitsConfig = field(default_factory=EpisodeLimitsConfig)
    video_dir: Path | None = None
    trace_dir: Path | None = None


# Deprecated alias of BenchConfig, kept for one release (configuration classes are *Config).
RunOptions = BenchConfig


def select_specs(split: str, setting: str, n: int, start: int,
                 phrasings: PhrasingSet | None) -> list:
    specs = ep.episode_list(split, setting, n, start=start)
    if phrasings is not None:
        specs = [reword(s, phrasings) for s in specs]
    return specs


def reword(spec, phrasings: PhrasingSet):
    """The episode with its instruction drawn from user phrasings (seeded by the episode)."""
    gender = spec.people[0].attributes.get("gender")
    text = make_instruction(random.Random(spec.seed), spec.split, spec.description,
                            spec.target_room, gender, phrasings=phrasings)
    return spec.with_instruction(text)


class _VideoHook(StepHook):
    """Each frame with the policy's phase into the episode's video (state k, before it steps)."""

    def __init__(self, video: EpisodeVideo):
        self.video = video

    def before_step(self, episode: Episode, step: Step) -> None:
        self.video.add(step.frame, step.action.phase)


class _TraceHook(StepHook):
    """One CSV row per control step: state k as the policy saw it and the command it answered with.

    The geometry is the evaluator's own (metrics.observe, bearing, facing,
    following_failure_cause), so a trace says why a step failed: the target behind
    a wall, off the +-30 deg cone, too near or too far.  It also keeps the cause of
    every state the evaluator scored (1..K), so ``lost_cause`` is the cause at the
    start of the failing run that lost the episode.
    """

    COLUMNS = ("step", "stage", "phase", "v", "omega", "x", "y", "yaw", "target_distance_m", "target_bearing_deg",
               "line_of_sight", "facing", "following_ok", "cause", "nearest_person_m", "contact", "p_follow")

    def __init__(self, path: Path, policy=None):
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path, self.policy = path, policy   # p_follow: the policy's router weight, where it has a router
        self._fh = path.open("w", newline="")
        self._csv = csv.writer(self._fh)
        self._csv.writerow(self.COLUMNS)
        self._scored: list[tuple[int, str | None]] = []    # (stage, cause) of states 1..K
        self._next = None   # the evaluator's observation of the state the next row shows

    def before_step(self, episode: Episode, step: Step) -> None:
        obs = self._next if self._next is not None else observe(episode.world)   # state 0: not scored
        pose, torso = obs.robot_pose, obs.target_torso
        cause = following_failure_cause(pose, torso, obs.line_of_sight)
        self._csv.writerow([
            step.index, episode.evaluator.stage, step.action.phase, f"{step.action.v:.4f}",
            f"{step.action.omega:.4f}", *(f"{c:.4f}" for c in pose), f"{planar_distance(pose, torso):.4f}",
            f"{math.degrees(target_bearing(pose, torso)):.2f}", int(obs.line_of_sight),
            int(facing(pose, torso, obs.line_of_sight)), int(cause is None), cause or "ok",
            f"{min(obs.person_distances):.4f}", int(obs.contact), self._p_follow()])

    def _p_follow(self) -> str:
        weights = getattr(self.policy, "router_weights", None)
        return "" if weights is None else f"{weights[1]:.4f}"

    def after_step(self, episode: Episode, step: Step) -> None:
        obs = self._next = episode.evaluator.last_observation
        self._scored.append((episode.evaluator.stage,
                             following_failure_cause(obs.robot_pose, obs.target_torso, obs.line_of_sight)))

    def lost_cause(self) -> str | None:
        """The cause of the first failed step of the final run of failed following steps."""
        k = len(self._scored)
        while k > 0 and self._scored[k - 1][0] == 1 and self._scored[k - 1][1] is not None:
            k -= 1
        return self._scored[k][1] if k < len(self._scored) else None

    def close(self) -> Path:
        self._fh.close()
        return self.path


def run_episode(spec, policy, opts: BenchConfig, hooks: tuple[StepHook, ...] = ()) -> dict:
    """One episode in-process through the step loop (task/rollout.py); returns the evaluator's
    per-episode result.  ``hooks`` see every step too (tests record the trajectory)."""
    episode = Episode(spec, image_size=opts.image_size, limits=opts.limits,
                      render=policy.needs_frames or opts.video_dir is not None, hooks=hooks)
    world = episode.world
    policy.reset(spec, world, opts.limits)
    video = None
    if opts.video_dir is not None:
        video = EpisodeVideo(Path(opts.video_dir) / f"{spec.episode_id}.mp4", world)
        episode.hooks.append(_VideoHook(video))
    trace = None
    if opts.trace_dir is not None:
        trace = _TraceHook(Path(opts.trace_dir) / f"{spec.episode_id}.csv", policy)
        episode.hooks.append(trace)
    t0 = time.perf_counter()
    try:
        result = run(episode, lambda frame: Action(*policy.act(world, frame)))
    finally:
        if trace is not None:
            trace.close()
    result["instruction"] = spec.instruction
    result["wall_s"] = round(time.perf_counter() - t0, 3)
    if video is not None:
        result["video"] = str(video.close())
    if trace is not None:
        result["trace"] = str(trace.path)
        if result.get("outcome") == "lost":
            result["lost_cause"] = trace.lost_cause()
    return result


def run_in_process(specs, policy, opts: BenchConfig, progress: bool = True, done: dict | None = None,
                   on_result=None) -> list[dict]:
    """Every episode in order; those in ``done`` (episode id -> result, from --resume) are not run
    again; ``on_result(result)`` after each episode that ran (the partial file)."""
    from tqdm import tqdm
    done = done or {}
    results = []
    bar = tqdm(specs, desc=f"bench {policy.name}", unit="ep", disable=not progress)
    for spec in bar:
        if spec.episode_id in done:
            results.append(done[spec.episode_id])
            continue
        results.append(run_episode(spec, policy, opts))
        if on_result is not None:
            on_result(results[-1])
        bar.set_postfix(tsr=f"{np.mean([r['success'] for r in results]):.2f}")
    return results


# What a per-episode result must hold to be aggregated (metrics.TrajectoryEvaluator.result()).
RESULT_KEYS = frozenset(("episode_id", "outcome", "success", "found", "follow_steps_planned", "follow_successes",
                         "follow_collision", "seek_collision_steps", "spl"))


class PartialResults:
    """Per-episode results appended (and fsynced) to ``<json>.partial.jsonl`` as episodes finish, so
    a crash at episode 99 of 100 keeps 98; the first line names the run, and --resume accepts
    only a file of the same run (policy, split, setting, mode, safety, limits)."""

    def __init__(self, json_path: str, run: dict, resume: bool):
        self.path = Path(str(json_path) + ".partial.jsonl")
        self.run = run
        self.done: dict[str, dict] = {}
        if resume and self.path.is_file():
            try:
                lines = self.path.read_text(encoding="utf-8").splitlines()
            except UnicodeDecodeError as exc:
                _exit_bad_input(f"{self.path} is not a bench results file ({exc}): drop --resume or delete it")
            try:
                head = json.loads(lines[0]) if lines else None
            except json.JSONDecodeError:
                head = None
            if head != {"run": run}:
                _exit_bad_input(f"{self.path} is of another run ({head}); drop --resume or use another --json")
            for n, line in enumerate(lines[1:], start=2):
                try:
                    r = json.loads(line)
                except json.JSONDecodeError:   # a line cut by the crash: that episode runs again
                    continue
                if not isinstance(r, dict) or not RESULT_KEYS <= r.keys():
                    _exit_bad_input(f"{self.path}:{n} is not an episode result ({line[:60]!r}): drop --resume "
                                    "or delete the file")
                self.done[r["episode_id"]] = r
        else:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.path.write_text(json.dumps({"run": run}) + "\n", encoding="utf-8")

    def add(self, result: dict) -> None:
        import os
        with open(self.path, "a", encoding="utf-8") as fh:
            fh.write(json.dumps(result) + "\n")
            fh.flush()
            os.fsync(fh.fileno())

    def finish(self) -> None:
        self.path.unlink(missing_ok=True)


def run_ros(specs, policy_name: str, opts: BenchConfig, device: str = "cpu",
            safety: bool = False) -> list[dict]:
    if policy_name in SIM_POLICIES:
        raise SystemExit("bench --ros runs checkpoint policies only (default or a directory)")
    cfg = ros_runner.RosRunConfig(checkpoint=None if policy_name == "default" else policy_name,
                                  image_size=tuple(opts.image_size), device=device,
                                  seek_budget=opts.limits.seek_budget,
                                  follow_steps=opts.limits.follow_steps, safety=safety)
    return list(ros_runner.run_episodes_ros(specs, cfg))


# --------------------------------------------------------------------------- report
def lost_causes(results: list[dict]) -> dict[str, int] | None:
    """Lost episodes by the cause of their final failing run (runs with --trace), else None."""
    causes = [r["lost_cause"] for r in results if r.get("outcome") == "lost" and r.get("lost_cause")]
    if not causes:
        return None
    return {c: causes.count(c) for c in FAILURE_CAUSES if c in causes}


def summary(results: list[dict], args, policy_name: str, checkpoint: str | None) -> dict:
    agg = aggregate(results)
    causes = lost_causes(results)
    if causes is not None:
        agg["lost_causes"] = causes
    return {**agg, "split": args.split, "setting": args.setting, "mode": args.mode, "policy": policy_name,
            "checkpoint": checkpoint, "episode_version": ep.EPISODE_VERSION,
            "episode_ids": [r["episode_id"] for r in results],
            "episode_list_digest": None, "per_episode": results}


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="bench", description="Run the UESF benchmark (in-process by default).")
    p.add_argument("--split", choices=ep.SPLITS, default="test")
    p.add_argument("--setting", choices=ep.SETTINGS, default="single")
    p.add_argument("--episodes", type=int, default=10, help="number of episodes")
    p.add_argument("--start", type=int, default=0, help="first episode index")
    p.add_argument("--policy", default="default",
                   help=" | ".join((*SIM_POLICIES, "default", "CHECKPOINT_DIR")))
    p.add_argument("--mode", choices=modes.MODES, default=modes.DEFAULT_MODE,
                   help="seek-follow (the task) or follow (target in view at 1.5-3 m, found at step 0)")
    p.add_argument("--instructions", help="file of phrasings (one per line, {description} {room} {pronoun})")
    p.add_argument("--json", help="write the summary and per-episode results here")
    p.add_argument("--video", help="directory for one MP4 per episode (camera | top-down map)")
    p.add_argument("--trace", help="directory for one CSV per episode: each step's command, distance and bearing "
                                   "to the target, line of sight, facing and following success, and the "
                                   "router's follow weight of a dual-head checkpoint")
    p.add_argument("--ros", action="store_true", help="run through the real bridge and policy nodes")
    p.add_argument("--safety", action="store_true",
                   help="the collision monitor between the policy and the base, on the simulated lidar")
    p.add_argument("--device", default="cpu", help="torch device for checkpoint policies")
    p.add_argument("--image-size", type=int, default=None, help="render size [px] (default: the policy's)")
    p.add_argument("--seed", type=int, default=BENCH_SEED, help="seed of the random policy")
    p.add_argument("--seek-budget", type=int, default=None, help=argparse.SUPPRESS)   # short test runs
    p.add_argument("--follow-steps", type=int, default=None, help=argparse.SUPPRESS)
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--resume", action="store_true",
                   help="with --json: skip the episodes already in JSON.partial.jsonl (an interrupted run)")
    args = p.parse_args(argv)
    if args.resume and not args.json:
        p.error("--resume continues the run of a --json file: give --json")
    if args.episodes < 1 or args.start < 0:
        p.error("--episodes must be >= 1 and --start >= 0")
    for flag, path, is_dir in (("--json", args.json, False), ("--video", args.video, True),
                               ("--trace", args.trace, True)):
        if path and ((Path(path).is_file() if is_dir else Path(path).is_dir())
                     or any(q.is_file() for q in Path(path).parents)):   # found now, not after the run
            _exit_bad_input(f"{flag} {path} cannot be written: {'a file' if is_dir else 'a directory'} is there, "
                            "or a folder on its path is a file")
    if args.ros and (args.trace or args.video):
        p.error("--trace and --video record in-process runs; drop --ros (the bridge's bag has the run)")
    if args.ros and args.mode != modes.DEFAULT_MODE:
        p.error("--ros runs the seek-follow task only (the bridge starts episodes as the spec does); "
                "run --mode follow in-process")
    return args


def _options(args, policy) -> BenchConfig:
    size = args.image_size or getattr(policy, "image_size", DEFAULT_IMAGE_SIZE)
    kw = {k: v for k, v in (("seek_budget", args.seek_budget), ("follow_steps", args.follow_steps))
          if v is not None}
    return BenchConfig(image_size=(size, size), limits=modes.limits_for(args.mode, EpisodeLimitsConfig(**kw)),
                       video_dir=Path(args.video) if args.video else None,
                       trace_dir=Path(args.trace) if args.trace else None)


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        phrasings = load_phrasings(args.instructions) if args.instructions else None
    except InstructionFileError as exc:
        _exit_bad_input(str(exc))
    specs = modes.specs_for(args.mode, select_specs(args.split, args.setting, args.episodes, args.start,
                                                    phrasings))
    if args.ros:
        policy_name = args.policy
        opts = _options(args, None)
        results = run_ros(specs, policy_name, opts, args.device, safety=args.safety)
        checkpoint = None if policy_name == "default" else policy_name
    else:
        policy = make_policy(args.policy, args.device, args.seed)
        if args.safety:
            policy = SafePolicy(policy)
        opts = _options(args, policy)
        partial = None
        if args.json:
            run = {"policy": args.policy, "split": args.split, "setting": args.setting, "mode": args.mode,
                   "start": args.start, "safety": bool(args.safety), "limits": [opts.limits.seek_budget,
                                                                                opts.limits.follow_steps]}
            partial = PartialResults(args.json, run, args.resume)
            if partial.done:
                print(f"bench: resuming, {len(partial.done)} episode(s) already in {partial.path}")
        results = run_in_process(specs, policy, opts, progress=not args.no_progress,
                                 done=partial.done if partial else None,
                                 on_result=partial.add if partial else None)
        named = (*SIM_POLICIES, "default")
        policy_name = args.policy if args.policy in named else policy.name
        checkpoint = str(getattr(getattr(policy, "rt", None), "checkpoint_dir", None) or "") or None
    out = summary(results, args, policy_name, checkpoint)
    out["episode_list_digest"] = ep.list_digest(specs)
    out["safety"] = bool(args.safety)
    if args.safety and not args.ros:
        out["monitor_actions"] = dict(policy.actions)
        print(f"collision monitor actions (steps): {policy.actions}")
    print(table_header())
    print(format_row(args.setting, Path(policy_name).name or policy_name, out))
    lo, hi = out["tsr_ci95"]
    print(f"episodes {out['episodes']}  TSR 95% CI [{lo:.2f}, {hi:.2f}]  "
          f"seek collisions {out['seek_collisions']:.2f}  found {out['found_rate']:.2f}")
    if "lost_causes" in out:
        print("lost episodes by the cause of their last failing run: "
              + ", ".join(f"{c} {n}" for c, n in out["lost_causes"].items()))
    if args.json:
        dest = Path(args.json)
        dest.parent.mkdir(parents=True, exist_ok=True)
        tmp = dest.with_name(dest.name + ".tmp")
        tmp.write_text(json.dumps(out, indent=2), encoding="utf-8")
        tmp.replace(dest)
        if not args.ros:
            partial.finish()
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
