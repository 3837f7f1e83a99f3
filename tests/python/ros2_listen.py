#!/usr/bin/env python3
"""Subscribes to the suture server's --ros2 topics with Eclipse Cyclone DDS for --seconds and
prints one JSON summary: per topic the message count and the last message (decoded)."""
import argparse
import json
import time

from cyclonedds.domain import DomainParticipant
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic

from ros2_msgs import EVENTS_QOS, LATCHED_QOS, RELIABLE_QOS, JointState, PoseStamped, String


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--domain", type=int, required=True)
    p.add_argument("--seconds", type=float, default=5.0)
    a = p.parse_args()
    dp = DomainParticipant(a.domain)
    topics = {}
    for arm in ("primary", "secondary"):
        topics[f"/suture/{arm}/measured_js"] = (JointState, RELIABLE_QOS)
        topics[f"/suture/{arm}/jaw/measured_js"] = (JointState, RELIABLE_QOS)
        topics[f"/suture/{arm}/measured_cp"] = (PoseStamped, RELIABLE_QOS)
    topics["/suture/task/state"] = (String, LATCHED_QOS)
    topics["/suture/task/events"] = (String, EVENTS_QOS)
    readers = {name: DataReader(dp, Topic(dp, "rt" + name, typ), qos) for name, (typ, qos) in topics.items()}
    count = {name: 0 for name in topics}
    last = {name: None for name in topics}
    kinds = set()
    print(json.dumps({"ev": "ready"}), flush=True)
    until = time.monotonic() + a.seconds
    while time.monotonic() < until:
        for name, r in readers.items():
            for m in r.take(N=256):
                if not hasattr(m, "__dataclass_fields__"):
                    continue
                count[name] += 1
                if isinstance(m, String):
                    if name.endswith("events"):
                        kinds.add(json.loads(m.data).get("kind"))
                    last[name] = json.loads(m.data)
                elif isinstance(m, JointState):
                    last[name] = {"name": list(m.name), "position": list(m.position), "frame_id": m.header.frame_id}
                else:
                    pos = m.pose.position
                    last[name] = {"frame_id": m.header.frame_id, "position": [pos.x, pos.y, pos.z]}
        time.sleep(0.005)
    print(json.dumps({"ev": "summary", "count": count, "last": last, "event_kinds": sorted(k for k in kinds if k)}), flush=True)


if __name__ == "__main__":
    main()
