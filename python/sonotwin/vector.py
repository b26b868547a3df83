"""N twins stepped together: ``gymnasium.vector.VectorEnv`` over native environments whose
trials run on their own Rust threads, all stepped in one call with the GIL released."""

import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space, concatenate, create_empty_array

from . import _native
from .env import SonotwinEnv
from .observation import split


#: Info entries kept whole, one object per environment (a trial's record and end reason).
_WHOLE_KEYS = ("record", "end")


def _batchable(info):
    """``info`` with the 64-bit seeds (keys ending in ``seed``) as ``np.uint64``: Gymnasium
    batches a Python int as int64, and half of all seeds overflow that."""
    return {
        k: np.uint64(v) if k.endswith("seed") and isinstance(v, int) else v
        for k, v in info.items()
        if k not in _WHOLE_KEYS
    }


class SonotwinVectorEnv(VectorEnv):
    """``num_envs`` copies of :class:`sonotwin.SonotwinEnv`, autoreset on the next step
    (Gymnasium's ``NEXT_STEP`` mode: the step after an episode ends resets that environment
    and ignores its action).

    ``reset(seed=s)`` gives environment ``i`` trial ``i`` of campaign seed ``s``, and each of its
    later episodes the trial ``num_envs`` further on: together they run the campaign's trials
    0, 1, 2, ... in order, each the same trial as ``sonotwin run --seed s`` runs.
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(self, scenario, num_envs, subjects=None, seed=None):
        if int(num_envs) < 1:
            raise ValueError(f"num_envs {num_envs!r}: expected at least 1")
        self.num_envs = int(num_envs)
        self.envs = [SonotwinEnv(scenario, subjects=subjects, seed=seed) for _ in range(self.num_envs)]
        first = self.envs[0]
        self._shape = first._shape
        self.single_observation_space = first.observation_space
        self.single_action_space = first.action_space
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._trials = [None] * self.num_envs
        self._done = np.zeros(self.num_envs, dtype=bool)
        self.render_mode = None

    def _add_whole(self, infos, info, i):
        """Gymnasium's vector info, with the record and end reason as objects, not split."""
        infos = self._add_info(infos, _batchable(info), i)
        for k in _WHOLE_KEYS:
            if k in info:
                if k not in infos:
                    infos[k] = np.full(self.num_envs, None, dtype=object)
                    infos["_" + k] = np.zeros(self.num_envs, dtype=bool)
                infos[k][i] = info[k]
                infos["_" + k][i] = True
        return infos

    def _stack(self, observations):
        out = create_empty_array(self.single_observation_space, self.num_envs)
        return concatenate(self.single_observation_space, observations, out)

    def _reset_one(self, i, seed=None):
        native = self.envs[i]._native
        if seed is not None:
            raw = native.reset(seed, i)
        else:
            raw = native.reset(None, self._trials[i] + self.num_envs)
        obs, info = split(raw, self._shape)
        self._trials[i] = info["trial"]
        return obs, info

    def reset(self, *, seed=None, options=None):
        if seed is None:
            seed = self.envs[0].campaign_seed
        if isinstance(seed, (list, tuple)):
            raise ValueError("seed: expected one campaign seed (environment i runs its trial i)")
        super().reset(seed=seed)
        observations, infos = [], {}
        for i in range(self.num_envs):
            obs, info = self._reset_one(i, seed=seed)
            observations.append(obs)
            infos = self._add_whole(infos, info, i)
        self._done[:] = False
        return self._stack(observations), infos

    def step(self, actions):
        actions = np.asarray(actions)
        live = [i for i in range(self.num_envs) if not self._done[i]]
        results = {}
        if live:
            stepped = _native.step_many([self.envs[i]._native for i in live], [int(actions[i]) for i in live])
            results = dict(zip(live, stepped))
        observations = []
        rewards = np.zeros(self.num_envs, dtype=np.float64)
        terminations = np.zeros(self.num_envs, dtype=bool)
        truncations = np.zeros(self.num_envs, dtype=bool)
        infos = {}
        for i in range(self.num_envs):
            if self._done[i]:
                obs, info = self._reset_one(i)
                self._done[i] = False
            else:
                raw, reward, terminated, truncated = results[i]
                obs, info = split(raw, self._shape)
                rewards[i] = reward
                terminations[i] = terminated
                truncations[i] = truncated
                self._done[i] = terminated or truncated
            observations.append(obs)
            infos = self._add_whole(infos, info, i)
        return self._stack(observations), rewards, terminations, truncations, infos

    def close_extras(self, **kwargs):
        for env in self.envs:
            env.close()


def make_vec(scenario="scenarios/carotid.toml", num_envs=2, subjects=None, seed=None):
    """``num_envs`` twins of ``scenario`` stepped together (see :class:`SonotwinVectorEnv`)."""
    return SonotwinVectorEnv(scenario, num_envs, subjects=subjects, seed=seed)
