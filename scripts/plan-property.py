#!/usr/bin/env python3
"""The [plan-truth] property over random plans: a plan that validates is a plan the cell runs.

    scripts/plan-property.py --suture target/release/suture --count 200 --seed 5000 --out DIR

1. `suture plan random --count N --seed S --out DIR/plans`: N plans drawn the way a user makes
   them on the plan page (incision anywhere on the pad, any direction, 1-12 stitches, the page's
   bite range 0.1-3 cm, points dragged, the needle stand moved by up to 1 cm / 15 degrees), each
   validated by the same validation `PUT /api/v1/plan` runs (its report beside it).
2. The share that validates and the reasons of the rest (one count per plan and code).
3. Every plan that validates runs geometrically (no models) in one `suture serve` at
   `--sim-speed`: PUT, Go, wait; it must complete every stitch with entry and exit within 2 mm.
Prints the tables (markdown) and writes DIR/table.md; exits 1 when a valid plan failed to run.
"""

import argparse
import collections
import glob
import importlib.util
import json
import os
import statistics
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
spec = importlib.util.spec_from_file_location("sim_eval", os.path.join(HERE, "sim-eval.py"))
sim_eval = importlib.util.module_from_spec(spec)
spec.loader.exec_module(sim_eval)


def pct(xs, q):
    xs = sorted(xs)
    if not xs:
        return float("nan")
    return xs[min(len(xs) - 1, int(round(q * (len(xs) - 1))))]


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--suture", required=True)
    ap.add_argument("--count", type=int, default=200)
    ap.add_argument("--seed", type=int, default=5000)
    ap.add_argument("--sim-speed", type=float, default=200)
    ap.add_argument("--bite-max", type=float, default=3.0,
                    help="largest bite each side (cm): the page allows 3, the needle spans 0.85")
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    plans_dir = os.path.join(a.out, "plans")
    os.makedirs(a.out, exist_ok=True)
    t0 = time.time()
    subprocess.run([a.suture, "plan", "random", "--count", str(a.count), "--seed", str(a.seed),
                    "--bite-max", str(a.bite_max), "--out", plans_dir],
                   check=True, stdout=subprocess.DEVNULL)
    draw_s = time.time() - t0
    valid, reasons, stitch_counts = [], collections.Counter(), collections.Counter()
    for f in sorted(glob.glob(os.path.join(plans_dir, "plan-*.report.json"))):
        report = json.load(open(f))
        plan_file = f.replace(".report.json", ".json")
        if report["valid"]:
            valid.append(plan_file)
        else:
            for code in sorted({d["code"] + (f" ({d['primitive']})" if d.get("primitive") else "")
                                for d in report["diagnostics"]}):
                reasons[code] += 1
    lines = [f"## {a.count} random plans (seed {a.seed}, bites up to {a.bite_max} cm); "
             f"drawing + validating took {draw_s:.1f} s",
             "", f"validate: {len(valid)}/{a.count} ({100 * len(valid) / a.count:.0f} %)", "",
             "| reason (plans with at least one finding of it) | plans |", "|---|---|"]
    lines += [f"| {r} | {n} |" for r, n in reasons.most_common()]
    os.makedirs(os.path.join(a.out, "no-models"), exist_ok=True)
    srv = sim_eval.Server(a.suture, os.path.join(a.out, "no-models"), os.path.join(a.out, "data"),
                          a.sim_speed, os.path.join(a.out, "serve.log"), None)
    ok, failed, entry, exit_, stitches = 0, [], [], [], 0
    try:
        for f in valid:
            plan = json.load(open(f))
            n = len(plan["stitches"])
            done, completed, _, _, last_error, _, _ = sim_eval.run_plan(srv, plan, 900)
            _, task = srv.call("GET", "/task")
            errs = [(r.get("entry_error_m"), r.get("exit_error_m")) for r in task["stitch_results"]]
            within = done and completed == n and all(
                e is not None and x is not None and e <= 2e-3 and x <= 2e-3 for e, x in errs)
            if within:
                ok += 1
                stitches += n
                entry += [e for e, _ in errs]
                exit_ += [x for _, x in errs]
            else:
                failed.append((os.path.basename(f), completed, n, last_error))
            print(f"{os.path.basename(f)}: {'ok' if within else 'FAILED'} {completed}/{n}"
                  + ("" if within else f" ({last_error})"), file=sys.stderr)
    finally:
        srv.stop()
    lines += ["", f"run: {ok}/{len(valid)} valid plans completed ({stitches} stitches); "
              f"entry error median {1e3 * statistics.median(entry or [float('nan')]):.2f} mm, "
              f"p95 {1e3 * pct(entry, 0.95):.2f} mm; exit median "
              f"{1e3 * statistics.median(exit_ or [float('nan')]):.2f} mm, p95 {1e3 * pct(exit_, 0.95):.2f} mm"]
    if failed:
        lines += ["", "| plan | stitches done | last error |", "|---|---|---|"]
        lines += [f"| {f} | {c}/{n} | {e} |" for f, c, n, e in failed]
    text = "\n".join(lines)
    print(text)
    with open(os.path.join(a.out, "table.md"), "w") as fh:
        fh.write(text + "\n")
    sys.exit(1 if failed else 0)


if __name__ == "__main__":
    main()
