"""Tests of the Python package against the real twin (run by scripts/test_python.sh, which
builds and installs the package first; SONOTWIN_BIN names the CLI built from the same tree)."""

import json
import os
import pathlib
import subprocess
import sys
import tempfile
import unittest
import warnings

import gymnasium as gym
import numpy as np
from gymnasium.utils.env_checker import check_env

import sonotwin

REPO = pathlib.Path(__file__).resolve().parents[2]
CAROTID = REPO / "scenarios" / "carotid.toml"
SEED = 11


def run_cli(*args):
    """`sonotwin run` of the same tree, its --out file read back."""
    binary = os.environ.get("SONOTWIN_BIN", str(REPO / "target" / "debug" / "sonotwin"))
    with tempfile.TemporaryDirectory() as d:
        out = pathlib.Path(d) / "results.json"
        subprocess.run([binary, "run", *map(str, args), "--out", str(out)], check=True, capture_output=True, cwd=REPO)
        return json.loads(out.read_text())


def episode(env, policy, seed=None, trial=None):
    """One episode with `policy(obs, info)`: every observation, the rewards, the last info."""
    options = None if trial is None else {"trial": trial}
    obs, info = env.reset(seed=seed, options=options)
    if hasattr(policy, "reset"):
        policy.reset(info)
    seen, rewards = [obs], []
    while True:
        obs, reward, terminated, truncated, info = env.step(policy(obs, info))
        seen.append(obs)
        rewards.append(reward)
        if terminated or truncated:
            return seen, rewards, info, terminated, truncated


class SeededWalk:
    """A pure-Python policy: seeded random moves, then a stop after `moves` decisions."""

    wants_info = True

    def __init__(self, moves=25):
        self.moves = moves

    def reset(self, info):
        self.rng = np.random.default_rng(info["policy_seed"])
        self.n = 0

    def __call__(self, obs, info):
        self.n += 1
        if self.n > self.moves:
            return sonotwin.STOP
        return int(self.rng.integers(1, sonotwin.ACTION_COUNT))


class GymnasiumChecker(unittest.TestCase):
    def test_check_env_passes_with_no_warning(self):
        # Every checker warning is an error here; the render check needs the registered spec.
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            env = gym.make(sonotwin.ENV_ID, scenario=str(CAROTID), seed=SEED, render_mode="rgb_array")
            check_env(env.unwrapped)
            env.reset(seed=SEED)
            frame = env.render()
            env.close()
            direct = sonotwin.make(CAROTID, seed=SEED)
            check_env(direct, skip_render_check=True)
            direct.close()
        self.assertEqual(frame.ndim, 3)
        self.assertEqual(frame.shape[2], 3)

    def test_spaces_are_the_documented_ones(self):
        env = sonotwin.make(CAROTID)
        self.assertEqual(env.action_space, gym.spaces.Discrete(31))
        obs, info = env.reset(seed=SEED)
        self.assertIn(obs, env.observation_space)
        self.assertEqual(obs["image"].dtype, np.uint8)
        self.assertEqual(obs["image"].ndim, 2)
        self.assertGreater(int(obs["image"].max()), 0, "the frame is blank")
        self.assertEqual(int(obs["goal"]), 0)
        for key in ("goal_distance", "goal_reached", "true_tcp_pose", "goal_tcp_pose", "policy_seed", "subject"):
            self.assertIn(key, info)
        self.assertEqual(sonotwin.describe(sonotwin.action("rz", 2)), ("rz", 2))
        env.close()


class Determinism(unittest.TestCase):
    def test_reset_with_one_seed_twice_gives_every_observation_again(self):
        env = sonotwin.make(CAROTID)
        runs = [episode(env, SeededWalk(40), seed=SEED) for _ in range(2)]
        (obs_a, rew_a, info_a, *_), (obs_b, rew_b, info_b, *_) = runs
        self.assertEqual(len(obs_a), len(obs_b))
        for i, (a, b) in enumerate(zip(obs_a, obs_b)):
            for k in a:
                np.testing.assert_array_equal(a[k], b[k], err_msg=f"observation {i}, {k!r}")
        self.assertEqual(rew_a, rew_b)
        self.assertEqual(info_a["record"], info_b["record"])
        # And a different seed is a different trial (the check can fail).
        other = episode(env, SeededWalk(40), seed=SEED + 1)[0]
        self.assertFalse(all(np.array_equal(a["image"], b["image"]) for a, b in zip(obs_a, other)))
        env.close()


class SameRecordsAsRust(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.rust = run_cli(CAROTID, "--trials", 3, "--seed", SEED, "--threads", 1)

    def test_evaluate_with_the_expert_gives_the_records_of_sonotwin_run(self):
        py = sonotwin.evaluate(CAROTID, sonotwin.ScriptedExpert(CAROTID), trials=3, seed=SEED, quiet=True)
        self.assertEqual(len(py["trials"]), 3)
        for a, b in zip(py["trials"], self.rust["trials"]):
            self.assertEqual(a, b, f"trial {a['trial']}")
        for key in set(self.rust) - {"wall_time_s"}:
            self.assertEqual(py[key], self.rust[key], key)
        # The expert reaches goals here, so equal records are not two empty runs.
        self.assertTrue(all(g["reached"] for t in py["trials"] for g in t["goals"]))

    def test_an_env_episode_is_the_campaign_trial(self):
        env = sonotwin.make(CAROTID)
        _, rewards, info, terminated, _ = episode(env, sonotwin.ScriptedExpert(CAROTID), seed=SEED, trial=1)
        self.assertTrue(terminated)
        self.assertEqual(info["end"], {"kind": "completed"})
        self.assertEqual(info["record"], self.rust["trials"][1])
        self.assertAlmostEqual(sum(r for r in rewards if r >= sonotwin.GOAL_BONUS), 2 * sonotwin.GOAL_BONUS, delta=2.0)
        env.close()

    def test_a_python_policy_gives_the_same_records_through_evaluate_and_the_env(self):
        py = sonotwin.evaluate(CAROTID, SeededWalk(25), trials=2, seed=SEED, quiet=True)
        env = sonotwin.make(CAROTID)
        for trial in range(2):
            _, rewards, info, terminated, _ = episode(env, SeededWalk(25), seed=SEED, trial=trial)
            self.assertEqual(info["record"], py["trials"][trial], f"trial {trial}")
            # A random walk's stop is rejected: the trial ends there with the penalty.
            self.assertTrue(terminated)
            self.assertEqual(info["end"]["kind"], "premature_stop")
            self.assertEqual(rewards[-1], -sonotwin.STOP_PENALTY)
        env.close()


class SafetyEvents(unittest.TestCase):
    def test_every_safety_event_reaches_info_and_a_safety_stop_ends_the_episode(self):
        scenario = REPO / "scenarios" / "safety_ft.toml"  # F/T faults: seed 3's trial 0 ends in a stop
        env = sonotwin.make(scenario, seed=3)
        expert = sonotwin.ScriptedExpert(scenario)
        obs, info = env.reset(seed=3)
        expert.reset(info)
        seen = list(info["safety_events"])
        while True:
            obs, reward, terminated, truncated, info = env.step(expert(obs, info))
            seen.extend(info["safety_events"])
            if terminated or truncated:
                break
        env.close()
        self.assertTrue(terminated)
        self.assertEqual(info["end"]["kind"], "safety_stop")
        self.assertEqual(reward, -sonotwin.STOP_PENALTY)
        self.assertEqual(seen, info["record"]["outcome"]["safety_events"])
        self.assertIn(info["end"]["rule"], [e["rule"] for e in info["safety_events"]])


class Vector(unittest.TestCase):
    def test_vector_env_runs_the_campaign_trials_in_order(self):
        n = 3
        envs = sonotwin.make_vec(CAROTID, num_envs=n)
        experts = [sonotwin.ScriptedExpert(CAROTID) for _ in range(n)]
        obs, infos = envs.reset(seed=SEED)
        self.assertEqual(list(infos["trial"]), [0, 1, 2])
        for i, e in enumerate(experts):
            e.reset({"policy_seed": int(infos["policy_seed"][i])})
        records = {}
        single = lambda batch, i: {k: batch[k][i] for k in batch}
        for _ in range(5000):
            actions = [experts[i](single(obs, i), single(infos, i)) for i in range(n)]
            obs, rewards, term, trunc, infos = envs.step(actions)
            for i in range(n):
                if term[i] or trunc[i]:
                    records.setdefault(int(infos["trial"][i]), infos["record"][i])
                elif infos["step"][i] == 0:  # autoreset: a new trial starts
                    experts[i].reset({"policy_seed": int(infos["policy_seed"][i])})
            if len(records) >= n:
                break
        envs.close()
        rust = run_cli(CAROTID, "--trials", n, "--seed", SEED)
        for t in range(n):
            self.assertEqual(records[t], rust["trials"][t], f"trial {t}")


class Examples(unittest.TestCase):
    def test_label_motions_labels_a_commanded_motion_with_its_action(self):
        env = sonotwin.make(CAROTID)
        obs, info = env.reset(seed=SEED)
        poses = [info["true_tcp_pose"]]
        for _ in range(6):
            obs, _, _, _, info = env.step(sonotwin.action("y", 2))
            poses.append(info["true_tcp_pose"])
        env.close()
        actions, motions = sonotwin.label_motions(str(CAROTID), [poses[1], poses[-1]])
        self.assertEqual(len(actions), 1)
        axis, bin_ = sonotwin.describe(actions[0])
        self.assertEqual(axis, "y", motions[0])
        self.assertGreater(bin_, 0)
        self.assertGreater(motions[0][1], 0.0)

    def test_the_reinforce_example_runs_and_saves_its_weights(self):
        with tempfile.TemporaryDirectory() as d:
            out = pathlib.Path(d) / "w.npz"
            run = subprocess.run(
                [sys.executable, str(REPO / "python" / "examples" / "reinforce.py"),
                 "--scenario", str(CAROTID), "--iterations", "2", "--horizon", "8", "--out", str(out)],
                capture_output=True, text=True, cwd=REPO)
            self.assertEqual(run.returncode, 0, run.stderr)
            weights = np.load(out)["weights"]
        self.assertEqual(weights.shape[1], sonotwin.ACTION_COUNT)
        self.assertTrue(np.isfinite(weights).all())
        self.assertEqual(len([l for l in run.stdout.splitlines() if l.strip()[:1].isdigit()]), 2)


class BadInput(unittest.TestCase):
    def test_bad_actions_and_calls_are_refused_with_the_reason(self):
        env = sonotwin.make(CAROTID)
        with self.assertRaisesRegex(RuntimeError, "call reset"):
            env.step(1)
        env.reset(seed=SEED)
        for bad in (31, -1):
            with self.assertRaisesRegex(ValueError, f"action {bad}: expected an integer in 0..31"):
                env.step(bad)
        env.step(sonotwin.action("x", 1))  # the trial is still running after a refusal
        env.close()

    def test_bad_scenarios_name_the_file_or_field(self):
        with self.assertRaisesRegex(ValueError, "no_such.toml"):
            sonotwin.make(REPO / "scenarios" / "no_such.toml")
        with self.assertRaisesRegex(ValueError, "in-process twin only"):
            sonotwin.make(REPO / "scenarios" / "carotid_rm65.toml")
        with self.assertRaisesRegex(ValueError, 'subject "nobody"'):
            sonotwin.make(CAROTID, subjects=["nobody"])

    def test_an_exception_in_the_policy_stops_evaluate_and_is_raised(self):
        calls = []

        def broken(obs):
            calls.append(1)
            if len(calls) == 3:
                raise KeyError("policy bug")
            return sonotwin.action("y", 1)

        with self.assertRaisesRegex(KeyError, "policy bug"):
            sonotwin.evaluate(CAROTID, broken, trials=4, seed=SEED, quiet=True)
        self.assertEqual(len(calls), 3, "no trial ran after the exception")


if __name__ == "__main__":
    unittest.main()
