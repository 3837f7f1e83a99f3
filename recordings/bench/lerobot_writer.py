"""LeRobot's own writer on the episodes of a suture LeRobot v3.0 export (lerobot_throughput.sh).

    python lerobot_writer.py SUTURE_V30_EXPORT OUT_DIR

Reads the export's frames (outside the timing), then times what a LeRobot recording script does
with the same episodes: LeRobotDataset.create with the same features, add_frame for every frame,
save_episode per episode (which computes LeRobot's stats and writes the Parquet files),
finalize. Prints `seconds frames episodes` and checks the result holds the same frames.
"""

import json
import os
import sys
import time
import warnings

warnings.filterwarnings("ignore")
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("HF_DATASETS_OFFLINE", "1")
os.environ.setdefault("TQDM_DISABLE", "1")

import numpy as np  # noqa: E402
import pyarrow.parquet as pq  # noqa: E402

from ledataset.datasets.lerobot_dataset import LeRobotDataset  # noqa: E402
from ledataset.datasets.utils import DEFAULT_FEATURES  # noqa: E402


def main(src, out):
    info = json.load(open(os.path.join(src, "meta/info.json")))
    feats = {k: {**v, "shape": tuple(v["shape"])} for k, v in info["features"].items() if k not in DEFAULT_FEATURES}
    tasks = pq.read_table(os.path.join(src, "meta/tasks.parquet")).to_pandas()
    task_of = {int(r.task_index): name for name, r in tasks.iterrows()}
    files = sorted(
        os.path.join(dp, f) for dp, _, fs in os.walk(os.path.join(src, "data")) for f in fs if f.endswith(".parquet")
    )
    cols = {k: [] for k in feats}
    ep_index, task_index = [], []
    for f in files:
        t = pq.read_table(f)
        for k in feats:
            c = t.column(k).combine_chunks()
            cols[k].append(c.flatten().to_numpy().reshape(len(c), -1).astype(np.float32))
        ep_index.append(t.column("episode_index").to_numpy())
        task_index.append(t.column("task_index").to_numpy())
    cols = {k: np.concatenate(v) for k, v in cols.items()}
    ep_index, task_index = np.concatenate(ep_index), np.concatenate(task_index)
    bounds = np.flatnonzero(np.diff(ep_index)) + 1
    starts = np.concatenate([[0], bounds])
    ends = np.concatenate([bounds, [len(ep_index)]])
    # Frames as a recording script hands them over: one dict of arrays per frame.
    frames = [[{**{k: cols[k][i] for k in feats}, "task": task_of[int(task_index[i])]}
               for i in range(a, b)] for a, b in zip(starts, ends)]

    t0 = time.perf_counter()
    ds = LeRobotDataset.create("bench/lerobot", fps=info["fps"], features=feats, root=out,
                               robot_type=info["robot_type"], use_videos=False)
    for ep in frames:
        for fr in ep:
            ds.add_frame(dict(fr))
        ds.save_episode()
    ds.finalize()
    seconds = time.perf_counter() - t0
    check = LeRobotDataset("bench/lerobot", root=out)
    assert len(check) == len(ep_index) and check.meta.total_episodes == len(frames)
    print(f"{seconds:.3f} {len(ep_index)} {len(frames)}")


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
