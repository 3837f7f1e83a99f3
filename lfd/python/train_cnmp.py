#!/usr/bin/env python3
"""Reference PyTorch trainer for suture trajectory models (format suture-lfd/2).

Reads the Parquet export of `suture export` (one file per primitive, flat columns
episode_index, frame_index, timestamp, t_norm, primitive, arm, q_0..q_{n-1}, ..., tip_x..tip_qw,
cond_<name>), trains a CNMP (Seker et al., RSS 2019) by Gaussian negative log-likelihood, and
writes `OUT/<primitive>/<arm>/model.pt` (TorchScript) and `model.json` that meet the contract:

    forward(c: f32[B, C], t: f32[B, T, 1]) -> f32[B, T, 2D]   (mean, then log-std)

in normalised units ((c - condition_mean) / condition_std, (q - q_mean) / q_std).

Like `suture train`, it trains in task space by default (`--space task`): the D = 9 channels are
the instrument tip pose in the primitive's task frame (position, then the first two columns of
the rotation: x y z r_xx r_xy r_xz r_yx r_yy r_yz), the condition is the bite (`bite_m`), and
the server maps the prediction to joints with the arm's IK at run time. The frame is the
segment's own (`cond_frame_*`: world_from_frame as x y z qx qy qz qw): `needle` for approach
and grasp, `stitch` for the rest (`--frame` overrides). `--space joint` learns the joints
(D = dof) on every `cond_*` field but the frame.

Usage:
    train_cnmp.py train --data EXPORT_DIR --primitive insert --arm primary --out models/
                        [--space task|joint] [--frame stitch|needle]
                        [--iterations 3000] [--seed 0] [--reference ref.json]
    train_cnmp.py generate --model models/insert/primary --condition 0.45,0,0.45,0.03 --steps 100
    train_cnmp.py bench --model models/insert/primary --steps 4000 [--repeat 50]

`--reference` also writes the raw forward output on fixed inputs, which the Rust side compares
against (make test). Needs torch, numpy, pyarrow.
"""

import argparse
import datetime
import hashlib
import json
import math
import os
import sys
import time

import numpy as np
import pyarrow.parquet as pq
import torch
from torch import nn

FREQS = 4
# What a task-space model predicts and is conditioned on (lfd/src/task.rs: TASK_CHANNELS,
# TASK_CONDITION, FRAME_FIELDS).
TASK_CHANNELS = ["x", "y", "z", "r_xx", "r_xy", "r_xz", "r_yx", "r_yy", "r_yz"]
TASK_CONDITION = ["bite_m"]
FRAME_FIELDS = ["frame_x", "frame_y", "frame_z", "frame_qx", "frame_qy", "frame_qz", "frame_qw"]
TIP_FIELDS = ["tip_x", "tip_y", "tip_z", "tip_qx", "tip_qy", "tip_qz", "tip_qw"]
# The primitives whose motion lives in the needle frame (planner/src/frame.rs: TaskFrame::of);
# every other primitive's is the stitch frame.
NEEDLE_FRAME = ("approach", "grasp")


def unit_for(name):
    if name.endswith(("_x", "_y", "_z", "_m")):
        return "m"
    if name.endswith("_rad") or name.startswith("q"):
        return "rad"
    if name.endswith("_s"):
        return "s"
    return "1"


def find_file(data, primitive):
    if os.path.isfile(data):
        return data
    direct = os.path.join(data, f"{primitive}.parquet")
    if os.path.isfile(direct):
        return direct
    for name in sorted(os.listdir(data)):
        if name.endswith(".parquet"):
            path = os.path.join(data, name)
            prims = pq.read_table(path, columns=["primitive"]).column(0).to_pylist()
            if primitive in prims:
                return path
    sys.exit(f"error: no Parquet file in {data} holds primitive {primitive!r}")


def rotation(qx, qy, qz, qw):
    """Rotation matrices [N, 3, 3] of quaternions (normalised first, as the Rust reader does)."""
    q = np.stack([qw, qx, qy, qz], axis=-1).astype(np.float64)
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    if not np.all(np.isfinite(q)) or np.any(n < 1e-9):
        sys.exit("error: a non-finite or zero quaternion in the tip or frame columns")
    w, x, y, z = np.moveaxis(q / n, -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def task_features(df, sel):
    """The 9 task channels of rows `sel` (one episode): frame_from_tip, with the episode's frame
    from its first row's cond_frame_* (world_from_frame) and the tip from tip_* (world)."""
    f = [float(df[f"cond_{n}"][sel[0]]) for n in FRAME_FIELDS]
    r_wf = rotation(*[np.array([v]) for v in f[3:]])[0]
    p_wf = np.array(f[:3])
    p = np.stack([df[n][sel] for n in TIP_FIELDS[:3]], axis=1).astype(np.float64)
    r = rotation(*[df[n][sel] for n in TIP_FIELDS[3:]])
    p_ft = (p - p_wf) @ r_wf  # R^T (p - o), row-wise
    r_ft = np.einsum("ji,njk->nik", r_wf, r)
    return np.concatenate([p_ft, r_ft[:, :, 0], r_ft[:, :, 1]], axis=1)


def load(data, primitive, arm, space="joint"):
    path = find_file(data, primitive)
    with open(path, "rb") as f:
        sha = hashlib.sha256(f.read()).hexdigest()
    table = pq.read_table(path)
    cols = table.column_names
    df = {c: table.column(c).to_numpy(zero_copy_only=False) for c in cols}
    mask = np.ones(table.num_rows, dtype=bool)
    if "primitive" in df:
        mask &= df["primitive"] == primitive
    if "arm" in df:
        mask &= df["arm"] == arm
    if not mask.any():
        sys.exit(f"error: {path} has no rows for {primitive}/{arm}")
    dof = 0
    while f"q_{dof}" in df:
        dof += 1
    if space == "task":
        need = TIP_FIELDS + [f"cond_{n}" for n in FRAME_FIELDS + TASK_CONDITION]
        missing = [c for c in need if c not in df]
        if missing:
            sys.exit(f"error: {path} lacks {missing}: task-space training needs the tip pose, the "
                     "bite and the segment's task frame (recordings made by this version have "
                     "them), or pass --space joint")
        cond_names = list(TASK_CONDITION)
        dof = len(TASK_CHANNELS)
    else:
        # cond_frame_* hold the segment's task frame (where a task-space model's poses live),
        # not a model input.
        cond_names = [c[5:] for c in cols if c.startswith("cond_") and not c.startswith("cond_frame_")]
    episodes = []
    ep = df["episode_index"][mask]
    for e in sorted(set(ep.tolist())):
        sel = np.where(mask)[0][ep == e]
        order = np.argsort(df["frame_index"][sel], kind="stable")
        sel = sel[order]
        t = df["t_norm"][sel].astype(np.float64)
        if space == "task":
            q = task_features(df, sel)
        else:
            q = np.stack([df[f"q_{j}"][sel] for j in range(dof)], axis=1).astype(np.float64)
        if not np.all(np.isfinite(q)):
            sys.exit(f"error: episode {e}: non-finite values")
        c = np.array([df[f"cond_{n}"][sel[0]] for n in cond_names], dtype=np.float64)
        dur = float(df["timestamp"][sel[-1]] - df["timestamp"][sel[0]]) if "timestamp" in df else 0.0
        episodes.append((t, q, c, dur))
    return path, sha, dof, cond_names, episodes


def normalization(episodes, dof, n_cond):
    c = np.stack([e[2] for e in episodes]) if n_cond else np.zeros((len(episodes), 0))
    q = np.concatenate([e[1] for e in episodes])
    fix = lambda s: np.where(s > 1e-6, s, 1.0)
    return {
        "condition_mean": c.mean(0).tolist(),
        "condition_std": fix(c.std(0)).tolist(),
        "q_mean": q.mean(0).tolist(),
        "q_std": fix(q.std(0)).tolist(),
    }


def time_features(t, k):
    a = t * k
    return torch.cat([t, torch.sin(a), torch.cos(a)], dim=-1)


class Cnmp(nn.Module):
    """Encoder over (c, t_obs, q_obs, m) observations, averaged; decoder (latent, t) -> mean,
    log-std. The TorchScript forward uses the condition-only observation."""

    def __init__(self, c_dim, dof, hidden=128, decoder_hidden=64):
        super().__init__()
        tf = 1 + 2 * FREQS
        self.dof = dof
        self.register_buffer("k", torch.arange(1, FREQS + 1, dtype=torch.float32) * math.pi)
        self.enc_c = nn.Linear(c_dim, hidden)
        self.enc_obs = nn.Linear(tf + dof + 1, hidden, bias=False)
        self.enc = nn.Sequential(nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, hidden))
        hd = decoder_hidden
        self.dec_r = nn.Linear(hidden, hd)
        self.dec_t = nn.Linear(tf, hd, bias=False)
        self.dec = nn.Sequential(
            nn.ReLU(), nn.Linear(hd, hd), nn.ReLU(), nn.Linear(hd, hd), nn.ReLU(), nn.Linear(hd, 2 * dof),
        )

    def latent_condition(self, c):
        return self.enc(self.enc_c(c))

    def latent_observed(self, c, obs):
        hc = self.enc_c(c).unsqueeze(1)
        ho = hc + self.enc_obs(obs)
        return self.enc(torch.cat([hc, ho], dim=1)).mean(dim=1)

    def decode(self, r, t):
        h = self.dec_r(r).unsqueeze(1) + self.dec_t(time_features(t, self.k))
        out = self.dec(h)
        mean = out[..., : self.dof]
        std = torch.nn.functional.softplus(out[..., self.dof :]) + 1e-4
        return torch.cat([mean, torch.log(std)], dim=-1)

    def forward(self, c, t):
        return self.decode(self.latent_condition(c), t)


def train(args):
    torch.manual_seed(args.seed)
    torch.set_num_threads(1)
    rng = np.random.default_rng(args.seed)
    path, sha, dof, cond_names, episodes = load(args.data, args.primitive, args.arm, args.space)
    frame = None
    if args.space == "task":
        frame = args.frame or ("needle" if args.primitive in NEEDLE_FRAME else "stitch")
    if len(episodes) < 2:
        sys.exit("error: need at least 2 demonstrations")
    norm = normalization(episodes, dof, len(cond_names))
    qm, qs = np.array(norm["q_mean"]), np.array(norm["q_std"])
    cm, cs = np.array(norm["condition_mean"]), np.array(norm["condition_std"])
    t_all = torch.tensor(np.concatenate([e[0] for e in episodes]), dtype=torch.float32).unsqueeze(1)
    q_all = torch.tensor(np.concatenate([(e[1] - qm) / qs for e in episodes]), dtype=torch.float32)
    c_all = torch.tensor(np.stack([(e[2] - cm) / cs for e in episodes]), dtype=torch.float32)
    spans, start = [], 0
    for e in episodes:
        spans.append((start, len(e[0])))
        start += len(e[0])
    spans = np.array(spans)
    net = Cnmp(len(cond_names), dof, args.hidden, args.decoder_hidden)
    opt = torch.optim.Adam(net.parameters(), lr=args.lr)
    b, nt = args.batch, args.targets
    t0 = time.time()
    for it in range(args.iterations):
        frac = it / max(args.iterations, 1)
        for g in opt.param_groups:
            g["lr"] = args.lr * (0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * frac)))
        n_obs = 0 if rng.random() < 0.5 else 1 + int(rng.random() * 3)
        eps = rng.integers(0, len(episodes), size=b)
        st, ln = spans[eps, 0], spans[eps, 1]
        tgt = torch.tensor((st[:, None] + (rng.random((b, nt)) * ln[:, None]).astype(int)).reshape(-1))
        c = c_all[torch.tensor(eps)]
        t_t = t_all[tgt].view(b, nt, 1)
        q_t = q_all[tgt].view(b, nt, dof)
        if n_obs == 0:
            r = net.latent_condition(c)
        else:
            oi = torch.tensor((st[:, None] + (rng.random((b, n_obs)) * ln[:, None]).astype(int)).reshape(-1))
            t_o = t_all[oi].view(b, n_obs, 1)
            q_o = q_all[oi].view(b, n_obs, dof)
            o = torch.cat([time_features(t_o, net.k), q_o, torch.ones(b, n_obs, 1)], dim=-1)
            r = net.latent_observed(c, o)
        out = net.decode(r, t_t)
        mean, logstd = out[..., :dof], out[..., dof:]
        z = (q_t - mean) * torch.exp(-logstd)
        loss = (0.5 * z * z + logstd).mean()
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(net.parameters(), 10.0)
        opt.step()
        if (it + 1) % 100 == 0 or it + 1 == args.iterations:
            mae = (q_t - mean).abs().mean().item()
            print(f"\r{it + 1}/{args.iterations} nll {loss.item():.4f} mae {mae:.4f} "
                  f"({time.time() - t0:.0f} s)", end="", file=sys.stderr, flush=True)
    print(file=sys.stderr)
    net.eval()
    out_dir = os.path.join(args.out, args.primitive, args.arm)
    os.makedirs(out_dir, exist_ok=True)
    scripted = torch.jit.script(net)
    scripted.save(os.path.join(out_dir, "model.pt"))
    durations = [e[3] for e in episodes]
    duration = float(np.mean(durations)) if np.mean(durations) > 0 else 4.0
    manifest = {
        "format": "suture-lfd/2",
        "primitive": args.primitive,
        "arm": args.arm,
        "backend": "torchscript",
        "file": "model.pt",
        "dof": dof,
        "joint_names": list(TASK_CHANNELS) if frame else [f"q_{j}" for j in range(dof)],
        "space": args.space,
        "condition": [{"name": n, "unit": unit_for(n)} for n in cond_names],
        "duration_s": duration,
        "output": "mean_logstd",
        "normalization": norm,
        "provenance": {
            "trainer": f"train_cnmp.py (torch {torch.__version__})",
            "dataset_sha256": sha,
            "episodes": len(episodes),
            "created": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
        },
        # The conditions seen in training: the server runs a primitive outside them on the plan.
        "training_range": {
            "condition_min": np.stack([e[2] for e in episodes]).min(axis=0).tolist(),
            "condition_max": np.stack([e[2] for e in episodes]).max(axis=0).tolist(),
        },
    }
    if frame:
        manifest["frame"] = frame
    with open(os.path.join(out_dir, "model.json"), "w") as f:
        json.dump(manifest, f, indent=2)
    if args.reference:
        # Fixed inputs: each episode's condition (physical), 50 uniform times.
        conds = [e[2].tolist() for e in episodes[:3]]
        t = np.linspace(0.0, 1.0, 50)
        loaded = torch.jit.load(os.path.join(out_dir, "model.pt"))
        ref = []
        for c in conds:
            cn = torch.tensor(((np.array(c) - cm) / cs)[None, :], dtype=torch.float32)
            tt = torch.tensor(t[None, :, None], dtype=torch.float32)
            with torch.no_grad():
                raw = loaded(cn, tt)[0].numpy().astype(np.float64)
            q = raw[:, :dof] * qs + qm
            std = np.exp(raw[:, dof:]) * qs
            ref.append({"condition": c, "raw": raw.tolist(), "q": q.tolist(), "std": std.tolist()})
        # And what the network was trained on for the first episode (its task-space features
        # or joints), which the Rust side recomputes from the same file independently.
        first = {"episode": 0, "q": episodes[0][1].tolist(), "condition": episodes[0][2].tolist()}
        with open(args.reference, "w") as f:
            json.dump({"t": t.tolist(), "cases": ref, "training_first": first}, f)
    print(json.dumps({"model": out_dir, "episodes": len(episodes), "seconds": time.time() - t0}))


def load_model(model_dir):
    with open(os.path.join(model_dir, "model.json")) as f:
        m = json.load(f)
    # suture-lfd/2 adds `space` (joint or task) and `frame`; generation is the same for both
    # (task-space channels are returned as they are, in the model's frame).
    if m.get("format") not in ("suture-lfd/1", "suture-lfd/2") or m.get("backend") != "torchscript":
        sys.exit("error: not a suture-lfd/1 or suture-lfd/2 TorchScript model")
    return m, torch.jit.load(os.path.join(model_dir, m["file"]))


def generate(args):
    m, module = load_model(args.model)
    n = m["normalization"]
    c = np.array([float(v) for v in args.condition.split(",") if v.strip()], dtype=np.float64)
    if len(c) != len(m["condition"]):
        sys.exit(f"error: --condition needs {len(m['condition'])} values")
    cn = (c - np.array(n["condition_mean"])) / np.array(n["condition_std"])
    t = np.linspace(0.0, 1.0, args.steps) if args.steps > 1 else np.zeros(1)
    with torch.no_grad():
        raw = module(torch.tensor(cn[None, :], dtype=torch.float32),
                     torch.tensor(t[None, :, None], dtype=torch.float32))[0].numpy().astype(np.float64)
    d = m["dof"]
    qs, qm = np.array(n["q_std"]), np.array(n["q_mean"])
    q = raw[:, :d] * qs + qm
    std = (np.exp(raw[:, d:]) * qs).tolist() if m["output"] == "mean_logstd" else None
    print(json.dumps({"t": t.tolist(), "q": q.tolist(), "std": std, "raw": raw.tolist()}))


def bench(args):
    torch.set_num_threads(args.threads)
    m, module = load_model(args.model)
    c = torch.zeros(1, len(m["condition"]))
    t = torch.linspace(0, 1, args.steps).view(1, -1, 1)
    times = []
    with torch.no_grad():
        for _ in range(5):
            module(c, t)
        for _ in range(args.repeat):
            s = time.perf_counter()
            module(c, t)
            times.append(time.perf_counter() - s)
    times.sort()
    print(json.dumps({"steps": args.steps, "median_ms": times[len(times) // 2] * 1e3,
                      "min_ms": times[0] * 1e3, "threads": args.threads,
                      "torch": torch.__version__}))


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    t = sub.add_parser("train")
    t.add_argument("--data", required=True)
    t.add_argument("--primitive", required=True)
    t.add_argument("--arm", default="primary")
    t.add_argument("--out", default="models")
    t.add_argument("--space", choices=["task", "joint"], default="task")
    t.add_argument("--frame", choices=["stitch", "needle"])
    t.add_argument("--iterations", type=int, default=3000)
    t.add_argument("--batch", type=int, default=16)
    t.add_argument("--targets", type=int, default=64)
    t.add_argument("--hidden", type=int, default=128)
    t.add_argument("--decoder-hidden", type=int, default=64)
    t.add_argument("--lr", type=float, default=2e-3)
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--reference", help="write raw forward outputs on fixed inputs (JSON)")
    g = sub.add_parser("generate")
    g.add_argument("--model", required=True)
    g.add_argument("--condition", default="")
    g.add_argument("--steps", type=int, default=100)
    b = sub.add_parser("bench")
    b.add_argument("--model", required=True)
    b.add_argument("--steps", type=int, default=4000)
    b.add_argument("--repeat", type=int, default=50)
    b.add_argument("--threads", type=int, default=1)
    args = p.parse_args()
    {"train": train, "generate": generate, "bench": bench}[args.cmd](args)


if __name__ == "__main__":
    main()
