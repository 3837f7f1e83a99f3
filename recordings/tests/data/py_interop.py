"""Python side of the interop tests (run by the Rust tests with $SUTURE_RECORDINGS_PYTHON).

    python py_interop.py write OUT.mcap            # a ros2-profile bag written by Python mcap-ros2-support
    python py_interop.py check-export OUT.mcap DIR # DIR/<primitive>.parquet holds exactly those values
    python py_interop.py check-outputs KIND DIR    # parquet | npz | lerobot outputs load with the right shapes

Also made tests/data/python_ros2.mcap (`python py_interop.py write python_ros2.mcap`).
"""
import glob
import json
import math
import os
import sys

N_JOINTS = 7
N_MSGS = 200
T0 = 1_700_000_000_000_000_000
DT = 10_000_000  # 100 Hz

JOINT_STATE = """std_msgs/Header header
string[] name
float64[] position
float64[] velocity
float64[] effort
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
"""
HEADER = """================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
"""
POSE_STAMPED = "std_msgs/Header header\nPose pose\n" + HEADER + """================================================================================
MSG: geometry_msgs/Pose
Point position
Quaternion orientation
================================================================================
MSG: geometry_msgs/Point
float64 x
float64 y
float64 z
================================================================================
MSG: geometry_msgs/Quaternion
float64 x 0
float64 y 0
float64 z 0
float64 w 1
"""
WRENCH_STAMPED = "std_msgs/Header header\nWrench wrench\n" + HEADER + """================================================================================
MSG: geometry_msgs/Wrench
Vector3 force
Vector3 torque
================================================================================
MSG: geometry_msgs/Vector3
float64 x
float64 y
float64 z
"""


def value(i, k):
    return math.sin(0.01 * i * (k + 1)) + 0.1 * k


def expected_rows():
    rows = []
    for i in range(N_MSGS):
        th = 0.005 * i
        rows.append({
            "t_ns": T0 + i * DT,
            "q": [value(i, k) for k in range(N_JOINTS)],
            "dq": [2 * value(i, k) for k in range(N_JOINTS)],
            "tau": [3 * value(i, k) for k in range(N_JOINTS)],
            "tip": [0.1 * i, 0.2, 0.3, 0.0, 0.0, math.sin(th), math.cos(th)],
            "wrench": [value(i, 0), 1.0, 2.0, 3.0, 4.0, value(i, 1)],
        })
    return rows


def write(path):
    from mcap_ros2.writer import Writer
    with open(path, "wb") as f:
        w = Writer(f)
        js = w.register_msgdef("sensor_msgs/msg/JointState", JOINT_STATE)
        ps = w.register_msgdef("geometry_msgs/msg/PoseStamped", POSE_STAMPED)
        ws = w.register_msgdef("geometry_msgs/msg/WrenchStamped", WRENCH_STAMPED)
        for r in expected_rows():
            t = r["t_ns"]
            header = {"stamp": {"sec": t // 10**9, "nanosec": t % 10**9}, "frame_id": "base"}
            w.write_message("/joint_states", js, {"header": header, "name": [f"j{k}" for k in range(N_JOINTS)],
                            "position": r["q"], "velocity": r["dq"], "effort": r["tau"]}, log_time=t, publish_time=t)
            p = r["tip"]
            w.write_message("/ee_pose", ps, {"header": header, "pose": {"position": {"x": p[0], "y": p[1], "z": p[2]},
                            "orientation": {"x": p[3], "y": p[4], "z": p[5], "w": p[6]}}}, log_time=t, publish_time=t)
            v = r["wrench"]
            w.write_message("/ft", ws, {"header": header, "wrench": {"force": {"x": v[0], "y": v[1], "z": v[2]},
                            "torque": {"x": v[3], "y": v[4], "z": v[5]}}}, log_time=t, publish_time=t)
        w.finish()


def check_export(bag, directory):
    import pyarrow.parquet as pq
    table = pq.read_table(os.path.join(directory, "unknown.parquet"))
    rows = expected_rows()
    assert table.num_rows == len(rows), (table.num_rows, len(rows))
    cols = table.to_pydict()
    for i, r in enumerate(rows):
        assert cols["frame_index"][i] == i
        assert cols["primitive"][i] == "unknown" and cols["arm"][i] == "primary"
        assert abs(cols["timestamp"][i] - (r["t_ns"] - rows[0]["t_ns"]) * 1e-9) < 1e-12
        for k in range(N_JOINTS):
            assert cols[f"q_{k}"][i] == r["q"][k], (i, k)
            assert cols[f"dq_{k}"][i] == r["dq"][k]
            assert cols[f"tau_{k}"][i] == r["tau"][k]
        for j, name in enumerate(["x", "y", "z", "qx", "qy", "qz", "qw"]):
            assert cols[f"tip_{name}"][i] == r["tip"][j], (i, name)
            assert math.isnan(cols[f"flange_{name}"][i])
        for j in range(6):
            assert cols[f"wrench_sensor_{j}"][i] == r["wrench"][j]
    print(f"check-export: {table.num_rows} rows x {table.num_columns} columns match")


def check_outputs(kind, directory):
    import numpy as np
    import pyarrow.parquet as pq
    manifest = json.load(open(os.path.join(directory, "manifest.json")))
    episodes = manifest["episodes"]
    assert episodes, "no episodes"
    if kind == "parquet":
        for prim in {e["primitive"] for e in episodes}:
            t = pq.read_table(os.path.join(directory, f"{prim}.parquet"))
            eps = [e for e in episodes if e["primitive"] == prim]
            assert t.num_rows == sum(e["frames"] for e in eps)
            names = t.column_names
            assert names[:7] == ["episode_index", "frame_index", "timestamp", "t_norm", "primitive", "arm", "stitch_index"]
            n = sum(1 for c in names if c.startswith("q_"))
            assert names[7:7 + 3 * n] == [f"{p}_{i}" for p in ("q", "dq", "tau") for i in range(n)]
            assert "tip_qw" in names and "wrench_sensor_5" in names and "jaw" in names
            print(f"check-outputs parquet {prim}: {t.num_rows} rows, {len(names)} columns, n={n}")
    elif kind == "npz":
        files = sorted(glob.glob(os.path.join(directory, "*", "episode_*.npz")))
        assert len(files) == len(episodes), (len(files), len(episodes))
        for f, e in zip(files, sorted(episodes, key=lambda e: (e["primitive"], e["episode_index"]))):
            z = np.load(f)
            T = z["timestamp"].shape[0]
            n = z["q"].shape[1]
            assert z["q"].shape == (T, n) and z["dq"].shape == (T, n) and z["tau"].shape == (T, n)
            assert z["tip"].shape == (T, 7) and z["flange"].shape == (T, 7)
            assert z["wrench_estimated"].shape == (T, 6) and z["jaw"].shape == (T,)
            assert str(z["primitive"]) in {e["primitive"] for e in episodes}
        print(f"check-outputs npz: {len(files)} episodes")
    elif kind == "lerobot":
        info = json.load(open(os.path.join(directory, "meta", "info.json")))
        assert info["codebase_version"] == "v2.1"
        assert info["total_episodes"] == len(episodes)
        dim = info["features"]["observation.state"]["shape"][0]
        total = 0
        for e in episodes:
            p = os.path.join(directory, info["data_path"].format(episode_chunk=0, episode_index=e["episode_index"]))
            t = pq.read_table(p)
            state = np.array(t.column("observation.state").to_pylist(), dtype=np.float32)
            assert state.shape == (e["frames"], dim), (state.shape, e["frames"], dim)
            assert t.column("frame_index").to_pylist() == list(range(e["frames"]))
            total += t.num_rows
        assert total == info["total_frames"]
        for name in ("episodes.jsonl", "tasks.jsonl", "episodes_stats.jsonl"):
            lines = [json.loads(l) for l in open(os.path.join(directory, "meta", name))]
            assert lines
        print(f"check-outputs lerobot: {len(episodes)} episodes, {total} frames, state dim {dim}")
    else:
        raise SystemExit(f"unknown kind {kind}")


if __name__ == "__main__":
    cmd = sys.argv[1]
    if cmd == "write":
        write(sys.argv[2])
    elif cmd == "check-export":
        check_export(sys.argv[2], sys.argv[3])
    elif cmd == "check-outputs":
        check_outputs(sys.argv[2], sys.argv[3])
    else:
        raise SystemExit(f"unknown command {cmd}")
