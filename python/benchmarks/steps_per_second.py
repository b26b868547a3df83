"""Decisions per second of the Python interfaces next to the Rust loop's, on the same trials.

    .venv/bin/python python/benchmarks/steps_per_second.py [--trials 4] [--envs 2] [--json F]

Every row runs trials 0..N-1 of the scenario (the scripted expert deciding, so every row takes
the same decisions) and divides the decisions by the wall time of the trials alone; the
vector environment runs as many decisions, over its environments' trials, resets included. "images":
the loop renders a B-mode frame at every decision (a policy that looks); the Rust loop's
expert looks at none, so it is timed both ways (`[episode] capture_images = "always"`). Per
core: the rate over the cores the row keeps busy (one, or one per environment up to the
machine's). Prints a table; `--json` writes the figures.
"""

import argparse
import json
import os
import pathlib
import re
import subprocess
import tempfile
import time

import sonotwin

REPO = pathlib.Path(__file__).resolve().parents[2]


def rust_loop(binary, scenario, trials, seed):
    with tempfile.TemporaryDirectory() as d:
        out = pathlib.Path(d) / "r.json"
        subprocess.run([binary, "run", str(scenario), "--trials", str(trials), "--seed", str(seed),
                        "--threads", "1", "--out", str(out)], check=True, capture_output=True, cwd=REPO)
        r = json.loads(out.read_text())
    steps = sum(t["outcome"]["steps"] for t in r["trials"])
    return steps, r["wall_time_s"]


def env_single(scenario, trials, seed):
    env = sonotwin.make(scenario, seed=seed)
    expert = sonotwin.ScriptedExpert(scenario)
    steps, t0 = 0, time.perf_counter()
    for trial in range(trials):
        obs, info = env.reset(seed=seed, options={"trial": trial})
        expert.reset(info)
        done = False
        while not done:
            obs, _, term, trunc, info = env.step(expert(obs, info))
            steps += 1
            done = term or trunc
    wall = time.perf_counter() - t0
    env.close()
    return steps, wall


def env_vector(scenario, target_steps, seed, n):
    """`n` environments stepped together until they have taken `target_steps` decisions (an
    autoreset step takes none: it starts the environment's next trial)."""
    envs = sonotwin.make_vec(scenario, num_envs=n, seed=seed)
    experts = [sonotwin.ScriptedExpert(scenario) for _ in range(n)]
    one = lambda batch, i: {k: batch[k][i] for k in batch}
    t0 = time.perf_counter()
    obs, infos = envs.reset(seed=seed)
    for i, e in enumerate(experts):
        e.reset({"policy_seed": int(infos["policy_seed"][i])})
    steps, resetting = 0, [False] * n
    while steps < target_steps:
        actions = [experts[i](one(obs, i), one(infos, i)) for i in range(n)]
        obs, _, term, trunc, infos = envs.step(actions)
        for i in range(n):
            if resetting[i]:
                experts[i].reset({"policy_seed": int(infos["policy_seed"][i])})
            else:
                steps += 1
            resetting[i] = bool(term[i] or trunc[i])
    wall = time.perf_counter() - t0
    envs.close()
    return steps, wall


def evaluate(scenario, trials, seed, images):
    expert = sonotwin.ScriptedExpert(scenario)
    expert.wants_images = images
    t0 = time.perf_counter()
    r = sonotwin.evaluate(scenario, expert, trials=trials, seed=seed, quiet=True)
    wall = time.perf_counter() - t0
    return sum(t["outcome"]["steps"] for t in r["trials"]), wall


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", default=str(REPO / "scenarios" / "carotid.toml"))
    p.add_argument("--trials", type=int, default=4)
    p.add_argument("--envs", type=int, default=2)
    p.add_argument("--seed", type=int, default=11)
    p.add_argument("--bin", default=os.environ.get("SONOTWIN_BIN", str(REPO / "target" / "debug" / "sonotwin")))
    p.add_argument("--json")
    a = p.parse_args()
    scenario = pathlib.Path(a.scenario)
    # The same scenario with a frame at every decision, for the Rust loop's "images" row.
    text = scenario.read_text()
    text = re.sub(r"^\[episode\]\s*$", '[episode]\ncapture_images = "always"', text, count=1, flags=re.M)
    images = scenario.parent / f"_tmp_bench_images_{os.getpid()}.toml"
    images.write_text(text)
    cores = os.cpu_count() or 1
    try:
        single = env_single(scenario, a.trials, a.seed)
        rows = [
            ("rust loop (sonotwin run), images", *rust_loop(a.bin, images, a.trials, a.seed), 1),
            ("rust loop (sonotwin run), no images", *rust_loop(a.bin, scenario, a.trials, a.seed), 1),
            ("python env.step, images", *single, 1),
            (f"python vector env x{a.envs}, images", *env_vector(scenario, single[0], a.seed, a.envs), min(a.envs, cores)),
            ("python evaluate(), images", *evaluate(scenario, a.trials, a.seed, True), 1),
            ("python evaluate(), no images", *evaluate(scenario, a.trials, a.seed, False), 1),
        ]
    finally:
        images.unlink()
    base = rows[0][1] / rows[0][2]
    print(f"{a.trials} trials of {scenario.name}, seed {a.seed}, {cores} cores")
    print(f"{'interface':<40} {'steps':>7} {'wall s':>8} {'steps/s':>9} {'per core':>9} {'vs rust+images':>15}")
    out = []
    for name, steps, wall, used in rows:
        rate = steps / wall
        print(f"{name:<40} {steps:>7} {wall:>8.2f} {rate:>9.0f} {rate / used:>9.0f} {rate / base:>14.2f}x")
        out.append({"interface": name, "steps": steps, "wall_s": wall, "steps_per_s": rate,
                    "cores": used, "steps_per_s_per_core": rate / used})
    if a.json:
        pathlib.Path(a.json).write_text(json.dumps({"trials": a.trials, "cores": cores, "rows": out}, indent=2))


if __name__ == "__main__":
    main()
