"""Sonotwin from Python.

- ``sonotwin.make(scenario, subjects=None, seed=None)``: the twin as a ``gymnasium.Env``.
- ``sonotwin.make_vec(scenario, num_envs, ...)``: N twins stepped together in Rust threads.
- ``sonotwin.evaluate(scenario, policy, ...)``: a scenario's campaign with a Python policy,
  giving the results ``sonotwin run`` gives.
- ``sonotwin.ScriptedExpert(scenario)``: the scripted expert as a Python policy.
- ``sonotwin.label_motions(scenario, poses)``: behaviour-cloning labels of recorded poses, as
  the loop's calibration labels them.

Trial ``i`` of campaign seed ``s`` is the same trial everywhere: ``sonotwin run --seed s``,
``evaluate(..., seed=s)``, ``env.reset(seed=s, options={"trial": i})``.
"""

import gymnasium

from ._native import ACTION_COUNT, GOAL_BONUS, STOP_PENALTY, __version__, label_motions
from .actions import AXES, BINS, STOP, action, describe
from .env import SonotwinEnv, make
from .policy import ScriptedExpert, evaluate
from .vector import SonotwinVectorEnv, make_vec

#: ``gymnasium.make("sonotwin/Twin-v0", scenario=..., subjects=..., seed=...)``.
ENV_ID = "sonotwin/Twin-v0"
if ENV_ID not in gymnasium.registry:
    gymnasium.register(id=ENV_ID, entry_point="sonotwin.env:SonotwinEnv")

__all__ = [
    "ENV_ID",
    "ACTION_COUNT",
    "AXES",
    "BINS",
    "GOAL_BONUS",
    "STOP",
    "STOP_PENALTY",
    "ScriptedExpert",
    "SonotwinEnv",
    "SonotwinVectorEnv",
    "__version__",
    "action",
    "describe",
    "evaluate",
    "label_motions",
    "make",
    "make_vec",
]
