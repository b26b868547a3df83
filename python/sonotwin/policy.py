"""Python policies in a scenario's campaign, and the scripted expert as one."""

import os

from . import _native
from .observation import split


class ScriptedExpert:
    """The scripted expert of ``scenario`` (its ``[policy]`` where that is the expert), the same
    Rust policy ``sonotwin run`` uses, as a Python policy. It steers on the twin's ground truth
    (``info``), so it reads no images: ``evaluate`` renders none for it, as the Rust loop does."""

    wants_info = True
    wants_images = False

    def __init__(self, scenario):
        self._native = _native.ScriptedExpert(os.fspath(scenario))

    def reset(self, info):
        self._native.reset(int(info["policy_seed"]))

    def __call__(self, obs, info):
        return self._native.decide(
            int(obs["goal"]),
            int(info["goal_count"]),
            float(info["goal_distance"]),
            bool(info["goal_reached"]),
            info["true_tcp_pose"],
            info["goal_tcp_pose"],
        )


class _Driver:
    """What the native campaign calls: ``reset(info)`` per trial, ``decide(raw)`` per decision."""

    def __init__(self, policy):
        self.policy = policy
        self.wants_info = bool(getattr(policy, "wants_info", False))
        self._reset = getattr(policy, "reset", None)
        self.shape = (0, 0)

    def reset(self, info):
        if callable(self._reset):
            self._reset(info)

    def decide(self, raw):
        obs, info = split(raw, self.shape)
        a = self.policy(obs, info) if self.wants_info else self.policy(obs)
        return int(a)


def evaluate(scenario, policy, trials=None, seed=None, subjects=None, quiet=False):
    """Runs ``scenario``'s campaign with ``policy`` deciding, and returns the results as the
    dict ``sonotwin run --out`` writes (the same trials, seeds, loop, judge and summaries);
    prints the same tables unless ``quiet``.

    ``policy(obs) -> action`` gets the environment's observation (:class:`SonotwinEnv`); with
    ``policy.wants_info = True`` it is called as ``policy(obs, info)`` with the ground truth;
    ``policy.reset(info)``, where present, is called at each trial's start with its seeds;
    ``policy.wants_images = False`` skips rendering (``obs["image"]`` is then empty). Trials
    run one after another on this thread; an exception in the policy (Ctrl-C included) stops
    the campaign and is raised here.
    """
    driver = _Driver(policy)
    if isinstance(subjects, str):
        subjects = [subjects]
    results, tables = _native.evaluate(
        os.fspath(scenario),
        driver,
        trials,
        seed,
        subjects,
        bool(getattr(policy, "wants_images", True)),
    )
    if not quiet:
        print(tables)
    return results
