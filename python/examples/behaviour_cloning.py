"""Behaviour cloning in PyTorch from a Sonotwin dataset, exported to TorchScript for the Rust
loop (`[policy] kind = "torchscript"`).

    target/debug/sonotwin dataset generate --out data/bc --subjects train --image-px 64
    python python/examples/behaviour_cloning.py --dataset data/bc --out-dir bc/
    target/debug/sonotwin run bc/carotid_bc.toml --trials 20

Needs `torch` (any recent version; not among the package's own dependencies). Reads the
documented dataset format (`worldmodel::data`) with numpy, labels every frame with the action
the loop would execute for the recorded motion to the next frame (`sonotwin.label_motions`,
the scenario's calibration) or with stop at a goal arrival, trains a small CNN on the `K` newest
frames, their motions and the active goal, prints held-out accuracy next to the majority-class
rate, traces the module with the documented interface (`worldmodel::torchscript`) and writes a
scenario that runs it.
"""

import argparse
import pathlib
import re
import tomllib

import numpy as np
import torch
from torch import nn

import sonotwin

REPO = pathlib.Path(__file__).resolve().parents[2]
MOTION_SCALE = (100.0, 100.0, 100.0, 10.0, 10.0, 10.0)  # cm and 0.1 rad: order one per step


class Policy(nn.Module):
    """forward(frames [B, K, P, P] in [0, 1], motions [B, K-1, 6], goal [B]) ->
    (axis logits [B, 6], bin logits [B, 5], stop logit [B])."""

    def __init__(self, context, goals):
        super().__init__()
        self.conv = nn.Sequential(
            nn.Conv2d(context, 16, 5, stride=2, padding=2), nn.ReLU(),
            nn.Conv2d(16, 32, 5, stride=2, padding=2), nn.ReLU(),
            nn.Conv2d(32, 32, 3, stride=2, padding=1), nn.ReLU(),
            nn.AdaptiveAvgPool2d(4), nn.Flatten(),
        )
        self.goal = nn.Embedding(goals, 16)
        self.trunk = nn.Sequential(nn.Linear(32 * 16 + 6 * (context - 1) + 16, 128), nn.ReLU())
        self.axis = nn.Linear(128, 6)
        self.bin = nn.Linear(128, 5)
        self.stop = nn.Linear(128, 1)
        self.register_buffer("motion_scale", torch.tensor(MOTION_SCALE))

    def forward(self, frames, motions, goal):
        h = torch.cat([self.conv(frames), (motions * self.motion_scale).flatten(1), self.goal(goal)], 1)
        h = self.trunk(h)
        return self.axis(h), self.bin(h), self.stop(h).squeeze(1)


def load(dataset, task, scenario, context):
    """Samples of every `task` trajectory: (frames [N,K,P,P] u8, motions [N,K-1,6], goal [N],
    action [N] (0 = stop), split [N] ("train" / "test"))."""
    root = pathlib.Path(dataset)
    manifest = tomllib.loads((root / "dataset.toml").read_text())
    out = {k: [] for k in ("frames", "motions", "goal", "action", "split")}
    for tid in manifest["trajectories"]:
        meta = tomllib.loads((root / tid / "meta.toml").read_text())
        if meta["group"] != task:
            continue
        frames = np.load(root / tid / "frames.npy")
        rows = np.genfromtxt(root / tid / "poses.csv", delimiter=",", names=True)
        poses = np.stack([rows[k] for k in ("x_m", "y_m", "z_m", "qx", "qy", "qz", "qw")], 1)
        actions, motions = sonotwin.label_motions(str(scenario), poses.tolist())
        motions = np.asarray(motions, dtype=np.float32)
        arrivals = sorted((a["frame"], a["goal"]) for a in meta.get("goal_arrivals", []))
        for f in range(len(frames) - 1):
            nxt = [(af, g) for af, g in arrivals if af >= f]
            if not nxt:
                break  # after the last arrival no goal is active
            goal = nxt[0][1]
            idx = [max(0, f - context + 1 + j) for j in range(context)]
            m = np.zeros((context - 1, 6), np.float32)
            for j in range(1, context):
                if idx[j] > idx[j - 1]:
                    m[j - 1] = motions[idx[j] - 1]
            out["frames"].append(frames[idx])
            out["motions"].append(m)
            out["goal"].append(goal)
            out["action"].append(sonotwin.STOP if nxt[0][0] == f else actions[f])
            out["split"].append(meta["split"])
    if not out["frames"]:
        raise SystemExit(f"{dataset}: no {task} trajectories with goal arrivals")
    return {k: np.asarray(v) for k, v in out.items()}


def heads_of(action):
    """(axis, bin, stop) targets of action indices (axis and bin are ignored for stops)."""
    moving = np.maximum(action - 1, 0)
    return moving // 5, moving % 5, (action == sonotwin.STOP).astype(np.float32)


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--dataset", required=True)
    p.add_argument("--scenario", default=str(REPO / "scenarios" / "carotid.toml"))
    p.add_argument("--task", default="carotid")
    p.add_argument("--context", type=int, default=4)
    p.add_argument("--epochs", type=int, default=8)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out-dir", default="bc")
    a = p.parse_args()
    torch.manual_seed(a.seed)
    data = load(a.dataset, a.task, a.scenario, a.context)
    image_px = data["frames"].shape[-1]
    goals = int(data["goal"].max()) + 1
    train = data["split"] == "train"
    test = ~train if (~train).any() else np.arange(len(train)) % 5 == 0
    if not (~train).any():
        train = ~test  # one split only: hold out every fifth sample
    tensors = lambda m: (
        torch.from_numpy(data["frames"][m].astype(np.float32) / 255.0),
        torch.from_numpy(data["motions"][m]),
        torch.from_numpy(data["goal"][m].astype(np.int64)),
        *(torch.from_numpy(h) for h in heads_of(data["action"][m])),
    )
    tr, te = tensors(train), tensors(test)
    print(f"{train.sum()} training and {test.sum()} held-out samples, {image_px} px, K = {a.context}, "
          f"stops {data['action'][train].tolist().count(0)}")
    model = Policy(a.context, goals)
    opt = torch.optim.Adam(model.parameters(), lr=2e-3)
    stops = tr[5].mean().clamp(min=1e-3)
    bce = nn.BCEWithLogitsLoss(pos_weight=(1 - stops) / stops)
    ce = nn.CrossEntropyLoss(reduction="none")
    n = len(tr[0])
    for epoch in range(a.epochs):
        model.train()
        perm = torch.randperm(n)
        total = 0.0
        for s in range(0, n, 64):
            i = perm[s:s + 64]
            axis, bin_, stop = model(tr[0][i], tr[1][i], tr[2][i])
            moving = 1 - tr[5][i]
            loss = ((ce(axis, tr[3][i]) + ce(bin_, tr[4][i])) * moving).sum() / moving.sum().clamp(min=1) + bce(stop, tr[5][i])
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += loss.item() * len(i)
        model.eval()
        with torch.no_grad():
            axis, bin_, stop = model(te[0], te[1], te[2])
        pred = torch.where(torch.sigmoid(stop) >= 0.5, 0, 1 + 5 * axis.argmax(1) + bin_.argmax(1))
        truth = torch.from_numpy(data["action"][test])
        majority = np.bincount(data["action"][train]).argmax()
        print(f"epoch {epoch}: loss {total / n:.3f}, held-out action accuracy {float((pred == truth).float().mean()):.3f} "
              f"(majority class {sonotwin.describe(majority)}: {float((truth == int(majority)).float().mean()):.3f})")
    out = pathlib.Path(a.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    example = (torch.zeros(1, a.context, image_px, image_px), torch.zeros(1, a.context - 1, 6), torch.zeros(1, dtype=torch.int64))
    traced = torch.jit.trace(model.eval(), example)
    traced.save(str(out / "policy.pt"))
    # The base scenario with this policy in place of its own.
    text = pathlib.Path(a.scenario).read_text()
    policy = (f'[policy]\nkind = "torchscript"\nfile = "policy.pt"\ncontext_frames = {a.context}\n'
              f"image_px = {image_px}\n\n")
    text = re.sub(r"^\[policy\]\n(?:(?!^\[).*\n)*", policy, text, count=1, flags=re.M)
    text = re.sub(r'^name = ".*"$', f'name = "{a.task}_bc"', text, count=1, flags=re.M)
    (out / f"{a.task}_bc.toml").write_text(text)
    print(f"TorchScript: {out / 'policy.pt'}; scenario: {out / (a.task + '_bc.toml')}")


if __name__ == "__main__":
    main()
