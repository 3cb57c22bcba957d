"""The episode step loop that every runner drives: bench, gen_data and the bridge node.

    episode = Episode(spec, image_size=(128, 128), limits=EpisodeLimitsConfig())
    result = run(episode, lambda frame: Action(*policy(frame)))

One control step k (task-and-metrics.md), in this order and no other:

1. observe: the world in state k is rendered, frame k (not rendered for an actor that
   needs no camera: rendering never changes the state);
2. act: the actor answers frame k with a command (v, omega);
3. ``world.step`` applies the command for one control period (0.1 s): state k + 1;
4. ``EpisodeEvaluator.update`` scores state k + 1 and says whether the episode ended.

``Episode`` holds the world and its evaluator and enforces the order: ``step`` refuses
a state that was not observed, and an observation is made once per state.  ``run`` is
the loop of the in-process runners (bench, gen_data); the bridge node drives the same
``Episode`` from its callbacks (observe when it publishes frame k, step on the command
that answers it), so the three cannot drift apart.  ``StepHook`` is what a runner
records per step: ``before_step`` sees state k with its frame and the command,
``after_step`` the scored state k + 1.

Named rollout, not episode: ``spec.py`` and ``episodes.py`` beside it hold the episode specs.
Plain Python; no rclpy.
"""
from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from .episodes import build_world
from .metrics import EpisodeEvaluator, EpisodeLimitsConfig

__all__ = ["Action", "Episode", "Step", "StepHook", "run"]


@dataclass(frozen=True)
class Action:
    """An actor's answer to one frame."""

    v: float                    # m/s; World.step clamps to the spec limits
    omega: float                # rad/s
    phase: str = "unknown"      # seek | follow | unknown: what the actor says it is doing
    info: Any = None            # what the actor's runner records with the step (gen_data: the teacher's label)


@dataclass(frozen=True)
class Step:
    """Step k as the hooks see it."""

    index: int                  # k: the state the frame shows, 0 at the episode's start
    frame: np.ndarray | None    # (H, W, 3) uint8 RGB of state k; None when the episode does not render
    action: Action              # the command applied in state k


class StepHook:
    """What a runner records per step; override either method (both do nothing here)."""

    def before_step(self, episode: Episode, step: Step) -> None:
        """State k, observed and answered; the world has not moved yet."""

    def after_step(self, episode: Episode, step: Step) -> None:
        """State k + 1, scored; ``episode.done`` says whether the episode ended there."""


class Episode:
    """One episode of ``spec`` in a fresh World, stepped in the order of the module docstring."""

    def __init__(self, spec, image_size: tuple[int, int] = (128, 128), limits: EpisodeLimitsConfig | None = None,
                 render: bool = True, hooks: Iterable[StepHook] = ()):
        self.spec = spec
        self.limits = limits or EpisodeLimitsConfig()
        self.render = bool(render)              # False: observe() returns None (actors without a camera)
        self.hooks: list[StepHook] = list(hooks)   # may be added to before the first step
        self.world = build_world(spec, image_size=tuple(image_size))
        self.evaluator = EpisodeEvaluator(spec, self.world, limits=self.limits)
        self.steps = 0                          # k: control steps taken so far
        self.done = False
        self._observed = False                  # state k observed (frame k made, or skipped)
        self._frame: np.ndarray | None = None

    @property
    def dt(self) -> float:
        """Control period [s]."""
        return float(self.world.dt)

    def observe(self) -> np.ndarray | None:
        """Frame k, (H, W, 3) uint8 RGB (None without rendering); the same array until ``step``."""
        if self.done:
            raise RuntimeError(f"episode {self.spec.episode_id!r} already ended")
        if not self._observed:
            self._frame = self.world.render() if self.render else None
            self._observed = True
        return self._frame

    def step(self, action: Action) -> bool:
        """Apply ``action`` to state k for one control period and score state k + 1; returns done."""
        if self.done:
            raise RuntimeError(f"episode {self.spec.episode_id!r} already ended")
        if not self._observed:
            raise RuntimeError(f"episode {self.spec.episode_id!r} step {self.steps}: observe() the state "
                               "before stepping it (the frame is what the command answers)")
        step = Step(self.steps, self._frame, action)
        for hook in self.hooks:
            hook.before_step(self, step)
        self.world.step(float(action.v), float(action.omega))
        self.steps += 1
        self._observed, self._frame = False, None
        self.done = bool(self.evaluator.update())
        for hook in self.hooks:
            hook.after_step(self, step)
        return self.done

    def result(self) -> dict:
        """The evaluator's per-episode result (metrics.TrajectoryEvaluator.result())."""
        return self.evaluator.result()

    def abort(self) -> None:
        """End the episode now (a fault, not the task): outcome aborted."""
        self.evaluator.evaluator.abort()
        self.done = True

    def close(self) -> None:
        """Free the renderer's GL context now (not at interpreter exit, when EGL is gone)."""
        self.world.close()


def run(episode: Episode, act: Callable[[np.ndarray | None], Action]) -> dict:
    """Step ``episode`` to its end with ``act(frame k) -> Action``; returns its result."""
    while not episode.done:
        episode.step(act(episode.observe()))
    return episode.result()
