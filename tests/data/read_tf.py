"""Read a suture recording's /tf and /robot_description with Python mcap + mcap-ros2-support.

The independent reader of tests/tests/e2e/foxglove.rs (recorded_runs_carry_tf_and_robot_description):
    python read_tf.py RUN.mcap [EVERY]
prints one JSON object per line:
    {"kind": "description", "urdf": ..., "count": N, "qos": "..."}  the /robot_description topic
    {"kind": "frame", "t": ns, "arm": "primary", "q": [...], "base_from_tip": [[4x4]],
     "world_from_base": [[4x4]]}                                       every EVERY-th /tf frame
The chains are composed here from the decoded TransformStamped messages (parent -> child).
"""
import json
import math
import sys

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory


def matrix(t):
    x, y, z, w = t.rotation.x, t.rotation.y, t.rotation.z, t.rotation.w
    n = math.sqrt(x * x + y * y + z * z + w * w)
    x, y, z, w = x / n, y / n, z / n, w / n
    return [
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w), t.translation.x],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w), t.translation.y],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y), t.translation.z],
        [0.0, 0.0, 0.0, 1.0],
    ]


def mul(a, b):
    return [[sum(a[i][k] * b[k][j] for k in range(4)) for j in range(4)] for i in range(4)]


def chain(tree, root, tip):
    out = [[1.0 if i == j else 0.0 for j in range(4)] for i in range(4)]
    frame = tip
    while frame != root:
        parent, m = tree[frame]
        out = mul(m, out)
        frame = parent
    return out


def main(path, every):
    q = {}
    tf_count = 0
    frames = []
    description = []
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        topics = ["/tf", "/robot_description", "/primary/joint_states", "/secondary/joint_states"]
        for schema, channel, message, msg in reader.iter_decoded_messages(topics=topics, log_time_order=True):
            if channel.topic == "/robot_description":
                description.append((msg.data, channel.metadata.get("offered_qos_profiles", ""), schema.name))
            elif channel.topic.endswith("/joint_states"):
                q[(channel.topic.split("/")[1], message.log_time)] = list(msg.position)
            else:
                tf_count += 1
                if (tf_count - 1) % every == 0:
                    frames.append((message.log_time, msg))
    # Joint states and /tf of a frame share a log time; pair them once everything is read.
    for log_time, msg in frames:
        tree = {t.child_frame_id: (t.header.frame_id, matrix(t.transform)) for t in msg.transforms}
        stamps = {t.header.stamp.sec * 1_000_000_000 + t.header.stamp.nanosec for t in msg.transforms}
        for arm in ("primary", "secondary"):
            base = next(c for c, (p, _) in tree.items() if p == "world" and c.startswith(arm + "/"))
            print(json.dumps({
                "kind": "frame", "t": log_time, "stamps": sorted(stamps), "arm": arm,
                "q": q.get((arm, log_time)), "base": base,
                "base_from_tip": chain(tree, base, arm + "/tool_tip"),
                "world_from_base": chain(tree, "world", base),
            }))
    for urdf, qos, schema in description:
        print(json.dumps({"kind": "description", "urdf": urdf, "count": len(description), "qos": qos,
                          "schema": schema, "tf_messages": tf_count}))


if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]) if len(sys.argv) > 2 else 1)
