#!/usr/bin/env python3
"""A fake CRTK arm pair on Eclipse Cyclone DDS: what the suture CRTK backend talks to in the tests.

Each arm (a namespace such as /PSM1) behaves as a dVRK arm does over ROS 2, with the ROS 2 type
names on the wire (rt/<ns>/measured_js is sensor_msgs::msg::dds_::JointState_, ...):
- publishes measured_js and jaw/measured_js at --rate Hz, and the latched operating_state
  (TRANSIENT_LOCAL) on every change;
- obeys state_command: enable (DISABLED/FAULT -> ENABLED), disable, home (is_busy for a moment,
  then is_homed; the joints stay where they are), pause, resume;
- while ENABLED and homed, integrates servo_jp / jaw/servo_jp into its joints (a first-order
  follower, time constant --tau-ms), and ignores them otherwise (counted).

Control on stdin, one line each: `fault NS REASON...` (publishes REASON on NS/error, then FAULT),
`silent NS` (stops NS's measured_js), `stats` (prints the statistics line), `quit`. Stdout gets one
JSON object per line: {"ev": "ready"}, {"ev": "state", ...} on every state change,
{"ev": "stats", ...}.
"""
import argparse
import json
import math
import select
import sys
import time

from cyclonedds.domain import DomainParticipant
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic

from ros2_msgs import (
    LATCHED_QOS,
    RELIABLE_QOS,
    SENSOR_QOS,
    Header,
    JointState,
    OperatingState,
    StringStamped,
    stamp_now,
    stamp_ns,
)


def out(**kw):
    print(json.dumps(kw), flush=True)


def pct(v, p):
    if not v:
        return None
    v = sorted(v)
    return v[min(len(v) - 1, round((len(v) - 1) * p))]


class Arm:
    def __init__(self, dp, ns, names, q0, tau_s):
        t = lambda name, typ: Topic(dp, f"rt{ns}/{name}", typ)
        self.ns = ns
        self.names = names
        self.q = list(q0)
        self.dq = [0.0] * len(q0)
        self.target = list(q0)
        self.jaw = 0.0
        self.jaw_target = 0.0
        self.tau_s = tau_s
        self.state = "DISABLED"
        self.homed = False
        self.busy = False
        self.home_done_at = None
        self.silent = False
        self.servo_ignored = 0
        # Per joint, the smallest and largest servo_jp position taken (what the arm was sent).
        self.target_min = list(q0)
        self.target_max = list(q0)
        self.servo_recv_ns = []
        self.servo_transit_ms = []
        self.w_js = DataWriter(dp, t("measured_js", JointState), SENSOR_QOS)
        self.w_jaw = DataWriter(dp, t("jaw/measured_js", JointState), SENSOR_QOS)
        self.w_state = DataWriter(dp, t("operating_state", OperatingState), LATCHED_QOS)
        self.w_error = DataWriter(dp, t("error", StringStamped), RELIABLE_QOS)
        self.r_servo = DataReader(dp, t("servo_jp", JointState), RELIABLE_QOS)
        self.r_jaw = DataReader(dp, t("jaw/servo_jp", JointState), RELIABLE_QOS)
        self.r_cmd = DataReader(dp, t("state_command", StringStamped), RELIABLE_QOS)
        self.publish_state()

    def publish_state(self):
        self.w_state.write(
            OperatingState(
                header=Header(stamp=stamp_now()),
                state=self.state,
                is_homed=self.homed,
                is_busy=self.busy,
            )
        )
        out(ev="state", ns=self.ns, state=self.state, homed=self.homed, busy=self.busy)

    def command(self, c):
        c = c.strip().lower()
        out(ev="command", ns=self.ns, command=c)
        if c == "enable":
            self.state = "ENABLED"
        elif c == "disable":
            self.state = "DISABLED"
        elif c == "home":
            if self.state != "ENABLED":
                return
            self.busy = True
            self.home_done_at = time.monotonic() + 0.2
        elif c == "pause" and self.state == "ENABLED":
            self.state = "PAUSED"
        elif c == "resume" and self.state == "PAUSED":
            self.state = "ENABLED"
        self.publish_state()

    def fault(self, reason):
        self.w_error.write(StringStamped(header=Header(stamp=stamp_now()), string=reason))
        time.sleep(0.02)
        self.state = "FAULT"
        self.publish_state()

    def step(self, dt):
        now_ns = time.time_ns()
        for m in self.r_cmd.take(N=16):
            if isinstance(m, StringStamped):
                self.command(m.string)
        moving = self.state == "ENABLED" and self.homed
        for m in self.r_servo.take(N=64):
            if not isinstance(m, JointState):
                continue
            self.servo_recv_ns.append(now_ns)
            self.servo_transit_ms.append((now_ns - stamp_ns(m.header.stamp)) / 1e6)
            if moving and len(m.position) == len(self.q):
                self.target = list(m.position)
                self.target_min = [min(a, b) for a, b in zip(self.target_min, self.target)]
                self.target_max = [max(a, b) for a, b in zip(self.target_max, self.target)]
            else:
                self.servo_ignored += 1
        for m in self.r_jaw.take(N=64):
            if isinstance(m, JointState) and moving and m.position:
                self.jaw_target = m.position[0]
        if self.home_done_at is not None and time.monotonic() >= self.home_done_at:
            self.home_done_at = None
            self.busy = False
            self.homed = True
            self.publish_state()
        a = 1.0 - math.exp(-dt / self.tau_s)
        for i, (q, t) in enumerate(zip(self.q, self.target)):
            nq = q + (t - q) * a
            self.dq[i] = (nq - q) / dt
            self.q[i] = nq
        self.jaw += (self.jaw_target - self.jaw) * a
        if self.silent:
            return
        h = Header(stamp=stamp_now())
        self.w_js.write(
            JointState(header=h, name=self.names, position=self.q, velocity=self.dq, effort=[0.0] * len(self.q))
        )
        self.w_jaw.write(JointState(header=h, name=["jaw"], position=[self.jaw], velocity=[], effort=[]))

    def stats(self):
        r = self.servo_recv_ns
        # The rate over the stretches the stream ran (gaps over 50 ms are idle time).
        span = sum(b - a for a, b in zip(r, r[1:]) if b - a <= 50e6)
        n = sum(1 for a, b in zip(r, r[1:]) if b - a <= 50e6)
        return {
            "servo_jp": len(r),
            "servo_jp_rate_hz": n / (span / 1e9) if span else None,
            "servo_jp_transit_p50_ms": pct(self.servo_transit_ms, 0.5),
            "servo_jp_transit_p99_ms": pct(self.servo_transit_ms, 0.99),
            "servo_ignored": self.servo_ignored,
            "target_min": self.target_min,
            "target_max": self.target_max,
            "state": self.state,
            "homed": self.homed,
        }


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--domain", type=int, required=True)
    p.add_argument("--ns", action="append", required=True, help="a CRTK namespace, once per arm")
    p.add_argument("--joints", required=True, help="joint names, comma-separated")
    p.add_argument("--q0", required=True, help="initial joints (rad), comma-separated")
    p.add_argument("--rate", type=float, default=500.0, help="measured_js rate (Hz)")
    p.add_argument("--tau-ms", type=float, default=5.0)
    a = p.parse_args()
    names = a.joints.split(",")
    q0 = [float(v) for v in a.q0.split(",")]
    if len(q0) != len(names):
        sys.exit("--q0 and --joints differ in length")
    dp = DomainParticipant(a.domain)
    arms = {ns: Arm(dp, ns, names, q0, a.tau_ms / 1e3) for ns in a.ns}
    out(ev="ready")
    period = 1.0 / a.rate
    nxt = time.monotonic()
    last = nxt
    while True:
        now = time.monotonic()
        dt = max(now - last, 1e-4)
        last = now
        for arm in arms.values():
            arm.step(dt)
        r, _, _ = select.select([sys.stdin], [], [], 0)
        if r:
            line = sys.stdin.readline()
            if not line:
                return
            words = line.split()
            if not words:
                continue
            cmd = words[0]
            if cmd == "quit":
                out(ev="stats", arms={ns: arm.stats() for ns, arm in arms.items()})
                return
            if cmd == "stats":
                out(ev="stats", arms={ns: arm.stats() for ns, arm in arms.items()})
            elif cmd == "fault" and len(words) >= 2 and words[1] in arms:
                arms[words[1]].fault(" ".join(words[2:]) or "fault")
            elif cmd == "silent" and len(words) >= 2 and words[1] in arms:
                arms[words[1]].silent = True
                out(ev="silent", ns=words[1])
        nxt += period
        d = nxt - time.monotonic()
        if d > 0:
            time.sleep(d)
        elif d < -0.1:
            nxt = time.monotonic()


if __name__ == "__main__":
    main()
