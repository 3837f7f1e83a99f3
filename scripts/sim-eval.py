#!/usr/bin/env python3
"""Success of learned models in the simulated cell, per primitive (issue 8).

    scripts/sim-eval.py --suture target/release/suture --plans DIR \
        --method geometric= --method promp=MODELS --method cnmp=MODELS [--held EXPORT]

For each method a real `suture serve` (empty model folder for `geometric`) runs every plan in
DIR (`suture demo plans` writes them: perturbed default plans, held out from the
demonstrations' seed) through the HTTP API: PUT /plan, POST /plan/go, poll /task until the run
is done or faults (then POST /task/reset). The server's `executing` log lines say which motion
ran on what (model or geometric, and how much it was slowed down); the run's recording gives
each primitive's time in the sim. With --held, `suture eval` adds each model's tip RMSE on
held-out demonstrations. Prints a Markdown table (stdlib only, no dependencies).
"""

import argparse
import collections
import json
import os
import re
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request

PAIRS = [
    ("approach", "primary"), ("grasp", "primary"), ("insert", "primary"),
    ("localize_tip", "primary"), ("pull_out", "secondary"), ("handover", "primary"),
    ("handover", "secondary"), ("knot", "primary"), ("knot", "secondary"),
]
# The one list in Python (tests/tests/e2e/primitive_lists.rs checks it against the Rust one).
PRIMITIVES = list(dict.fromkeys(p for p, _ in PAIRS))
ANSI = re.compile(r"\x1b\[[0-9;]*m")
EXECUTING = re.compile(
    r"executing activity=Primitive \{ kind: (\w+), stitch: (\d+) \} "
    r"sources=\[(\w+), (\w+)\] time_scale=([0-9.e+-]+)"
    r"(?: mean_w=\[([^\]]*)\])?")
# The supervisor's warning when a model was not used: `refused_models=[...]`, reasons quoted.
NOT_USED = re.compile(r"refused_models=\[(.*)\] outside_training_range=\[(.*)\]")
# A learned motion that takes the plan's joints through the plan's reconfiguration of the arm.
RECONFIGURED = re.compile(r'through a reconfiguration primitive="?(\w+)"? arm="?(\w+)"?')
REASONS = [("would miss its", "misses a key pose"),
           ("would take the needle", "grasps the needle off"), ("velocity limits", "blend too fast"),
           ("would leave the planned path", "leaves a fixed path"),
           ("the IK cannot follow", "retarget (IK) fails"),
           ("would end", "ends off the plan"),
           ("would wind the thread", "knot winds too little"),
           ("would break the clearance", "breaks the clearance"),
           ("outside", "outside training range"), ("learned", "limits")]


def reason_of(text):
    for needle, name in REASONS:
        if needle in text:
            return name
    return "other"


def mean_ws(text):
    """`Some(0.54), None` -> [0.54, None]."""
    out = []
    for part in (text or "").split(","):
        part = part.strip()
        m = re.match(r"Some\(([0-9.e+-]+)\)", part)
        out.append(float(m.group(1)) if m else None)
    return out


def snake(name):
    return re.sub(r"(?<!^)([A-Z])", r"_\1", name).lower()


class Server:
    def __init__(self, suture, models, data, sim_speed, log, blend_k, lfd=None):
        self.log_path = log
        self.log = open(log, "w")
        self.proc = subprocess.Popen(
            [suture, "serve", "--addr", "127.0.0.1:0", "--data-dir", data, "--models", models,
             "--sim-speed", str(sim_speed)] + ([] if blend_k is None else ["--blend-k", blend_k])
            + ([] if lfd is None else ["--lfd", lfd]),
            stdout=subprocess.PIPE, stderr=self.log, text=True,
            env={**os.environ, "RUST_LOG": "info", "SUTURE_TOKEN": "sim-eval"})
        first = self.proc.stdout.readline()
        url = next((w for w in first.split() if w.startswith("http://")), None)
        if url is None:
            self.proc.kill()
            sys.exit(f"sim-eval: `suture serve` did not start (first line {first!r}; see {log})")
        self.base = url.split("/?token=")[0] + "/api/v1"
        self.token = "sim-eval"
        self.offset = 0

    def call(self, method, path, body=None):
        data = None if body is None else json.dumps(body).encode()
        req = urllib.request.Request(self.base + path, data=data, method=method)
        req.add_header("Authorization", "Bearer " + self.token)
        if data is not None:
            req.add_header("Content-Type", "application/json")
        try:
            with urllib.request.urlopen(req, timeout=60) as r:
                return r.status, json.loads(r.read() or b"null")
        except urllib.error.HTTPError as e:
            return e.code, json.loads(e.read() or b"null")

    def new_log_lines(self):
        with open(self.log_path) as f:
            f.seek(self.offset)
            text = f.read()
            self.offset = f.tell()
        return [ANSI.sub("", line) for line in text.splitlines()]

    def stop(self):
        self.proc.terminate()
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
        self.log.close()


def run_plan(srv, plan, timeout_s):
    """One plan: returns (completed, stitches done, per-primitive list of executions)."""
    s, v = srv.call("PUT", "/plan", plan)
    if s != 200:
        raise RuntimeError(f"PUT /plan: {s} {v}")
    s, v = srv.call("POST", "/plan/go")
    if s != 202:
        raise RuntimeError(f"POST /plan/go: {s} {v}")
    until = time.time() + timeout_s
    while True:
        _, t = srv.call("GET", "/task")
        if t["phase"] == "done" or t["meta_state"] == "fault":
            break
        if time.time() > until:
            raise RuntimeError(f"the run did not finish in {timeout_s} s: {t}")
        time.sleep(0.2)
    done = t["phase"] == "done"
    executions = []
    refusals = collections.Counter()
    reconfigured = collections.Counter()
    for line in srv.new_log_lines():
        r = RECONFIGURED.search(line)
        if r:
            reconfigured[r.group(1)] += 1
        m = EXECUTING.search(line)
        if m:
            executions.append({
                "kind": snake(m.group(1)), "stitch": int(m.group(2)),
                "sources": [m.group(3).lower(), m.group(4).lower()],
                "time_scale": float(m.group(5)),
                "mean_w": mean_ws(m.group(6)),
            })
        n = NOT_USED.search(line)
        if n:
            for why in re.findall(r'"([^"]*)"', n.group(1)) + re.findall(r'"([^"]*)"', n.group(2)):
                refusals[reason_of(why.split(": ", 1)[-1] if "outside [" not in why else "outside")] += 1
    errors = [(r.get("entry_error_m"), r.get("exit_error_m")) for r in t.get("stitch_results", [])]
    # The recording: each primitive's span in simulated time.
    _, runs = srv.call("GET", "/runs")
    rec = runs["runs"][0]["recording_id"]
    for _ in range(100):
        _, r = srv.call("GET", f"/recordings/{rec}")
        if r["status"] != "recording":
            break
        time.sleep(0.1)
    spans = collections.defaultdict(list)
    for seg in r.get("segments_detail") or []:
        spans[seg["primitive"]].append(seg["end_s"] - seg["start_s"])
    if not done:
        srv.call("POST", "/task/reset")
        # Wait until the cell accepts a plan again.
        for _ in range(100):
            _, t2 = srv.call("GET", "/task")
            if "load" in t2.get("allowed", []):
                break
            time.sleep(0.1)
    return (done, t["completed_stitches"], executions, spans, t.get("last_error"), refusals,
            errors, reconfigured)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--suture", required=True)
    ap.add_argument("--plans", required=True)
    ap.add_argument("--method", action="append", required=True,
                    help="NAME=MODELS_DIR[@alone|@off|@BLEND_K] (no dir: the geometric plan; "
                         "alone/off: `suture serve --lfd`; a number: `--blend-k`)")
    ap.add_argument("--held", help="held-out export folder for `suture eval`")
    ap.add_argument("--sim-speed", type=float, default=200)
    ap.add_argument("--timeout", type=float, default=300)
    args = ap.parse_args()
    plans = sorted(os.path.join(args.plans, f) for f in os.listdir(args.plans)
                   if f.endswith(".json"))
    rows = {}
    runs = {}
    for spec in args.method:
        name, _, models = spec.partition("=")
        models, _, suffix = models.partition("@")
        lfd = suffix if suffix in ("alone", "off", "blend") else None
        blend_k = None if lfd else (suffix or None)
        work = tempfile.mkdtemp(prefix=f"sim-eval-{name}-")
        geometric = not models or lfd == "off"
        models = models or os.path.join(work, "no-models")
        os.makedirs(models, exist_ok=True)
        srv = Server(args.suture, models, os.path.join(work, "data"), args.sim_speed,
                     os.path.join(work, "server.log"), blend_k, lfd)
        stats = {p: collections.Counter() for p in PRIMITIVES}
        durations = {p: [] for p in PRIMITIVES}
        ws = {p: [] for p in PRIMITIVES}
        refused = collections.Counter()
        entry, exit_ = [], []
        completed = 0
        # Plans completed with every motion of every modelled arm on the model.
        all_model = 0
        t0 = time.time()
        try:
            for path in plans:
                with open(path) as f:
                    plan = json.load(f)
                done, stitches, execs, spans, err, why, errs, reconf = run_plan(
                    srv, plan, args.timeout)
                completed += done
                for p, k in reconf.items():
                    if p in stats:
                        stats[p]["reconfigured"] += k
                refused.update(why)
                for e_in, e_out in errs:
                    if e_in is not None:
                        entry.append(e_in * 1e3)
                    if e_out is not None:
                        exit_.append(e_out * 1e3)
                on_model = [all(e["sources"][{"primary": 0, "secondary": 1}[a]] == "model"
                                for (p, a) in PAIRS if p == e["kind"]) for e in execs]
                all_model += bool(done and execs and all(on_model))
                for i, e in enumerate(execs):
                    st = stats[e["kind"]]
                    st["attempts"] += 1
                    failed = (not done) and i == len(execs) - 1
                    st["failures"] += failed
                    arms = [a for (p, a) in PAIRS if p == e["kind"]]
                    idx = {"primary": 0, "secondary": 1}
                    if all(e["sources"][idx[a]] == "model" for a in arms):
                        st["model"] += 1
                    ws[e["kind"]].extend(w for w in e.get("mean_w", []) if w is not None)
                    if e["time_scale"] > 1.0:
                        st["slowed"] += 1
                for p, ds in spans.items():
                    if p in durations:
                        durations[p].extend(ds)
                print(f"{name} {os.path.basename(path)}: {'done' if done else 'FAULT'} "
                      f"{stitches} stitches {'' if done else err}", file=sys.stderr)
        finally:
            srv.stop()
        runs[name] = (completed, len(plans), time.time() - t0, refused, entry, exit_,
                      None if geometric else all_model)
        rows[name] = (stats, durations, ws)
    tip = collections.defaultdict(dict)
    gen = collections.defaultdict(dict)
    if args.held:
        for spec in args.method:
            name, _, models = spec.partition("=")
            models = models.partition("@")[0]
            if not models:
                continue
            out = subprocess.run([args.suture, "eval", "--models", models, "--data", args.held,
                                  "--json"], capture_output=True, text=True)
            try:
                reports = json.loads(out.stdout)
            except json.JSONDecodeError:
                sys.exit(f"sim-eval: `suture eval` of {models} failed: {out.stderr.strip()}")
            for r in reports:
                if "error" in r:
                    print(f"sim-eval: {name} {r.get('model')}: {r['error']}", file=sys.stderr)
                    continue
                tip[name][r["primitive"]] = tip[name].get(r["primitive"], []) + [r["tip_rmse_mm"]]
                gen[name][r["primitive"]] = gen[name].get(r["primitive"], []) + [
                    r["generation_4000x_ms"]]
    print(f"{len(plans)} held-out plans from {args.plans}, sim speed {args.sim_speed}x\n")
    def quantile(xs, q):
        xs = sorted(xs)
        return xs[min(len(xs) - 1, int(round(q * (len(xs) - 1))))] if xs else float("nan")

    print("| method | whole plans completed | of them every motion on the model | entry error "
          "median / p95 mm | exit error median / p95 mm | models not used, by reason "
          "| wall time s |")
    print("|---|---|---|---|---|---|---|")
    for name, (c, n, wall, refused, entry, exit_, all_model) in runs.items():
        why = ", ".join(f"{k} {v}" for k, v in refused.most_common()) or "-"
        every = "-" if all_model is None else all_model
        print(f"| {name} | {c}/{n} | {every} | {quantile(entry, 0.5):.2f} / "
              f"{quantile(entry, 0.95):.2f} | {quantile(exit_, 0.5):.2f} / {quantile(exit_, 0.95):.2f} | {why} | {wall:.0f} |")
    print()
    print("| primitive | method | runs | succeeded | on the model | through the plan's "
          "reconfiguration | mean w | slowed down | mean time in sim s | tip RMSE vs held-out "
          "demos mm | generation of 4000 steps ms |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for p in PRIMITIVES:
        for name, (stats, durations, ws) in rows.items():
            st = stats[p]
            n = st["attempts"]
            ok = n - st["failures"]
            ds = durations[p]
            mean = f"{sum(ds) / len(ds):.2f}" if ds else "-"
            rm = tip.get(name, {}).get(p)
            rm = "/".join(f"{x:.1f}" for x in rm) if rm else "-"
            g = gen.get(name, {}).get(p)
            g = "/".join(f"{x:.2f}" for x in g) if g else "-"
            pct = f"{100.0 * ok / n:.0f} %" if n else "-"
            mw = f"{sum(ws[p]) / len(ws[p]):.2f}" if ws[p] else "-"
            print(f"| {p} | {name} | {n} | {ok} ({pct}) | {st['model']} | {st['reconfigured']} "
                  f"| {mw} | {st['slowed']} "
                  f"| {mean} | {rm} | {g} |")


if __name__ == "__main__":
    main()
