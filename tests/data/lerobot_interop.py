"""LeRobot's own code against suture's LeRobot export and import (tests/tests/e2e/lerobot_cli.rs).

Runs in the venv `make setup-lerobot-venv` builds (lerobot-dataset 0.4.4, torch 2.13,
torchvision 0.28, mcap-ros2-support). Every check compares against something suture did not
compute: LeRobot's loader, LeRobot's `compute_episode_stats` / `aggregate_stats`, LeRobot's
v2.1 -> v3.0 converter, LeRobot's writer, and the source MCAP files decoded by
mcap-ros2-support.

    python lerobot_interop.py check-export V30_DIR
    python lerobot_interop.py check-v21 V21_DIR V30_DIR
    python lerobot_interop.py write DATASET_DIR SPEC.json
    python lerobot_interop.py check-import DATASET_DIR FLAT_EXPORT_DIR SPEC.json
    python lerobot_interop.py check-roundtrip DATASET_DIR V30_DIR SPEC.json
    python lerobot_interop.py check-all V30_DIR V21_DIR DATASET_DIR FLAT_EXPORT_DIR AGAIN_V30_DIR SPEC.json

Each prints one summary line and exits non-zero (an AssertionError) on any mismatch.
"""

import json
import os
import shutil
import sys
import tempfile
import warnings

warnings.filterwarnings("ignore")
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("HF_DATASETS_OFFLINE", "1")
os.environ.setdefault("TQDM_DISABLE", "1")

import numpy as np  # noqa: E402
import pyarrow.parquet as pq  # noqa: E402

from ledataset.datasets.compute_stats import aggregate_stats, compute_episode_stats  # noqa: E402
from ledataset.datasets.lerobot_dataset import LeRobotDataset  # noqa: E402
from ledataset.datasets.utils import DEFAULT_FEATURES  # noqa: E402

EPS32 = float(np.finfo(np.float32).eps)
BINS = 5000


def load(root, repo="suture/check"):
    return LeRobotDataset(repo, root=root)


def column(ds, name):
    """A column of the loaded dataset (the Arrow table LeRobot's loader built) as numpy."""
    col = ds.hf_dataset.data.table.column(name).combine_chunks()
    shape = ds.features[name]["shape"]
    if tuple(shape) == (1,):
        return col.to_numpy()
    return col.flatten().to_numpy().reshape(len(col), *shape)


def episode_arrays(ds):
    """Per episode, the arrays LeRobot's save_episode holds before computing stats."""
    cols = {k: column(ds, k) for k in ds.features if ds.features[k]["dtype"] not in ("image", "video")}
    eps = []
    for e in range(ds.meta.total_episodes):
        ep = ds.meta.episodes[e]
        a, b = ep["dataset_from_index"], ep["dataset_to_index"]
        d = {k: v[a:b] for k, v in cols.items()}
        # LeRobot's add_frame keeps `frame_index / fps` as a Python float (float64).
        d["timestamp"] = d["frame_index"].astype(np.float64) / ds.fps
        eps.append(d)
    return eps


def close_stats(ours, theirs, name, values, exact, n=None):
    """Our stats vs LeRobot's compute_stats on the same values.

    exact: LeRobot ran on the values cast to float64, as ours do, so everything agrees to
    double rounding (same histogram edges, same bins). Otherwise LeRobot ran on the float32
    values as its writer does: it accumulates sum(x) and sum(x^2) sequentially in float32 along
    the frames (up to n * eps32 relative), takes std = sqrt(E[x^2] - E[x]^2) in float32, and
    bins on float32 edges (a value may fall one bin over): the bounds below are those errors,
    for sums over `n` frames (default: all of `values`).
    """
    x = np.asarray(values, dtype=np.float64).reshape(len(values), -1)
    n = max(n or len(values), 1)
    span = x.max(axis=0) - x.min(axis=0)
    mag = np.abs(x).max(axis=0)
    f32 = values.dtype == np.float32 and not exact
    o = {k: np.asarray(v, dtype=np.float64).reshape(-1) for k, v in ours.items()}
    t = {k: np.asarray(v, dtype=np.float64).reshape(-1) for k, v in theirs.items()}
    assert set(o) == set(t), (name, sorted(o), sorted(t))
    assert np.array_equal(o["count"], t["count"]), (name, o["count"], t["count"])
    for k in ("min", "max"):
        assert np.array_equal(o[k], t[k]), (name, k, o[k], t[k])
    if f32:
        acc = (n + 8) * EPS32
        tol_mean = acc * mag + 1e-30
        tol_var = 4 * acc * (o["mean"] ** 2 + o["std"] ** 2) + 1e-30
        tol_q = 2 * (span + 2e-10) / BINS + acc * mag
    else:
        tol_mean = 1e-12 * (mag + span) + 1e-15
        tol_var = 1e-10 * (o["mean"] ** 2 + o["std"] ** 2) + 1e-20
        tol_q = 1e-9 * (mag + span) + 1e-12
    assert np.all(np.abs(o["mean"] - t["mean"]) <= tol_mean), (name, "mean", o["mean"] - t["mean"], tol_mean)
    assert np.all(np.abs(o["std"] ** 2 - t["std"] ** 2) <= tol_var), (name, "std", o["std"], t["std"])
    for k in ("q01", "q10", "q50", "q90", "q99"):
        assert np.all(np.abs(o[k] - t[k]) <= tol_q), (name, k, o[k], t[k], tol_q)


def check_stats(ds, our_episode_stats, our_total):
    """Against LeRobot's compute_episode_stats + aggregate_stats, twice: on float64 casts of
    the values (tight) and on the float32 values its writer would hold (float32 bounds)."""
    eps = episode_arrays(ds)
    everything = {k: np.concatenate([d[k] for d in eps]) for k in eps[0]}
    longest = max(len(d["index"]) for d in eps)
    for exact in (True, False):
        theirs = []
        for e, d in enumerate(eps):
            data = {k: (v.astype(np.float64) if exact and v.dtype == np.float32 else v) for k, v in d.items()}
            st = compute_episode_stats(data, ds.features)
            theirs.append(st)
            for name in st:
                close_stats(our_episode_stats[e][name], st[name], f"episode {e} {name}", d[name], exact)
        total = aggregate_stats(theirs)
        for name in total:
            # Aggregated stats inherit the episodes' errors: sums over the longest episode.
            close_stats(our_total[name], total[name], f"total {name}", everything[name], exact, longest)
    return len(eps)


def episode_stats_from_meta(ds):
    """Our per-episode stats as LeRobot's loader gives the episode metadata (stats/<f>/<k>)."""
    root = ds.root
    table = pq.read_table(os.path.join(root, "meta/episodes/chunk-000/file-000.parquet")).to_pylist()
    out = []
    for row in sorted(table, key=lambda r: r["episode_index"]):
        s = {}
        for k, v in row.items():
            if k.startswith("stats/"):
                _, f, stat = k.split("/")
                s.setdefault(f, {})[stat] = v
        out.append(s)
    return out


def mcap_frames(path, arm):
    """(log_time, q, jaw, tip) per frame of `arm`, decoded by mcap-ros2-support."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    topics = {f"/{arm}/joint_states": "q", f"/{arm}/jaw": "jaw", f"/{arm}/tip_pose": "tip"}
    frames = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, channel, message, ros in reader.iter_decoded_messages(topics=list(topics)):
            fr = frames.setdefault(message.log_time, {})
            kind = topics[channel.topic]
            if kind == "q":
                fr["q"] = list(ros.position)
            elif kind == "jaw":
                fr["jaw"] = ros.position[0]
            else:
                p = ros.pose
                fr["tip"] = [p.position.x, p.position.y, p.position.z,
                             p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w]
    times = sorted(frames)
    return np.array(times, dtype=np.int64), [frames[t] for t in times]


def check_export(root):
    ds = load(root)
    info = ds.meta.info
    manifest = json.load(open(os.path.join(root, "manifest.json")))
    mep = manifest["episodes"]
    assert info["codebase_version"] == "v3.0"
    assert ds.meta.total_episodes == len(mep) == info["total_episodes"]
    assert len(ds) == manifest["frames"] == info["total_frames"]
    fps = ds.fps
    # Every frame through LeRobot's __getitem__: shapes, indices, episode boundaries, task.
    starts = np.cumsum([0] + [e["frames"] for e in mep])
    shapes = {k: tuple(v["shape"]) for k, v in ds.features.items()}
    for i in range(len(ds)):
        item = ds[i]
        e = int(np.searchsorted(starts, i, side="right") - 1)
        assert int(item["episode_index"]) == e, (i, item["episode_index"], e)
        assert int(item["index"]) == i
        assert int(item["frame_index"]) == i - starts[e]
        assert abs(float(item["timestamp"]) - (i - starts[e]) / fps) < 1e-5
        assert item["task"] == mep[e]["primitive"], (item["task"], mep[e]["primitive"])
        for k, shape in shapes.items():
            if k in DEFAULT_FEATURES:
                assert tuple(item[k].shape) in ((), (1,)), (k, item[k].shape)
            else:
                assert tuple(item[k].shape) == shape, (k, item[k].shape, shape)
    for e, m in enumerate(mep):
        ep = ds.meta.episodes[e]
        assert ep["dataset_from_index"] == starts[e] and ep["dataset_to_index"] == starts[e + 1]
        assert ep["length"] == m["frames"] and ep["tasks"] == [m["primitive"]]
        assert ep["arm"] == m["arm"] and ep["stitch_index"] == m["stitch_index"]
    # Values against the source MCAP files, decoded by mcap-ros2-support: frame k of an episode
    # is the recorded frame at (first frame's time + k / fps), within the few ns of rounding the
    # recorder's clock has.
    names = ds.features["observation.state"]["names"]
    n = names.index("jaw") if "jaw" in names else len(names)
    state = column(ds, "observation.state")
    action = column(ds, "action")
    tip = column(ds, "observation.tip_pose")
    cache = {}
    checked = 0
    for e, m in enumerate(mep):
        key = (m["source"], m["arm"])
        if key not in cache:
            cache[key] = mcap_frames(m["source"], m["arm"])
        times, frames = cache[key]
        first = int(np.searchsorted(times, m["start_ns"]))
        t0 = times[first]
        for k in range(m["frames"]):
            want = t0 + round(k * 1e9 / fps)
            j = int(np.argmin(np.abs(times - want)))
            assert abs(int(times[j]) - want) <= 5, (e, k, times[j], want)
            fr = frames[j]
            row = starts[e] + k
            assert np.array_equal(state[row, :n], np.float32(fr["q"])), (e, k)
            if n < len(names):
                assert state[row, n] == np.float32(fr["jaw"]), (e, k)
            assert np.array_equal(tip[row], np.float32(fr["tip"])), (e, k)
            nxt = min(k + 1, m["frames"] - 1)
            assert np.array_equal(action[row], state[starts[e] + nxt]), (e, k)
            checked += 1
    ours = episode_stats_from_meta(ds)
    nstats = check_stats(ds, ours, json.load(open(os.path.join(root, "meta/stats.json"))))
    print(
        f"check-export: LeRobot loaded {len(ds)} frames of {ds.meta.total_episodes} episodes at {fps} fps, "
        f"{len(ds.features)} features; {checked} frames equal to the MCAP sources; stats of {nstats} "
        f"episodes close to LeRobot's compute_stats"
    )


def check_v21(root21, root30):
    from ledataset.datasets.backward_compatibility import BackwardCompatibilityError
    from ledataset.datasets.v30.convert_dataset_v21_to_v30 import convert_dataset

    info = json.load(open(os.path.join(root21, "meta/info.json")))
    assert info["codebase_version"] == "v2.1"
    tmp = tempfile.mkdtemp()
    try:
        local = os.path.join(tmp, "suture", "v21")
        shutil.copytree(root21, local)
        try:
            LeRobotDataset("suture/v21", root=local)
            raise AssertionError("LeRobot 0.4 loaded a v2.1 dataset without converting it")
        except BackwardCompatibilityError:
            pass
        # LeRobot's own converter, offline (root given, nothing pushed).
        convert_dataset("suture/v21", root=tmp, push_to_hub=False)
        conv = LeRobotDataset("suture/v21", root=local)
        ref = load(root30)
        assert len(conv) == len(ref) and conv.meta.total_episodes == ref.meta.total_episodes
        for k in ref.features:
            x, y = column(conv, k), column(ref, k)
            assert x.dtype == y.dtype and np.array_equal(x, y), k
        for e in range(ref.meta.total_episodes):
            for k in ("dataset_from_index", "dataset_to_index", "length", "tasks", "arm", "stitch_index"):
                assert conv.meta.episodes[e][k] == ref.meta.episodes[e][k], (e, k)
        for i in range(len(conv)):
            assert conv[i]["task"] == ref[i]["task"]
        # The converter aggregated our episodes_stats.jsonl: compare with LeRobot's own stats.
        ours = [json.loads(l)["stats"] for l in open(os.path.join(root21, "meta/episodes_stats.jsonl"))]
        nstats = check_stats(conv, ours, json.load(open(os.path.join(local, "meta/stats.json"))))
        print(
            f"check-v21: LeRobot 0.4 refuses v2.1 as documented; its converter turned ours into v3.0 "
            f"with {len(conv)} frames equal to our v3.0 export; stats of {nstats} episodes close"
        )
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def make_values(spec):
    """The values `write` records, from the spec's seed: within the joint limits."""
    rng = np.random.default_rng(spec["seed"])
    joints = spec["joints"]
    lo = np.array([j["lower"] for j in joints])
    hi = np.array([j["upper"] for j in joints])
    eps = []
    for e, ep in enumerate(spec["episodes"]):
        t = ep["frames"]
        u = np.clip(0.5 + np.cumsum(rng.normal(0, 0.02, size=(t, len(joints))), axis=0), 0.02, 0.98)
        q = (lo + (hi - lo) * u).astype(np.float32)
        jaw = rng.uniform(0, 0.6, size=(t, 1)).astype(np.float32)
        quat = rng.normal(size=(t, 4))
        quat /= np.linalg.norm(quat, axis=1, keepdims=True)
        tip = np.hstack([rng.normal(0, 0.1, size=(t, 3)), quat]).astype(np.float32)
        cond = np.tile(rng.uniform(-0.1, 0.1, size=(1, 2)), (t, 1)).astype(np.float32)
        eps.append({"q": q, "jaw": jaw, "tip": tip, "cond": cond, "tasks": ep["tasks"]})
    return eps


def dataset_state_names(spec):
    # The dataset orders the joints differently from the robot (reversed): the import must map
    # them by name.
    return [j["name"] for j in reversed(spec["joints"])] + ["jaw"]


def write(root, spec_path):
    spec = json.load(open(spec_path))
    names = dataset_state_names(spec)
    feats = {
        "observation.state": {"dtype": "float32", "shape": (len(names),), "names": names},
        "action": {"dtype": "float32", "shape": (len(names),), "names": names},
        "observation.tip_pose": {"dtype": "float32", "shape": (7,), "names": ["x", "y", "z", "qx", "qy", "qz", "qw"]},
        "observation.condition": {"dtype": "float32", "shape": (2,), "names": ["insertion_x", "exit_x"]},
    }
    ds = LeRobotDataset.create("suture/written", fps=spec["fps"], features=feats, root=root,
                               robot_type=spec["robot"], use_videos=False)
    rng = np.random.default_rng(spec["seed"] + 1)
    for ep in make_values(spec):
        t = len(ep["q"])
        for i in range(t):
            state = np.concatenate([ep["q"][i][::-1], ep["jaw"][i]]).astype(np.float32)
            task = ep["tasks"][0] if i < t // 2 or len(ep["tasks"]) == 1 else ep["tasks"][1]
            ds.add_frame({
                "observation.state": state,
                "action": rng.normal(size=len(names)).astype(np.float32),
                "observation.tip_pose": ep["tip"][i],
                "observation.condition": ep["cond"][i],
                "task": task,
            })
        ds.save_episode()
    ds.finalize()
    print(f"write: LeRobot's writer made {len(spec['episodes'])} episodes at {spec['fps']} fps in {root}")


def check_import(root, flat, spec_path):
    """Our import, exported flat (Parquet, no resampling), holds LeRobot's values exactly."""
    spec = json.load(open(spec_path))
    ds = load(root, "suture/written")
    manifest = json.load(open(os.path.join(flat, "manifest.json")))
    state = column(ds, "observation.state")
    tip = column(ds, "observation.tip_pose")
    cond = column(ds, "observation.condition")
    task_index = column(ds, "task_index")
    names = ds.features["observation.state"]["names"]
    robot = [j["name"] for j in spec["joints"]]
    order = [names.index(j) for j in robot]
    tables = {}
    # The segments LeRobot's data implies: runs of equal task within each episode.
    want = []
    for e in range(ds.meta.total_episodes):
        a, b = ds.meta.episodes[e]["dataset_from_index"], ds.meta.episodes[e]["dataset_to_index"]
        start = a
        for i in range(a + 1, b + 1):
            if i == b or task_index[i] != task_index[start]:
                want.append((e, ds.meta.tasks.iloc[int(task_index[start])].name, start, i))
                start = i
    got = manifest["episodes"]
    assert len(got) == len(want), (len(got), len(want))
    total = 0
    for m, (e, task, a, b) in zip(got, want):
        assert m["primitive"] == task and m["frames"] == b - a, (m, task, b - a)
        assert os.path.basename(m["source"]) == f"episode_{e:06d}.mcap"
        p = m["primitive"]
        if p not in tables:
            tables[p] = pq.read_table(os.path.join(flat, f"{p}.parquet")).to_pandas()
        rows = tables[p][tables[p]["episode_index"] == m["episode_index"]]
        assert len(rows) == b - a
        for k, j in enumerate(order):
            assert np.array_equal(rows[f"q_{k}"].to_numpy(), state[a:b, j].astype(np.float64)), (p, k)
        assert np.array_equal(rows["jaw"].to_numpy(), state[a:b, names.index("jaw")].astype(np.float64))
        for k, c in enumerate(["x", "y", "z", "qx", "qy", "qz", "qw"]):
            assert np.array_equal(rows[f"tip_{c}"].to_numpy(), tip[a:b, k].astype(np.float64)), c
        for k, c in enumerate(["insertion_x", "exit_x"]):
            assert np.all(rows[f"cond_{c}"].to_numpy() == np.float64(cond[a, k])), c
        ts = rows["timestamp"].to_numpy()
        assert np.all(np.abs(ts - np.arange(b - a) / ds.fps) < 1e-9), "timestamps"
        total += b - a
    print(f"check-import: {len(got)} segments, {total} frames imported from LeRobot's writer equal its values exactly")


def check_roundtrip(root, again, spec_path):
    """LeRobot's dataset -> our import -> our LeRobot export: LeRobot loads the same values."""
    spec = json.load(open(spec_path))
    src = load(root, "suture/written")
    out = load(again, "suture/again")
    names = src.features["observation.state"]["names"]
    robot = [j["name"] for j in spec["joints"]]
    assert out.features["observation.state"]["names"] == robot + ["jaw"]
    order = [names.index(j) for j in robot] + [names.index("jaw")]
    assert len(out) == len(src), (len(out), len(src))
    assert out.fps == src.fps
    s_state, o_state = column(src, "observation.state"), column(out, "observation.state")
    assert np.array_equal(o_state, s_state[:, order])
    assert np.array_equal(column(out, "observation.tip_pose"), column(src, "observation.tip_pose"))
    # Condition fields come back by name (suture orders them alphabetically).
    cn_src = src.features["observation.condition"]["names"]
    cn_out = out.features["observation.condition"]["names"]
    assert sorted(cn_src) == cn_out, (cn_src, cn_out)
    perm = [cn_src.index(c) for c in cn_out]
    assert np.array_equal(column(out, "observation.condition"), column(src, "observation.condition")[:, perm])
    for i in range(len(out)):
        assert out[i]["task"] == src[i]["task"]
    print(f"check-roundtrip: {len(out)} frames read back by LeRobot identical to what its writer wrote")


def check_all(v30, v21, written, flat, again, spec):
    """Every check in one process (LeRobot's imports cost seconds each)."""
    check_export(v30)
    check_v21(v21, v30)
    check_import(written, flat, spec)
    check_roundtrip(written, again, spec)


if __name__ == "__main__":
    cmd, args = sys.argv[1], sys.argv[2:]
    {"check-export": check_export, "check-v21": check_v21, "write": write,
     "check-import": check_import, "check-roundtrip": check_roundtrip,
     "check-all": check_all}[cmd](*args)
