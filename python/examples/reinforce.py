"""REINFORCE on the vectorised twin: a linear softmax policy over the 31 actions, trained on
the privileged progress reward (numpy only, CPU, minutes).

    .venv/bin/python python/examples/reinforce.py [--envs 2] [--iterations 30] [--horizon 64]

Each iteration steps every environment `--horizon` decisions (episodes run on across
iterations and autoreset when they end), computes discounted reward-to-go within the rollout,
subtracts its mean, and takes one gradient step on the log-likelihood of the actions taken.
Features: the newest frame box-averaged to 8 x 8, the measured motion, the normal force and the
active goal (one-hot). It prints the mean reward per decision and the stops per iteration, and
saves the weights (`--out`, .npz). A demonstration of the loop, not a tuned agent.
"""

import argparse
import pathlib

import numpy as np

import sonotwin

REPO = pathlib.Path(__file__).resolve().parents[2]


def features(obs, goal_count):
    """[n, d] features of a batch of observations."""
    img = obs["image"].astype(np.float32) / 255.0
    n, h, w = img.shape
    small = img[:, : h - h % 8, : w - w % 8].reshape(n, 8, h // 8, 8, w // 8).mean(axis=(2, 4)).reshape(n, 64)
    motion = obs["motion"] * np.array([100, 100, 100, 10, 10, 10], dtype=np.float32)  # cm, 0.1 rad
    force = obs["force"] / 10.0
    goal = np.eye(goal_count, dtype=np.float32)[obs["goal"]]
    return np.concatenate([small, motion, force, goal, np.ones((n, 1), np.float32)], axis=1)


def softmax(z):
    z = z - z.max(axis=1, keepdims=True)
    e = np.exp(z)
    return e / e.sum(axis=1, keepdims=True)


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", default=str(REPO / "scenarios" / "carotid.toml"))
    p.add_argument("--envs", type=int, default=2)
    p.add_argument("--iterations", type=int, default=30)
    p.add_argument("--horizon", type=int, default=64)
    p.add_argument("--lr", type=float, default=0.05)
    p.add_argument("--gamma", type=float, default=0.97)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="reinforce_policy.npz")
    a = p.parse_args()

    envs = sonotwin.make_vec(a.scenario, num_envs=a.envs, seed=a.seed)
    goal_count = envs.single_observation_space["goal"].n
    rng = np.random.default_rng(a.seed)
    obs, _ = envs.reset(seed=a.seed)
    d = features(obs, goal_count).shape[1]
    weights = np.zeros((d, sonotwin.ACTION_COUNT), dtype=np.float64)
    # A policy that stops at random ends most episodes at once: start it unlikely.
    weights[-1, sonotwin.STOP] = -3.0
    resetting = np.zeros(a.envs, dtype=bool)
    print(f"{'iter':>4} {'reward/decision':>16} {'stops':>6} {'goals':>6}")
    for it in range(a.iterations):
        feats, acts, rews, live = [], [], [], []
        stops = goals = 0
        for _ in range(a.horizon):
            phi = features(obs, goal_count)
            probs = softmax(phi @ weights)
            action = np.array([rng.choice(sonotwin.ACTION_COUNT, p=pr) for pr in probs])
            obs, reward, term, trunc, _ = envs.step(action)
            feats.append(phi)
            acts.append(action)
            rews.append(reward)
            live.append(~resetting)  # an autoreset step's action is ignored: not learned from
            stops += int(np.sum((action == sonotwin.STOP) & ~resetting))
            goals += int(np.sum(reward >= sonotwin.GOAL_BONUS))
            resetting = term | trunc
        rews = np.array(rews)
        returns = np.zeros_like(rews)
        g = np.zeros(a.envs)
        for t in reversed(range(a.horizon)):
            g = rews[t] + a.gamma * g * live[t]
            returns[t] = g
        mask = np.array(live)
        adv = returns - returns[mask].mean()
        grad = np.zeros_like(weights)
        for phi, act, ad, m in zip(feats, acts, adv, mask):
            probs = softmax(phi @ weights)
            onehot = np.eye(sonotwin.ACTION_COUNT)[act]
            grad += phi.T @ ((onehot - probs) * (ad * m)[:, None])
        weights += a.lr * grad / max(1, mask.sum())
        print(f"{it:>4} {rews[mask].mean():>16.3f} {stops:>6} {goals:>6}")
    envs.close()
    np.savez(a.out, weights=weights)
    print(f"weights: {a.out}")


if __name__ == "__main__":
    main()
