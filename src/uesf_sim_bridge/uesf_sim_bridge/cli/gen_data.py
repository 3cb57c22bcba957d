"""`ros2 run uesf_sim_bridge gen_data`: expert rollouts -> training samples, one file per episode.

    gen_data --split train --setting single --episodes 60 --out data/train [--workers 2] [--image-size 128]

For each episode (episodes.generate_episode(split, setting, i), deterministic
from the seeds) the privileged Expert drives the MuJoCo World until the
EpisodeEvaluator ends the episode, through the step loop that bench and the
bridge drive too (task/rollout.py): render frame t, the expert acts (its stage
after acting is z_t: found(t) on the state the frame shows), world.step,
evaluator.update.  Recorded per step: the frame at the checkpoint's image size,
the pose, the action and z_t; the labels are the M = 10 future expert poses in
the robot frame at t (expert.future_waypoints) with a validity mask, False past
the episode's end.

On-policy rounds (DAgger): ``--driver CHECKPOINT [--beta B] [--round N]`` lets the
checkpoint drive (the teacher's command executed on a share B of the steps), the
teacher acting on every visited state; its command, held for the horizon
(expert.command_waypoints), is each step's label, and episode ids get "-dN".

Noise injection (DART, Laskey et al. 2017): ``--noise SIGMA_V SIGMA_OMEGA
[--noise-hold K]`` lets the teacher drive with Gaussian noise added to its command,
each draw held for K steps (default 5, 0.5 s) so that the robot really drifts off
the teacher's path; the label is the teacher's clean command held for the horizon,
as in an on-policy round, so the data shows the recoveries.  Episode ids get "-dart".

Stored per episode (uesf_policy_node.training.dataset): episodes/<id>.npz (PNG frames
concatenated + arrays) and episodes/<id>.json (index entry, written last).
Episodes already complete are skipped, so a killed run resumes where it
stopped; the same DIR may hold several splits/settings.  index.json and the
dataset card dataset.json are rebuilt from the episode files at the end.

Worker processes (multiprocessing, spawn), one MuJoCo renderer each
(MUJOCO_GL=egl unless set).  Plain Python; no rclpy.
"""
from __future__ import annotations

import argparse
import importlib
import json
import math
import multiprocessing as mp
import os
import platform
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from uesf_policy_node.training import dataset as ds

from ..expert.expert import NUM_WAYPOINTS, command_waypoints, future_waypoints
from ..expert.labels import CLASS_NAMES, FrameLabeler, stack_labels
from ..expert.teacher import DRIVERS
from ..task import episodes as ep
from ..task import modes
from ..task.metrics import EpisodeLimitsConfig
from ..task.rollout import Action, Episode, Step, StepHook, run
from ..world.people import ATTRIBUTE_SPACE

DEFAULT_IMAGE_SIZE = 128  # px, square: the tiny preset's input size (render at the checkpoint's size)
CARD_VERSION = 1
# Source files whose code decides what an episode's data is.  EPISODE_VERSION only
# versions the specs; the expert and the world change the rollouts too, so every
# entry records a digest of these files and a resumed run refuses to mix digests.
# Paths are relative to PACKAGE_DIR.
PACKAGE_DIR = Path(__file__).resolve().parents[1]   # uesf_sim_bridge/
# A package is listed as its __init__.py and every module in it
# (tests/unit/sim_bridge/test_gen_data.py checks that every listed file exists).
SIM_SOURCES = ("task/episodes.py", "task/spec.py", "task/sampling.py", "expert/expert.py", "expert/teacher.py",
               "world/world.py", "world/gl.py", "world/robot.py", "world/layout.py", "world/furniture.py",
               "world/grid.py",
               "world/people/__init__.py", "world/people/attributes.py", "world/people/description.py",
               "world/people/avatar.py", "world/people/walker.py",
               "task/metrics.py", "task/instructions.py", "task/modes.py", "task/rollout.py", "expert/labels.py",
               "expert/follow_planner.py", "cli/gen_data.py")
# Who drives the data: the camera-imitable teacher (the default: what the policy learns) or the
# privileged expert (the benchmark's ceiling; its seek uses the hidden target's position).
TEACHERS = DRIVERS   # --teacher NAME (the same names as bench --policy)
DEFAULT_TEACHER = "teacher"
NOISE_SEED = 6  # mixes the noise of --noise with the episode seed
DAGGER_SEED = 5  # mixes the on-policy round's teacher/policy coin with the episode seed


def code_digest() -> str:
    """sha256 (16 hex) over the simulator sources that shape the data."""
    import hashlib
    h = hashlib.sha256()
    for name in SIM_SOURCES:
        path = PACKAGE_DIR / name
        h.update(name.encode())
        h.update(path.read_bytes() if path.is_file() else b"<missing>")
    return h.hexdigest()[:16]


def loaded_code_digest() -> str:
    """code_digest() of the sources as they were when this process imported them (the
    code that actually runs here); reading the files again later would describe
    whatever is on disk by then."""
    return _LOADED_DIGEST


# load every module of SIM_SOURCES now (several are imported lazily elsewhere), so that
# the digest taken here describes the code this process runs
for _source in SIM_SOURCES:   # a package's __init__.py is imported as the package
    importlib.import_module("uesf_sim_bridge." + _source.removesuffix(".py").removesuffix("/__init__")
                            .replace("/", "."))
_LOADED_DIGEST = code_digest()


@dataclass(frozen=True)
class GenDataConfig:
    """What every episode of one gen_data run shares."""

    out: str
    image_size: int = DEFAULT_IMAGE_SIZE
    codec: str = ds.DEFAULT_CODEC
    quality: int = ds.DEFAULT_JPEG_QUALITY
    seek_budget: int | None = None  # None = the spec's S_max (tests shorten it)
    follow_steps: int | None = None  # None = the spec's F
    teacher: str = DEFAULT_TEACHER
    mode: str = modes.DEFAULT_MODE
    labels: bool = True  # store the simulator's per-frame labels (uesf_sim_bridge.expert.labels)
    driver: str | None = None  # on-policy round: this checkpoint drives, the teacher labels (DAgger)
    beta: float = 0.0  # with a driver: the share of steps on which the teacher's command is executed
    round: int = 1  # with a driver: the round number, the episode id's -dN suffix
    noise: tuple[float, float] | None = None  # DART: std of the noise on the teacher's (v [m/s], omega [rad/s])
    noise_hold: int = 5  # steps each noise draw is held

    def __post_init__(self):
        if self.teacher not in TEACHERS:
            raise ValueError(f"--teacher {self.teacher!r} unknown: use one of {tuple(TEACHERS)}")
        modes.check_mode(self.mode)
        if self.image_size < 16:
            raise ValueError(f"--image-size {self.image_size} too small: use the checkpoint's size (tiny: 128)")
        if self.codec not in ds.CODECS:
            raise ValueError(f"--codec {self.codec!r} unknown: use one of {ds.CODECS}")
        if not 1 <= self.quality <= 100:
            raise ValueError(f"--jpeg-quality {self.quality} must be in 1..100")
        if not 0.0 <= self.beta <= 1.0:
            raise ValueError(f"--beta {self.beta} must be in [0, 1] (the teacher's share of the driving)")
        if not 1 <= self.round <= 999:
            raise ValueError(f"--round {self.round} must be in 1..999")
        if self.driver is not None and not Path(self.driver).is_dir():
            raise ValueError(f"--driver {self.driver} is not a checkpoint directory")
        if self.noise is not None:
            if len(self.noise) != 2 or not all(math.isfinite(x) and x >= 0 for x in self.noise):
                raise ValueError(f"--noise {self.noise} must be two finite numbers >= 0: SIGMA_V [m/s] SIGMA_OMEGA "
                                 "[rad/s]")
            if self.driver is not None:
                raise ValueError("--noise perturbs the teacher's own driving; with --driver the policy drives: "
                                 "use one or the other")
            if self.noise_hold < 1:
                raise ValueError(f"--noise-hold {self.noise_hold} must be >= 1 step")

    def limits(self) -> EpisodeLimitsConfig:
        kw = {k: v for k, v in (("seek_budget", self.seek_budget), ("follow_steps", self.follow_steps))
              if v is not None}
        return modes.limits_for(self.mode, EpisodeLimitsConfig(**kw))


# Deprecated alias of GenDataConfig, kept for one release (configuration classes are *Config).
GenOptions = GenDataConfig


def dataset_episode_id(spec, mode: str, driver_round: int | None = None, noise: bool = False) -> str:
    """The file name of an episode in a dataset: follow-only twins get a '-follow' suffix, so
    both modes of one episode can share a directory; on-policy rounds a '-dN' suffix and noisy
    (DART) rollouts a '-dart' suffix, so they can be trained on beside the teacher's own episodes."""
    return spec.episode_id + episode_suffix(mode, driver_round, noise)


def episode_suffix(mode: str, driver_round: int | None = None, noise: bool = False) -> str:
    """What dataset_episode_id appends to the spec's episode id."""
    tail = "-dart" if noise else ("" if driver_round is None else f"-d{int(driver_round)}")
    return ("" if mode == modes.DEFAULT_MODE else "-follow") + tail


_DRIVERS: dict[str, object] = {}   # checkpoint dir -> PolicyRuntime, one per process


def _driver(path: str, image_size: int):
    """The on-policy round's PolicyRuntime (loaded once per process)."""
    if path not in _DRIVERS:
        from uesf_policy_node.runtime import PolicyRuntime
        rt = PolicyRuntime.from_checkpoint(path)
        if int(rt.config.image_size) != int(image_size):
            raise ValueError(f"--driver {path} takes {rt.config.image_size} px frames, the data is {image_size} px: "
                             f"pass --image-size {rt.config.image_size}")
        _DRIVERS[path] = rt
    return _DRIVERS[path]


# --------------------------------------------------------------------------- one episode
def _pose(world) -> tuple[float, float, float]:
    return tuple(float(x) for x in world.robot_pose())


class _Recorder(StepHook):
    """What gen_data keeps of each step t: frame t and its labels, the teacher's command and
    stage z_t (Action.info), and the pose after the step (the poses start at state 0)."""

    def __init__(self, world, labels: bool):
        self.labeler = FrameLabeler(world) if labels else None
        self.frames, self.actions, self.stages, self.frame_labels = [], [], [], []
        self.poses = [_pose(world)]

    def before_step(self, episode: Episode, step: Step) -> None:
        self.frames.append(step.frame)  # (S, S, 3) uint8 RGB, the state at step t
        if self.labeler is not None:
            self.frame_labels.append(self.labeler())
        command, stage = step.action.info
        self.actions.append(command)
        self.stages.append(stage)

    def after_step(self, episode: Episode, step: Step) -> None:
        self.poses.append(_pose(episode.world))


def rollout(spec, opts: GenDataConfig, hooks: tuple[StepHook, ...] = ()) -> ds.EpisodeRecord:
    """Run the teacher (or expert) on one episode and turn the trajectory into an EpisodeRecord.

    The episode runs through the step loop of task/rollout.py (bench's and the bridge's);
    ``hooks`` see every step too.  With ``opts.driver`` (an on-policy round, DAgger): the
    checkpoint sees every frame and its command is executed, except on a share ``opts.beta``
    of the steps (drawn from the episode's seed) where the teacher's is; the teacher acts on
    every state and its command is the label.  The robot's future poses are then the
    policy's, not the teacher's, so each step's waypoints are the teacher's command held for
    the horizon (expert.command_waypoints), all valid.
    """
    t0 = time.perf_counter()
    limits = opts.limits()
    episode = Episode(spec, image_size=(opts.image_size, opts.image_size), limits=limits)
    world = episode.world
    expert = TEACHERS[opts.teacher](world, spec, follow_steps=limits.follow_steps,
                                    found_at=0 if limits.follow_only else None)
    rec = _Recorder(world, opts.labels)
    episode.hooks = [rec, *hooks]
    driver = None
    if opts.driver is not None:
        driver = _driver(opts.driver, opts.image_size)
        driver.reset(spec.instruction)
        coin = np.random.default_rng([int(spec.seed), opts.round, DAGGER_SEED])
    noise_rng = np.random.default_rng([int(spec.seed), NOISE_SEED]) if opts.noise is not None else None
    held = [0.0, 0.0]

    def act(frame) -> Action:
        v, omega = expert.act()
        stage = expert.stage  # z_t: found(t) already held at this state (or earlier)
        taught = ((v, omega), stage)
        if driver is not None:
            res = driver.step(frame)          # every frame enters the policy's window
            if coin.random() >= opts.beta:
                v, omega = res.v, res.omega
        elif noise_rng is not None:
            if len(rec.actions) % opts.noise_hold == 0:   # a new draw every noise_hold steps
                held[:] = noise_rng.normal(0.0, opts.noise)
            v, omega = v + held[0], omega + held[1]   # World.step clamps to the spec's limits
        return Action(v, omega, phase="follow" if stage else "seek", info=taught)

    run(episode, act)
    poses_arr = np.asarray(rec.poses, dtype=np.float64)  # (T + 1, 3)
    if driver is None and noise_rng is None:
        labels = [future_waypoints(poses_arr, t, NUM_WAYPOINTS) for t in range(len(rec.frames))]
    else:
        labels = [(command_waypoints(a[0], a[1], world.dt, NUM_WAYPOINTS), np.ones(NUM_WAYPOINTS, dtype=bool))
                  for a in rec.actions]
    result = episode.result()
    meta = {"episode_id": dataset_episode_id(spec, opts.mode, opts.round if driver is not None else None,
                                             noise=opts.noise is not None),
            "spec_episode_id": spec.episode_id,
            "mode": opts.mode, "teacher": opts.teacher, "split": spec.split, "setting": spec.setting,
            "index": spec.index,
            "instruction": spec.instruction, "scene_seed": spec.scene_seed, "seed": spec.seed,
            "episode_version": spec.version, "spec_digest": spec.digest(),
            "n_distractors": spec.n_distractors, "outcome": result["outcome"], "success": result["success"],
            "found_step": result["found_step"], "dt": float(world.dt), "seconds": 0.0,
            "driver": opts.driver, "beta": opts.beta if driver is not None else None,
            "noise": list(opts.noise) if opts.noise is not None else None,
            "noise_hold": opts.noise_hold if opts.noise is not None else None,
            "code_digest": loaded_code_digest(),
            "spec": spec.to_dict()}
    if opts.labels:   # the label vocabularies, so a reader needs no simulator import
        meta["label_classes"] = list(CLASS_NAMES)
        meta["attribute_space"] = {k: [str(v) for v in vals] for k, vals in ATTRIBUTE_SPACE.items()}
    record = ds.EpisodeRecord(frames=np.stack(rec.frames), poses=poses_arr,
                              actions=np.asarray(rec.actions, dtype=np.float32),
                              stages=np.asarray(rec.stages, dtype=np.uint8),
                              waypoints=np.stack([w for w, _ in labels]).astype(np.float32),
                              waypoint_mask=np.stack([m for _, m in labels]), meta=meta,
                              labels=stack_labels(rec.frame_labels))
    record.meta["seconds"] = round(time.perf_counter() - t0, 3)
    return record


def generate_one(split: str, setting: str, index: int, opts: GenDataConfig) -> dict:
    """Generate, roll out and save one episode; returns its index entry."""
    spec = modes.specs_for(opts.mode, [ep.generate_episode(split, setting, index)])[0]
    record = rollout(spec, opts)
    return ds.save_episode(opts.out, record, opts.codec, opts.quality)


_EXPECTED_DIGEST: str | None = None   # the run's digest, set in each worker by _worker_init


def check_loaded_digest(expected: str | None) -> None:
    """RuntimeError when this process loaded other simulator sources than ``expected``."""
    if expected is not None and loaded_code_digest() != expected:
        raise RuntimeError(f"the simulator sources changed after gen_data started (digest {expected}, "
                           f"a worker loaded {loaded_code_digest()}): run gen_data again")


def _worker_init(expected_digest: str | None = None) -> None:
    global _EXPECTED_DIGEST
    os.environ.setdefault("MUJOCO_GL", "egl")
    import cv2
    cv2.setNumThreads(1)  # one core per worker; the pool provides the parallelism
    _EXPECTED_DIGEST = expected_digest


def _work(task) -> dict:
    # checked per task, not in the initializer: a pool respawns a worker whose initializer fails
    check_loaded_digest(_EXPECTED_DIGEST)
    split, setting, index, opts = task
    return generate_one(split, setting, index, opts)


# --------------------------------------------------------------------------- card
def _versions() -> dict:
    import cv2
    import mujoco
    return {"dataset_format": ds.DATASET_FORMAT, "dataset_format_version": ds.DATASET_FORMAT_VERSION,
            "episode_version": ep.EPISODE_VERSION, "card_version": CARD_VERSION, "mujoco": mujoco.__version__,
            "numpy": np.__version__, "opencv": cv2.__version__, "python": platform.python_version()}


def write_index_and_card(out: Path, run: dict | None = None) -> dict:
    """Rebuild index.json from the episode files and update dataset.json; returns the card."""
    entries = ds.scan_entries(out)
    index = [{k: v for k, v in e.items() if k != "spec"} for e in entries]
    (out / ds.INDEX_FILE).write_text(json.dumps({"format": ds.DATASET_FORMAT,
                                                 "format_version": ds.DATASET_FORMAT_VERSION,
                                                 "episodes": index}, indent=1) + "\n")
    card_path = out / ds.CARD_FILE
    runs = []
    if card_path.is_file():
        try:
            runs = json.loads(card_path.read_text()).get("runs", [])
        except json.JSONDecodeError:
            runs = []
    if run is not None:
        runs.append(run)
    groups: dict[str, dict] = {}
    for e in entries:
        g = groups.setdefault(f"{e['split']}/{e['setting']}", {"episodes": 0, "samples": 0, "follow_samples": 0,
                                                               "outcomes": {}, "episode_ids": []})
        g["episodes"] += 1
        g["samples"] += e["samples"]
        g["follow_samples"] += e["follow_samples"]
        g["outcomes"][e["outcome"]] = g["outcomes"].get(e["outcome"], 0) + 1
        g["episode_ids"].append(e["episode_id"])
    card = {
        "format": ds.DATASET_FORMAT, "format_version": ds.DATASET_FORMAT_VERSION,
        "description": "UESF expert rollouts (privileged expert, MuJoCo world); one sample per control step: "
                       "32-frame window (repeat-first padding), instruction, 10 future expert poses in the "
                       "robot frame at t with a validity mask, stage z_t",
        "episodes": len(entries), "samples": sum(e["samples"] for e in entries),
        "follow_samples": sum(e["follow_samples"] for e in entries),
        "bytes": sum(e["bytes"] for e in entries),
        "generation_seconds": round(sum(e["seconds"] for e in entries), 1),
        "image_size": sorted({tuple(e["image_size"]) for e in entries})[0] if entries else None,
        "codecs": sorted({e["codec"] for e in entries}),
        "expert_success_rate": (sum(bool(e["success"]) for e in entries) / len(entries)) if entries else None,
        "code_digests": sorted({str(e.get("code_digest")) for e in entries}),
        "groups": groups,
        "seeds": "episode i of split/setting = episodes.generate_episode(split, setting, i) (SeedSequence of "
                 "split, setting, i); per-episode scene_seed, seed and spec_digest in index.json",
        "versions": _versions(), "runs": runs,
    }
    card_path.write_text(json.dumps(card, indent=1) + "\n")
    return card


# --------------------------------------------------------------------------- CLI
def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="gen_data", description="Expert rollouts -> UESF training samples.")
    # --reindex DIR alone: rebuild DIR's index.json and dataset.json from its episode files (shards merged).
    reindex = "--reindex" in (sys.argv[1:] if argv is None else argv)
    p.add_argument("--reindex", metavar="DIR", default=None,
                   help="only rebuild DIR/index.json and dataset.json from DIR/episodes (after copying shards in)")
    p.add_argument("--split", choices=("train", "val"), required=not reindex,
                   help="train or val (test episodes are for bench only)")
    p.add_argument("--setting", choices=ep.SETTINGS, required=not reindex)
    p.add_argument("--episodes", type=int, required=not reindex, help="number of episodes")
    p.add_argument("--start", type=int, default=0, help="first episode index")
    p.add_argument("--out", required=not reindex, help="dataset directory (created; resumable)")
    p.add_argument("--workers", type=int, default=1, help="worker processes, one renderer each")
    p.add_argument("--image-size", type=int, default=DEFAULT_IMAGE_SIZE,
                   help="render size [px], square: the checkpoint's image_size (tiny: 128)")
    p.add_argument("--codec", choices=ds.CODECS, default=ds.DEFAULT_CODEC, help="frame compression")
    p.add_argument("--jpeg-quality", type=int, default=ds.DEFAULT_JPEG_QUALITY)
    p.add_argument("--seek-budget", type=int, default=None, help=argparse.SUPPRESS)  # short test runs
    p.add_argument("--follow-steps", type=int, default=None, help=argparse.SUPPRESS)
    p.add_argument("--teacher", choices=tuple(TEACHERS), default=DEFAULT_TEACHER,
                   help="who drives: the camera-imitable teacher (default) or the privileged expert")
    p.add_argument("--mode", choices=modes.MODES, default=modes.DEFAULT_MODE,
                   help="seek-follow (the task) or follow (target in view at 1.5-3 m from the start)")
    p.add_argument("--no-labels", action="store_true", help="do not store the per-frame simulator labels")
    p.add_argument("--driver", default=None, metavar="CHECKPOINT",
                   help="on-policy round (DAgger): this checkpoint drives, the teacher labels every state")
    p.add_argument("--beta", type=float, default=0.0,
                   help="with --driver: share of steps on which the teacher's command is executed instead")
    p.add_argument("--round", type=int, default=1, help="with --driver: round number (episode ids get -dN)")
    p.add_argument("--noise", type=float, nargs=2, default=None, metavar=("SIGMA_V", "SIGMA_OMEGA"),
                   help="DART: the teacher drives with Gaussian noise of these stds [m/s, rad/s] on its command; "
                        "labels are its clean commands (episode ids get -dart)")
    p.add_argument("--noise-hold", type=int, default=5, help="with --noise: steps each noise draw is held")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--allow-mixed-code", action="store_true",
                   help="resume into DIR even if its episodes were made by other simulator code")
    args = p.parse_args(argv)
    if args.reindex is not None:
        return args
    if args.episodes < 1 or args.start < 0 or args.workers < 1:
        p.error("--episodes and --workers must be >= 1 and --start >= 0")
    return args


def main(argv=None) -> int:
    from tqdm import tqdm

    args = parse_args(argv)
    if args.reindex is not None:
        if not ds.episodes_dir(args.reindex).is_dir():
            print(f"gen_data: {args.reindex} has no episodes/ folder: copy the shards' episodes/ files there first",
                  file=sys.stderr)
            return 2
        try:
            card = write_index_and_card(Path(args.reindex))
        except ds.DatasetError as e:
            print(f"gen_data: {e}", file=sys.stderr)
            return 2
        print(f"gen_data: {args.reindex} index rebuilt: {card['episodes']} episodes, {card['samples']} samples")
        return 0
    try:
        opts = GenDataConfig(out=str(Path(args.out)), image_size=args.image_size, codec=args.codec,
                             quality=args.jpeg_quality, seek_budget=args.seek_budget,
                             follow_steps=args.follow_steps, teacher=args.teacher, mode=args.mode,
                             labels=not args.no_labels, driver=args.driver, beta=args.beta, round=args.round,
                             noise=tuple(args.noise) if args.noise is not None else None,
                             noise_hold=args.noise_hold)
    except ValueError as e:
        print(f"gen_data: {e}", file=sys.stderr)
        return 2
    out = Path(args.out)
    digest = loaded_code_digest()
    try:   # --out a file, or holding a bad episode file: one line before any episode runs
        ds.episodes_dir(out).mkdir(parents=True, exist_ok=True)
        stale = sorted({e.get("code_digest") for e in ds.scan_entries(out)} - {digest})
    except (OSError, ds.DatasetError) as e:
        print(f"gen_data: --out {out}: {e}", file=sys.stderr)
        return 2
    if stale and not args.allow_mixed_code:
        print(f"gen_data: {out} holds episodes made by other simulator code (digest {stale[0]}, now {digest}): "
              "use a new --out (or --allow-mixed-code to add to it anyway)", file=sys.stderr)
        return 2
    indices = range(args.start, args.start + args.episodes)
    suffix = episode_suffix(args.mode, args.round if args.driver else None, opts.noise is not None)
    todo = [i for i in indices
            if not ds.episode_complete(out, ep.episode_id(args.split, args.setting, i) + suffix)]
    skipped = args.episodes - len(todo)
    tasks = [(args.split, args.setting, i, opts) for i in todo]
    t0 = time.time()
    steps = 0
    bar = tqdm(total=len(tasks), desc=f"gen_data {args.split}/{args.setting}", unit="ep",
               disable=args.no_progress)
    if skipped:
        bar.write(f"gen_data: {skipped} episode(s) already in {out}, skipped")

    def done(entry: dict) -> None:
        nonlocal steps
        steps += entry["samples"]
        bar.update(1)
        bar.set_postfix(samples=steps, sps=f"{steps / max(time.time() - t0, 1e-6):.0f}/s")

    if args.workers == 1 or len(tasks) <= 1:
        _worker_init()
        for task in tasks:
            done(_work(task))
    else:
        ctx = mp.get_context("spawn")  # a fresh process per worker: its own MuJoCo/EGL context
        # concurrent.futures, not multiprocessing.Pool: a worker that dies (SIGKILL, out of
        # memory) breaks the pool at once instead of leaving imap_unordered waiting forever.
        from concurrent.futures import ProcessPoolExecutor, as_completed
        from concurrent.futures.process import BrokenProcessPool
        try:
            with ProcessPoolExecutor(min(args.workers, len(tasks)), mp_context=ctx, initializer=_worker_init,
                                     initargs=(digest,)) as pool:
                for fut in as_completed([pool.submit(_work, t) for t in tasks]):
                    done(fut.result())
        except BrokenProcessPool:   # a RuntimeError too: caught first
            finished = bar.n
            bar.close()
            print(f"gen_data: a worker process died (killed, or out of memory): the {finished} episode(s) "
                  f"finished in this run are kept in {out}; run the same command again to make the rest",
                  file=sys.stderr)
            return 2
        except RuntimeError as e:   # the episodes done so far are complete and kept
            bar.close()
            print(f"gen_data: {e}", file=sys.stderr)
            return 2
    bar.close()
    run = {"split": args.split, "setting": args.setting, "start": args.start, "episodes": args.episodes,
           "generated": len(tasks), "skipped": skipped, "samples": steps, "workers": args.workers,
           "wall_seconds": round(time.time() - t0, 1), "image_size": args.image_size, "codec": args.codec,
           "teacher": args.teacher, "mode": args.mode, "labels": not args.no_labels,
           "driver": args.driver, "beta": args.beta if args.driver else None,
           "round": args.round if args.driver else None,
           "command": " ".join(sys.argv),
           "finished_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    card = write_index_and_card(out, run)
    print(f"gen_data: {len(tasks)} generated, {skipped} skipped in {run['wall_seconds']} s; {out} now holds "
          f"{card['episodes']} episodes, {card['samples']} samples, {card['bytes'] / 2**20:.1f} MB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
