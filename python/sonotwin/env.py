"""The twin as a ``gymnasium.Env``: one episode is one trial of a scenario."""

import os

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from . import _native
from .observation import observation_space, split


class SonotwinEnv(gym.Env):
    """One trial of ``scenario`` per episode, run by the same closed loop as ``sonotwin run``
    (hybrid force/position control and the safety monitor between decisions).

    Observation: see :func:`sonotwin.observation.observation_space`.
    Action: ``Discrete(31)``: 0 stops (the active goal is reached), ``1 + 5 * axis + bin``
    moves (:func:`sonotwin.action`).

    Reward (**privileged**: it reads the twin's ground truth, which no real probe has): the drop
    in the active goal's distance in tolerances since the last decision; ``GOAL_BONUS`` for each
    goal the judge accepts; ``-STOP_PENALTY`` for a stop it rejects (the trial ends there) and
    for a safety stop.

    ``terminated``: the last goal accepted, a rejected stop, a safety stop or a port failure.
    ``truncated``: the scenario's step or time budget. ``info`` carries the ground truth
    (``goal_distance``, ``goal_reached``, ``true_tcp_pose`` and ``goal_tcp_pose`` as
    ``[x, y, z, qx, qy, qz, qw]`` in the arm's base frame), the safety events since the last
    decision, the trial's seeds and subject, and at the end ``end`` and the trial's ``record``.

    ``reset(seed=s)`` starts trial 0 of campaign seed ``s`` (``options={"trial": i}``: trial
    ``i``); ``reset()`` the next trial. Trial ``i`` of seed ``s`` is trial ``i`` of
    ``sonotwin run --seed s``, bit for bit.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, scenario, subjects=None, seed=None, render_mode=None):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode {render_mode!r}: expected one of {self.metadata['render_modes']}")
        if isinstance(subjects, str):
            subjects = [subjects]
        self._native = _native.Env(os.fspath(scenario), subjects, seed)
        self.render_mode = render_mode
        # The frame size is the imager's: read it off the first decision of trial 0.
        raw = self._native.reset(self._native.campaign_seed, 0)
        self._shape = (raw["height"], raw["width"])
        self._native.close()
        self.observation_space = observation_space(*self._shape, raw["goal_count"])
        self.action_space = spaces.Discrete(_native.ACTION_COUNT)
        self.goal_names = list(self._native.goal_names)
        self._last_image = None

    @property
    def campaign_seed(self):
        return self._native.campaign_seed

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        trial = None
        if options and "trial" in options:
            trial = int(options["trial"])
        raw = self._native.reset(seed, trial)
        obs, info = split(raw, self._shape)
        self._last_image = obs["image"]
        return obs, info

    def step(self, action):
        raw, reward, terminated, truncated = self._native.step(int(action))
        obs, info = split(raw, self._shape)
        self._last_image = obs["image"]
        return obs, float(reward), bool(terminated), bool(truncated), info

    def render(self):
        if self.render_mode != "rgb_array" or self._last_image is None:
            return None
        return np.repeat(self._last_image[:, :, None], 3, axis=2)

    def close(self):
        self._native.close()
        super().close()


def make(scenario="scenarios/carotid.toml", subjects=None, seed=None, render_mode=None):
    """The twin of ``scenario`` as a Gymnasium environment (see :class:`SonotwinEnv`).

    ``subjects``: ``"train"``, ``"test"``, ``"all"``, ``"generated:SEED:COUNT"`` or a list of
    names, in place of the scenario's; ``seed``: the campaign seed (default: the scenario's).
    """
    return SonotwinEnv(scenario, subjects=subjects, seed=seed, render_mode=render_mode)
