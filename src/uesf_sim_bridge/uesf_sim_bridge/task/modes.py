"""Benchmark modes: seek-and-follow (the spec's task) and follow-only.

Follow-only (task-and-metrics.md, "Follow-only mode"; EVT-Bench's single-target
tracking in this world): the same episodes, started with the target in view
at 1.5-3 m and the robot facing it; the following phase counts from the first
step (found step = 0) for F steps with the same lost, collision and success
rules, and the instruction is the following part only ("Follow the man in the
grey hoodie.").  ``follow_variant(spec)`` turns an episode into its follow-only
twin, deterministically (seeded by the episode's own seed), with the same
episode id: a result names its mode beside the ids.

Plain Python + numpy; no rclpy.
"""
from __future__ import annotations

import math
import random

import numpy as np

from ..world.layout import generate_apartment, walls_grid
from . import instructions as instr
from .metrics import GRID_RESOLUTION_M, ROBOT_RADIUS_M, EpisodeLimitsConfig
from .spec import ROUND_DIGITS, EpisodeError, EpisodeSpec

MODES = ("seek-follow", "follow")
DEFAULT_MODE = "seek-follow"
FOLLOW_START_RANGE_M = (1.5, 3.0)   # the spec: target in view at 1.5-3 m
FOLLOW_START_TRIES = 400            # sampled starts before the episode is refused
PERSON_CLEARANCE_M = 1.0            # no other person this close to the start


def check_mode(mode: str) -> str:
    if mode not in MODES:
        raise ValueError(f"mode {mode!r} unknown: use one of {MODES}")
    return mode


def limits_for(mode: str, limits: EpisodeLimitsConfig | None = None) -> EpisodeLimitsConfig:
    """The episode limits of ``mode`` (follow-only sets EpisodeLimitsConfig.follow_only)."""
    check_mode(mode)
    base = limits or EpisodeLimitsConfig()
    return EpisodeLimitsConfig(seek_budget=base.seek_budget, follow_steps=base.follow_steps,
                               lost_steps=base.lost_steps, follow_only=mode == "follow")


def follow_variant(spec: EpisodeSpec) -> EpisodeSpec:
    """The follow-only twin of ``spec``: robot 1.5-3 m from the target's start, free space,
    line of sight past the walls, facing the target; follow-only instruction."""
    apt = generate_apartment(spec.scene_seed)
    grid = apt.occupancy(resolution=GRID_RESOLUTION_M, inflate=ROBOT_RADIUS_M)
    walls = walls_grid(apt)
    target = np.asarray(spec.people[0].route[0], dtype=float)
    others = np.asarray([p.route[0] for p in spec.people[1:]], dtype=float).reshape(-1, 2)
    rng = np.random.default_rng([spec.seed, 7])
    lo, hi = FOLLOW_START_RANGE_M
    for _ in range(FOLLOW_START_TRIES):
        r = float(rng.uniform(lo, hi))
        a = float(rng.uniform(-math.pi, math.pi))
        xy = target + r * np.array([math.cos(a), math.sin(a)])
        if not grid.is_free(float(xy[0]), float(xy[1])) or not walls.line_of_sight(tuple(xy), tuple(target)):
            continue
        if len(others) and np.min(np.hypot(*(others - xy).T)) < PERSON_CLEARANCE_M:
            continue
        yaw = math.atan2(target[1] - xy[1], target[0] - xy[0])
        d = spec.to_dict()
        d["robot_start"] = [round(float(xy[0]), ROUND_DIGITS), round(float(xy[1]), ROUND_DIGITS),
                            round(yaw, ROUND_DIGITS)]
        d["instruction"] = instr.make_follow_instruction(random.Random(spec.seed), spec.split, spec.description)
        return EpisodeSpec.from_dict(d)
    raise EpisodeError(f"{spec.episode_id}: no follow-only start within {lo}-{hi} m of the target "
                       f"in {FOLLOW_START_TRIES} tries")


def specs_for(mode: str, specs: list) -> list:
    """The episodes of ``mode`` (seek-follow: as they are)."""
    check_mode(mode)
    return [follow_variant(s) for s in specs] if mode == "follow" else list(specs)
