// Execution monitor: the state machine with the current phase, stitch progress, live joint plots
// of both arms, manipulability and cost H, the force cue (all from the stream), the simulated
// world (needle holder, tissue entry/exit, knot), the 3D view; pause/resume/abort.

import { ApiError, describe, get, post } from "../lib/api";
import { clear, fmt, h, type Page, toast } from "../lib/dom";
import { LivePlot } from "../lib/plots";
import { jointLabels, type RobotModelJson } from "../lib/robotModel";
import { bus, live, setTask } from "../lib/store";
import { describeSources } from "../lib/sources";
import { refreshTask } from "../lib/stream";
import { ARMS, PHASES, PRIMITIVES, type ArmName, type Plan, type RobotView, type ServerEvent, type TaskView, type Telemetry } from "../lib/types";

const JOINTS = ["j1", "j2", "j3", "j4", "j5", "j6", "j7", "roll", "pitch", "yaw"];

const ACTIONS: { event: string; path: string; label: string; title: string }[] = [
  { event: "home", path: "/task/home", label: "Home", title: "Move both arms to the home configuration" },
  { event: "go", path: "/plan/go", label: "Go", title: "Run every remaining stitch of the loaded plan" },
  { event: "pause", path: "/task/pause", label: "Pause", title: "Hold the running motion" },
  { event: "resume", path: "/task/resume", label: "Resume", title: "Continue the held motion" },
  { event: "abort", path: "/task/abort", label: "Abort", title: "Stop the running primitive (not applied; can be retried)" },
  { event: "reset", path: "/task/reset", label: "Reset", title: "Clear a fault; the current stitch restarts" },
];

export class MonitorPage implements Page {
  private offs: (() => void)[] = [];
  private plots: Partial<Record<string, LivePlot>> = {};
  private cell: import("../lib/cell3d").CellView | null = null;
  private phaseEls = new Map<string, HTMLElement>();
  private actionBtns = new Map<string, HTMLButtonElement>();
  private info!: HTMLElement;
  private stitchStrip!: HTMLElement;
  private trajBar!: HTMLElement;
  private forceBox!: HTMLElement;
  private worldBox!: HTMLElement;
  private lastForce = 0;
  private robotTimer: number | null = null;
  private robot: RobotView | null = null;
  private lastPlot = 0;
  private fkNote!: HTMLElement;
  private primitiveSelect!: HTMLSelectElement;
  private disposed = false;
  /** The last `executing` event: what the running (or last) motion runs on. */
  private lastExec: ServerEvent | null = null;

  mount(root: HTMLElement): void {
    root.appendChild(this.build());
    void this.init3d();
    this.makePlots();
    this.offs.push(bus.on("task", (t) => this.renderTask(t)));
    this.offs.push(bus.on("telemetry", (t) => this.onTelemetry(t)));
    this.offs.push(bus.on("event", (e) => {
      if (e.kind === "plan_loaded") void this.loadPlan();
      if (e.kind === "executing") {
        this.lastExec = e;
        const refused = Array.isArray(e.refused_models) ? (e.refused_models as string[]) : [];
        if (refused.length) toast(`Model refused, geometric motion used: ${refused.join("; ")}`, "error", 8000);
        const outside = Array.isArray(e.outside_training_range) ? (e.outside_training_range as string[]) : [];
        if (outside.length) toast(`Outside the model's training range, geometric motion used: ${outside.join("; ")}`, "error", 8000);
        this.renderInfo(live.task);
      }
      if (e.kind === "planning_failed") toast(`Planning failed: ${String(e.message ?? "")}`, "error", 8000);
      if (e.kind === "run_finished") toast(`Run ${String(e.run_id)} ${String(e.outcome)}`, e.outcome === "completed" ? "ok" : "error", 8000);
    }));
    if (live.task) this.renderTask(live.task);
    void this.loadPlan();
    this.pollRobot();
  }

  unmount(): void {
    this.disposed = true;
    this.offs.forEach((f) => f());
    if (this.robotTimer !== null) window.clearTimeout(this.robotTimer);
    Object.values(this.plots).forEach((p) => p?.destroy());
    this.cell?.dispose();
  }

  private build(): HTMLElement {
    const machine = h("div", { class: "machine", "data-testid": "state-machine" });
    for (const p of PHASES) {
      const el = h("div", { class: "state", "data-state": p }, p.replace("_", " "));
      this.phaseEls.set(p, el);
      machine.appendChild(el);
    }
    const actions = h("div", { class: "actions" });
    for (const a of ACTIONS) {
      const b = h("button", { class: `btn${a.event === "abort" ? " warn" : ""}`, title: a.title, "data-testid": `${a.event}-action`, onclick: () => void this.act(a.path, a.label) }, a.label);
      this.actionBtns.set(a.event, b);
      actions.appendChild(b);
    }
    this.primitiveSelect = h("select", { "data-testid": "primitive-select", title: "A single primitive, for debugging" },
      ...PRIMITIVES.map((k) => h("option", { value: k }, k)));
    const primBtn = h("button", { class: "btn small", onclick: () => void this.primitive() }, "Run primitive");
    this.info = h("dl", { class: "info" });
    this.stitchStrip = h("div", { class: "stitch-strip", "data-testid": "stitch-strip" });
    this.trajBar = h("div", { class: "traj-bar" }, h("span", { class: "fill" }));
    this.forceBox = h("div", { class: "force-box", "data-testid": "force-cue" });
    this.worldBox = h("dl", { class: "info", "data-testid": "world-info" });
    this.fkNote = h("div", { class: "fk-note muted", "data-testid": "fk-note" });
    const view = h("div", { class: "view3d", "data-testid": "view-3d" });

    return h(
      "div",
      { class: "monitor-page" },
      h(
        "section",
        { class: "panel mon-state" },
        h("h2", {}, "Task"),
        machine,
        h("div", { class: "row" }, h("span", { class: "label" }, "stitches"), this.stitchStrip),
        h("div", { class: "row" }, h("span", { class: "label" }, "motion"), this.trajBar),
        actions,
        h("div", { class: "actions secondary" }, this.primitiveSelect, primBtn),
        this.info,
        h("h3", {}, "Force cue"),
        this.forceBox,
        h("h3", {}, "World"),
        this.worldBox,
      ),
      h("section", { class: "panel mon-view" }, h("h2", {}, "Cell"), view, this.fkNote),
      h(
        "section",
        { class: "panel mon-plots" },
        h("h2", {}, "Live"),
        h("div", { class: "plot", "data-plot": "q-primary" }),
        h("div", { class: "plot", "data-plot": "q-secondary" }),
        h("div", { class: "plot", "data-plot": "mu" }),
        h("div", { class: "plot", "data-plot": "cost" }),
        h("div", { class: "plot", "data-plot": "force" }),
      ),
    );
  }

  private async init3d(): Promise<void> {
    const el = document.querySelector<HTMLElement>("[data-testid=view-3d]");
    if (!el) return;
    try {
      const { CellView } = await import("../lib/cell3d");
      if (this.disposed) return;
      this.cell = new CellView(el);
      await this.loadPlan();
    } catch (e) {
      el.appendChild(h("div", { class: "no-webgl" }, `The 3D view needs WebGL, which this browser does not offer (${describe(e)}).`));
    }
  }

  private async loadPlan(): Promise<void> {
    try {
      const plan = await get<Plan>("/plan");
      this.cell?.setPlan(plan);
      if (live.telemetry) this.cell?.update(live.telemetry, live.task);
    } catch {
      /* the header shows the connection state */
    }
  }

  private makePlots(): void {
    const at = (k: string) => document.querySelector<HTMLElement>(`[data-plot=${k}]`)!;
    // The panda-wrist's 10 until the cell's robot model says which joints the arms have.
    this.plots.qp = new LivePlot(at("q-primary"), { title: "primary joints q (rad)", series: JOINTS });
    this.plots.qs = new LivePlot(at("q-secondary"), { title: "secondary joints q (rad)", series: JOINTS });
    void this.labelJoints();
    this.plots.mu = new LivePlot(at("mu"), { title: "manipulability μ", series: ["primary", "secondary"], colors: ["#3b82f6", "#f59e0b"], capacity: 600 });
    this.plots.cost = new LivePlot(at("cost"), { title: "cost H (joint limits + singularity)", series: ["primary", "secondary"], colors: ["#3b82f6", "#f59e0b"], capacity: 600 });
    this.plots.force = new LivePlot(at("force"), { title: "|external force| (N)", series: ["primary", "secondary"], colors: ["#3b82f6", "#f59e0b"] });
  }

  /** Rebuilds the joint plots with the served robot model's joint names (a cell of dVRK PSMs
   * has 6 joints, its insertion in m), so a shorter arm has no empty series. */
  private async labelJoints(): Promise<void> {
    try {
      const model = await get<RobotModelJson>("/robot/model");
      if (this.disposed) return;
      const at = (k: string) => document.querySelector<HTMLElement>(`[data-plot=${k}]`);
      for (const [key, arm, plot] of [["q-primary", "primary", "qp"], ["q-secondary", "secondary", "qs"]] as const) {
        const labels = jointLabels(model, arm);
        const el = at(key);
        if (!el || labels.length === 0 || labels.join() === JOINTS.join()) continue;
        const unit = labels.some((l) => l.endsWith("(m)")) ? "rad; m where marked" : "rad";
        this.plots[plot]?.destroy();
        clear(el);
        this.plots[plot] = new LivePlot(el, { title: `${arm} joints q (${unit})`, series: labels });
      }
    } catch {
      /* the default labels stay; the header shows the connection state */
    }
  }

  private onTelemetry(t: Telemetry): void {
    this.cell?.update(t, live.task);
    const now = performance.now();
    if (now - this.lastPlot >= 20) {
      this.lastPlot = now;
      const x = t.sim_time_s;
      this.plots.qp?.push(x, t.arms.primary?.q ?? []);
      this.plots.qs?.push(x, t.arms.secondary?.q ?? []);
      const f = (a: ArmName) => {
        const w = t.arms[a]?.wrench_estimated;
        return w ? Math.hypot(w[0]!, w[1]!, w[2]!) : Number.NaN;
      };
      this.plots.force?.push(x, [f("primary"), f("secondary")]);
      // mu and H come with the stream (null until the server's first computation).
      if (t.arms.primary?.mu != null) this.plots.mu?.push(x, ARMS.map((a) => t.arms[a]?.mu ?? Number.NaN));
      if (t.arms.primary?.H != null) this.plots.cost?.push(x, ARMS.map((a) => t.arms[a]?.H ?? Number.NaN));
    }
    if (now - this.lastForce >= 200) {
      this.lastForce = now;
      this.renderForce();
      this.renderWorld(t);
    }
    (this.trajBar.firstChild as HTMLElement).style.width = `${Math.round((t.executing !== null ? t.progress : 0) * 100)}%`;
    this.trajBar.classList.toggle("held", t.held);
    this.trajBar.classList.toggle("braked", t.braked);
    if (this.cell?.fkError !== null && this.cell?.fkError !== undefined) {
      const mm = this.cell.fkError * 1000;
      this.fkNote.textContent = `Arms drawn from streamed joint angles (browser FK; tip within ${fmt(mm, 2)} mm of the server's). Drag to orbit, wheel to zoom.`;
      this.fkNote.classList.toggle("bad", mm > 1);
    }
  }

  /** GET /robot once a second for the backend and IK mode; mu, H, the force cue and the world
   * come with the stream. Without the stream the polled values stand in (5 Hz). */
  private pollRobot(): void {
    const tick = async () => {
      try {
        const r = await get<RobotView>("/robot");
        this.robot = r;
        if (!live.connected) {
          this.plots.mu?.push(r.sim_time_s, ARMS.map((a) => r.arms[a]?.mu ?? Number.NaN));
          this.plots.cost?.push(r.sim_time_s, ARMS.map((a) => r.arms[a]?.H ?? Number.NaN));
          // The 3D view follows the polled joints.
          this.cell?.update({ type: "telemetry", seq: r.seq, sim_time_s: r.sim_time_s, braked: r.braked, executing: null, progress: 0, held: false, arms: { primary: { ...r.arms.primary, blend_w: null }, secondary: { ...r.arms.secondary, blend_w: null } }, world: r.world ?? null }, live.task);
          this.renderForce();
        }
        this.renderInfo(live.task);
      } catch (e) {
        if (e instanceof ApiError && e.status === 401) return;
      }
      if (!this.disposed) this.robotTimer = window.setTimeout(tick, live.connected ? 1000 : 200);
    };
    void tick();
  }

  private renderForce(): void {
    clear(this.forceBox);
    for (const a of ARMS) {
      const polled = this.robot?.arms[a];
      const streamed = live.connected ? live.telemetry?.arms[a] : undefined;
      const arm = { mu: streamed?.mu ?? polled?.mu, H: streamed?.H ?? polled?.H, ik_mode: polled?.ik_mode };
      const cue = streamed?.force_cue_base ?? polled?.force_cue_base;
      const w = live.telemetry?.arms[a]?.wrench_estimated ?? polled?.wrench_estimated;
      const vec = cue && cue.length >= 3 ? cue : null;
      const mag = vec ? Math.hypot(vec[0]!, vec[1]!, vec[2]!) : null;
      // Top view arrow (x right, y up) of the force cue; its length saturates at 5 N.
      const k = mag ? Math.min(1, mag / 5) * 26 / (mag || 1) : 0;
      const arrow = h("div", { class: "cue-arrow" });
      arrow.innerHTML = `<svg viewBox="-32 -32 64 64" width="64" height="64"><circle r="30" fill="none" stroke="#d1d5db"/>${
        vec && mag! * k > 4 ? `<line x1="0" y1="0" x2="${vec[0]! * k}" y2="${-vec[1]! * k}" stroke="${a === "primary" ? "#3b82f6" : "#f59e0b"}" stroke-width="3" marker-end="url(#ah)"/>` : `<circle r="2" fill="#9ca3af"/>`
      }<defs><marker id="ah" markerWidth="6" markerHeight="6" refX="3" refY="3" orient="auto"><path d="M0,0 L6,3 L0,6 z" fill="#111827"/></marker></defs></svg>`;
      this.forceBox.appendChild(
        h(
          "div",
          { class: "force-arm" },
          arrow,
          h(
            "div",
            {},
            h("strong", {}, a),
            h("div", { "data-testid": `force-cue-${a}` }, `cue F: ${vec ? `${fmt(vec[0])}, ${fmt(vec[1])}, ${fmt(vec[2])} N (base axes)` : "–"}`),
            h("div", {}, `μ ${fmt(arm?.mu, 4)} · H ${fmt(arm?.H, 4)} · IK ${arm?.ik_mode ?? "–"}`),
            h("div", { class: "muted" }, `ext. wrench F: ${w ? `${fmt(w[0])}, ${fmt(w[1])}, ${fmt(w[2])} N` : "–"}`),
          ),
        ),
      );
    }
  }

  private renderWorld(t: Telemetry): void {
    clear(this.worldBox);
    const w = t.world;
    if (!w) {
      this.worldBox.append(
        h("dt", {}, "world"),
        h("dd", {}, "– (the backend has no simulated world)"),
        h("dt", {}, "success checks"),
        h("dd", { "data-testid": "success-checks" }, "joint settle only (no world to check)"),
      );
      return;
    }
    const mm = (p: number[] | null) => (p ? p.map((v) => fmt(v * 1000, 1)).join(", ") + " mm" : "–");
    const task = live.task;
    const res = task && task.stitch !== null ? task.stitch_results?.[task.stitch] : undefined;
    const err = (e: number | null | undefined) => (e === null || e === undefined ? "–" : `${fmt(e * 1000, 2)} mm`);
    const rows: [string, string][] = [
      ["needle held by", w.holder ?? "nothing"],
      ["tip in tissue", w.tip_in_tissue ? "yes" : "no"],
      ["last entry", mm(w.entry_m)],
      ["last exit", mm(w.exit_m)],
      ["entry / exit error", `${err(res?.entry_error_m)} / ${err(res?.exit_error_m)}`],
      ["imaged tip", mm(w.imaged_tip_m)],
      ["knot", `${fmt(w.thread_loops, 2)} loops, pulled ${fmt(w.knot_pull_m * 1000, 1)} mm`],
    ];
    for (const [k, v] of rows) this.worldBox.append(h("dt", {}, k), h("dd", {}, v));
  }

  private renderTask(t: TaskView): void {
    const order = PHASES.indexOf(t.phase);
    this.phaseEls.forEach((el, p) => {
      const i = PHASES.indexOf(p as TaskView["phase"]);
      el.classList.toggle("current", p === t.phase);
      el.classList.toggle("past", i < order && p !== "idle");
      el.classList.toggle("fault", p === t.phase && t.meta_state === "fault");
      el.classList.toggle("paused", p === t.phase && t.meta_state === "paused");
    });
    const allowed = new Set<string>(t.allowed ?? []);
    this.actionBtns.forEach((b, ev) => (b.disabled = !allowed.has(ev)));
    clear(this.stitchStrip);
    for (let i = 0; i < t.total_stitches; i++) {
      const cls = i < t.completed_stitches ? "done" : i === t.stitch && t.phase !== "idle" && t.phase !== "done" ? "current" : "";
      this.stitchStrip.appendChild(h("span", { class: `sq ${cls}`, title: `stitch ${i + 1}` }, String(i + 1)));
    }
    const exp = t.expected_primitive;
    if (exp && exp.activity === "primitive") this.primitiveSelect.value = exp.kind;
    this.renderInfo(t);
  }

  private renderInfo(t: TaskView | null): void {
    if (!t) return;
    clear(this.info);
    const running = t.running ? (t.running.activity === "homing" ? "homing" : `${t.running.kind} (stitch ${t.running.stitch + 1})`) : "nothing";
    const rows: [string, string][] = [
      ["meta-state", t.meta_state],
      ["stitch", t.stitch === null ? "–" : `${t.stitch + 1} of ${t.total_stitches}`],
      ["completed", `${t.completed_stitches} / ${t.total_stitches}`],
      ["needle holder", t.needle_holder],
      ["running", running],
      ["run", t.run_id ? `#${t.run_id}${t.run_outcome ? ` (${t.run_outcome})` : " (running)"}` : "–"],
      ["homed", t.homed === undefined ? "–" : t.homed ? "yes" : "no"],
      ["allowed", (t.allowed ?? []).join(", ") || "–"],
    ];
    if (this.robot) rows.push(["backend", `${this.robot.backend} · ${this.robot.robot} · sim ${fmt(this.robot.sim_time_s, 1)} s`]);
    for (const [k, v] of rows) this.info.append(h("dt", {}, k), h("dd", {}, v));
    this.info.append(h("dt", {}, "motion source"), h("dd", { "data-testid": "motion-sources", title: "What the running (or last) motion runs on: a learned model blended with the plan, or the plan's geometric motion" }, describeSources(this.lastExec)));
    if (t.last_error) this.info.append(h("dt", { class: "bad" }, "last error"), h("dd", { class: "bad" }, t.last_error));
  }

  private async act(path: string, label: string): Promise<void> {
    try {
      const r = await post<{ task?: TaskView; run_id?: number }>(path);
      if (r?.task) setTask(r.task);
      if (r?.run_id) toast(`Run ${r.run_id} started`, "ok");
    } catch (e) {
      toast(`${label}: ${describe(e)}`, "error", 8000);
    } finally {
      refreshTask();
    }
  }

  private async primitive(): Promise<void> {
    const kind = this.primitiveSelect.value;
    const stitch = live.task?.stitch ?? 0;
    try {
      await post(`/primitives/${kind}`, { stitch });
      toast(`${kind} for stitch ${stitch + 1} accepted`, "ok");
    } catch (e) {
      toast(`${kind}: ${describe(e)}`, "error", 8000);
    } finally {
      refreshTask();
    }
  }
}

