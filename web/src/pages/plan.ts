// Plan page: the tissue pad (or a calibrated photo) with the 0.5 cm grid, the incision and the
// stitches on the left, drag to move; count, spacing, bite, the coordinate table, Validate,
// Optimise and Go on the right. Every edit redraws at once and is re-validated by the server
// shortly after (its diagnostics mark the invalid stitches with their reason).

import { ApiError, describe, get, post, put } from "../lib/api";
import { clear, fmt, h, type Page, s, toast } from "../lib/dom";
import {
  addStitchInGap,
  dist,
  dragPoint,
  dragStitch,
  fitPlanToPhoto,
  gridLines,
  layoutCount,
  layoutSpacing,
  meanBite,
  meanSpacing,
  movePoint,
  removeStitch,
  screenToView,
  snapAll,
  tidy,
  twoPointScale,
  type ViewBox,
  withBite,
} from "../lib/geometry";
import { bus, live } from "../lib/store";
import { refreshTask } from "../lib/stream";
import type { Diagnostic, Plan, PlanLoaded, PointKind, Report, Stitch, TaskView, Vec2 } from "../lib/types";
import { navigate } from "../router";

interface Photo {
  url: string;
  width_px: number;
  height_px: number;
  name: string;
}

type Drag =
  | { kind: "point"; stitch: number; point: PointKind; at: Vec2; pointer: Vec2; moved: boolean }
  | { kind: "stitch"; stitch: number; at: Stitch; pointer: Vec2; moved: boolean }
  | { kind: "incision"; end: "start_cm" | "end_cm"; at: Vec2; pointer: Vec2; moved: boolean };

const MARGIN = 0.6; // cm around the pad in the view

/** Session-wide editor state, kept across page switches. */
const editor: {
  plan: Plan | null;
  serverPlan: Plan | null;
  report: Report | null;
  reportFor: string | null;
  photo: Photo | null;
  snap: boolean;
  live: boolean;
  undo: Plan[];
  redo: Plan[];
} = { plan: null, serverPlan: null, report: null, reportFor: null, photo: null, snap: true, live: true, undo: [], redo: [] };

export class PlanPage implements Page {
  private svg!: SVGSVGElement;
  private layers!: { pad: SVGGElement; grid: SVGGElement; incision: SVGGElement; stitches: SVGGElement; calib: SVGGElement };
  private table!: HTMLTableSectionElement;
  private summary!: HTMLElement;
  private countInput!: HTMLInputElement;
  private spacingInput!: HTMLInputElement;
  private biteInput!: HTMLInputElement;
  private sideSelect!: HTMLSelectElement;
  private goButton!: HTMLButtonElement;
  private validateButton!: HTMLButtonElement;
  private optimizeButton!: HTMLButtonElement;
  private calibPanel!: HTMLElement;
  private drag: Drag | null = null;
  private validateTimer: number | null = null;
  private validateSeq = 0;
  private calibPoints: Vec2[] | null = null;
  private offs: (() => void)[] = [];
  private hovered: number | null = null;
  private busy = false;
  /** View units per centimetre: the drawing keeps its marks' sizes whatever the pad's size. */
  private k = 1;

  mount(root: HTMLElement): void {
    root.appendChild(this.build());
    this.offs.push(bus.on("task", (t) => this.onTask(t)));
    this.offs.push(bus.on("event", (e) => {
      if (e.kind === "plan_loaded") void this.loadServerPlan(false);
    }));
    window.addEventListener("keydown", this.onKey);
    if (editor.plan) this.renderAll();
    void this.loadServerPlan(!editor.plan);
  }

  unmount(): void {
    this.offs.forEach((f) => f());
    window.removeEventListener("keydown", this.onKey);
    if (this.validateTimer !== null) window.clearTimeout(this.validateTimer);
  }

  // -------------------------------------------------------------------------------- data

  private async loadServerPlan(replaceLocal: boolean): Promise<void> {
    try {
      const p = await get<Plan>("/plan");
      editor.serverPlan = p;
      if (replaceLocal || !editor.plan) {
        editor.plan = structuredClone(p);
        this.renderAll();
        this.scheduleValidate(0);
      }
      this.renderSummary();
    } catch (e) {
      if (!(e instanceof ApiError && e.status === 401)) toast(`Loading the plan failed: ${describe(e)}`, "error");
    }
  }

  private get plan(): Plan {
    return editor.plan!;
  }

  /** Applies an edit: records undo, redraws, re-validates. */
  private edit(next: Plan, opts: { record?: boolean } = {}): void {
    if (opts.record !== false && editor.plan) {
      editor.undo.push(editor.plan);
      if (editor.undo.length > 100) editor.undo.shift();
      editor.redo = [];
    }
    editor.plan = next;
    this.renderAll();
    this.scheduleValidate();
  }

  private scheduleValidate(delay = 250): void {
    if (!editor.live && delay > 0) return;
    if (this.validateTimer !== null) window.clearTimeout(this.validateTimer);
    this.validateTimer = window.setTimeout(() => {
      this.validateTimer = null;
      void this.validate(false);
    }, delay);
  }

  private async validate(explicit: boolean): Promise<Report | null> {
    if (!editor.plan) return null;
    const seq = ++this.validateSeq;
    const snapshot = JSON.stringify(editor.plan);
    if (explicit) this.setBusy(this.validateButton, true);
    try {
      const report = await post<Report>("/plan/validate", editor.plan);
      if (seq !== this.validateSeq) return report; // a newer edit is being checked
      editor.report = report;
      editor.reportFor = snapshot;
      this.renderAll();
      if (explicit) {
        toast(
          report.valid ? "The plan is valid" : `The plan has ${report.diagnostics.length} finding(s)`,
          report.valid ? "ok" : "error",
        );
      }
      return report;
    } catch (e) {
      if (explicit) toast(`Validation failed: ${describe(e)}`, "error");
      return null;
    } finally {
      if (explicit) this.setBusy(this.validateButton, false);
    }
  }

  private async optimise(): Promise<void> {
    this.setBusy(this.optimizeButton, true);
    try {
      const res = await post<{
        plan?: Plan;
        costs?: { stitch: number; before: number; after: number }[];
        before_total?: number;
        after_total?: number;
      } & Partial<Plan>>("/plan/optimize", editor.plan);
      const plan = res.plan ?? (res.stitches ? (res as Plan) : null);
      if (!plan) throw new Error("the server's answer holds no plan");
      this.edit(plan);
      const b = res.before_total, a = res.after_total;
      toast(
        b !== undefined && a !== undefined
          ? `Optimised: summed cost H ${fmt(b, 3)} → ${fmt(a, 3)} (undo with Ctrl+Z)`
          : "Optimised (undo with Ctrl+Z)",
        "ok",
        8000,
      );
    } catch (e) {
      if (e instanceof ApiError && e.status === 422) this.showDiagnostics(e);
      if (e instanceof ApiError && e.missing) toast("Optimisation is not available on this server yet (POST /api/v1/plan/optimize: 404)", "error", 8000);
      else toast(`Optimisation failed: ${describe(e)}`, "error", 8000);
    } finally {
      this.setBusy(this.optimizeButton, false);
    }
  }

  private async go(): Promise<void> {
    this.setBusy(this.goButton, true);
    try {
      const loaded = await put<PlanLoaded>("/plan", editor.plan);
      editor.serverPlan = loaded.plan ?? editor.plan;
      if (loaded.report) {
        editor.report = loaded.report;
        editor.reportFor = JSON.stringify(editor.plan);
      }
      const run = await post<{ run_id?: number }>("/plan/go");
      toast(`Run ${run.run_id ?? ""} started: ${this.plan.stitches.length} stitches`, "ok");
      refreshTask();
      navigate("monitor");
    } catch (e) {
      if (e instanceof ApiError && e.status === 422) {
        this.showDiagnostics(e);
        toast(`Not started: ${e.message}`, "error", 8000);
      } else {
        toast(`Not started: ${describe(e)}`, "error", 8000);
      }
    } finally {
      this.setBusy(this.goButton, false);
      this.onTask(live.task);
    }
  }

  /** A 422's per-stitch diagnostics become the current report. */
  private showDiagnostics(e: ApiError): void {
    const details = e.details as { diagnostics?: Diagnostic[] } | null;
    if (!details?.diagnostics) return;
    editor.report = { valid: false, diagnostics: details.diagnostics };
    editor.reportFor = JSON.stringify(editor.plan);
    this.renderAll();
  }

  private setBusy(b: HTMLButtonElement, on: boolean): void {
    b.classList.toggle("busy", on);
    b.disabled = on || (b === this.goButton && !this.canGo(live.task));
    this.busy = on;
  }

  private canGo(t: TaskView | null): boolean {
    if (!t) return true;
    if (t.meta_state === "fault" || t.meta_state === "paused") return false;
    return !t.running && !(t.auto && t.phase !== "done");
  }

  private onTask(t: TaskView | null): void {
    if (!this.goButton) return;
    if (!this.busy) this.goButton.disabled = !this.canGo(t);
    this.goButton.title = !t || this.canGo(t)
      ? "Load this plan into the cell and run every stitch"
      : t.meta_state === "fault"
        ? "The cell is in fault: release the e-stop and reset first"
        : "A run is in progress";
    this.renderStitchStates();
  }

  // -------------------------------------------------------------------------------- layout

  private build(): HTMLElement {
    this.svg = s("svg", {
      class: "plan-svg",
      "data-testid": "plan-view",
      preserveAspectRatio: "xMidYMid meet",
      role: "img",
      "aria-label": "Tissue pad with the suture plan",
    });
    const defs = s(
      "defs",
      {},
      s(
        "radialGradient",
        { id: "tissue-fill", cx: "50%", cy: "45%", r: "75%" },
        s("stop", { offset: "0%", "stop-color": "#f4c3b5" }),
        s("stop", { offset: "70%", "stop-color": "#e9a896" }),
        s("stop", { offset: "100%", "stop-color": "#d68c7a" }),
      ),
      s(
        "pattern",
        { id: "tissue-fibres", width: "1.3", height: "0.9", patternUnits: "userSpaceOnUse", patternTransform: "rotate(8)" },
        s("path", { d: "M0 0.3 Q0.65 0.1 1.3 0.35 M0 0.75 Q0.6 0.6 1.3 0.8", stroke: "#c97a69", "stroke-width": "0.02", fill: "none", opacity: "0.5" }),
      ),
    );
    this.layers = {
      pad: s("g", { class: "layer-pad" }),
      grid: s("g", { class: "layer-grid" }),
      incision: s("g", { class: "layer-incision" }),
      stitches: s("g", { class: "layer-stitches" }),
      calib: s("g", { class: "layer-calib" }),
    };
    this.svg.append(defs, this.layers.pad, this.layers.grid, this.layers.incision, this.layers.stitches, this.layers.calib);
    this.svg.addEventListener("pointerdown", this.onPointerDown);
    this.svg.addEventListener("pointermove", this.onPointerMove);
    this.svg.addEventListener("pointerup", this.onPointerUp);
    this.svg.addEventListener("pointercancel", this.onPointerUp);
    this.svg.addEventListener("lostpointercapture", this.onPointerUp);

    const num = (attrs: Record<string, unknown>) => h("input", { type: "number", inputmode: "decimal", ...attrs });
    this.countInput = num({ id: "suture-count", "data-testid": "suture-count", min: 1, max: 40, step: 1, value: 10 });
    this.countInput.addEventListener("input", () => {
      const n = Number(this.countInput.value);
      if (!Number.isInteger(n) || n < 1 || n > 40 || !editor.plan) return;
      if (n === this.plan.stitches.length && this.isEvenLayout()) return;
      try {
        this.edit({ ...this.plan, stitches: layoutCount(this.plan, n) });
      } catch (e) {
        toast(describe(e), "error");
      }
    });
    this.spacingInput = num({ id: "spacing", min: 0.3, max: 20, step: 0.1 });
    this.spacingInput.addEventListener("change", () => {
      const v = Number(this.spacingInput.value);
      if (!(v > 0) || !editor.plan) return;
      try {
        this.edit({ ...this.plan, stitches: layoutSpacing(this.plan, v) });
      } catch (e) {
        toast(describe(e), "error");
      }
    });
    this.biteInput = num({ id: "bite", min: 0.1, max: 3, step: 0.1 });
    this.biteInput.addEventListener("change", () => {
      const v = Number(this.biteInput.value);
      if (!(v > 0) || !editor.plan) return;
      try {
        this.edit({ ...this.plan, bite_cm: v, stitches: withBite(this.plan, v) });
      } catch (e) {
        toast(describe(e), "error");
      }
    });
    this.sideSelect = h(
      "select",
      { id: "insert-side" },
      h("option", { value: "left" }, "left of the incision (start → end)"),
      h("option", { value: "right" }, "right of the incision"),
    );
    this.sideSelect.addEventListener("change", () => {
      if (!editor.plan) return;
      const left = this.sideSelect.value === "left";
      const swapped = this.plan.stitches.map((st) => ({ insertion_cm: st.exit_cm, exit_cm: st.insertion_cm }));
      this.edit({ ...this.plan, insert_on_left: left, stitches: left === this.plan.insert_on_left ? this.plan.stitches : swapped });
    });
    const snapBox = h("input", { type: "checkbox", id: "snap", checked: editor.snap });
    snapBox.addEventListener("change", () => (editor.snap = snapBox.checked));
    const liveBox = h("input", { type: "checkbox", id: "live-validate", checked: editor.live });
    liveBox.addEventListener("change", () => {
      editor.live = liveBox.checked;
      if (editor.live) this.scheduleValidate(0);
    });

    this.validateButton = h("button", { class: "btn", "data-testid": "validate-button", onclick: () => void this.validate(true) }, "Validate");
    this.optimizeButton = h("button", { class: "btn", "data-testid": "optimize-button", onclick: () => void this.optimise() }, "Optimise");
    this.goButton = h("button", { class: "btn primary go", "data-testid": "go-button", onclick: () => void this.go() }, "Go");

    this.summary = h("div", { class: "validation", "data-testid": "validation-summary" });
    this.table = h("tbody");
    this.calibPanel = h("div", { class: "calib" });

    const photoInput = h("input", { type: "file", accept: "image/*", id: "photo-input", "data-testid": "photo-input", class: "visually-hidden" });
    photoInput.addEventListener("change", () => {
      const f = photoInput.files?.[0];
      if (f) this.loadPhoto(f);
      photoInput.value = "";
    });

    const left = h(
      "section",
      { class: "panel plan-left" },
      h(
        "div",
        { class: "panel-head" },
        h("h2", {}, "Tissue"),
        h(
          "div",
          { class: "tools" },
          h("label", { class: "chk", title: "Snap dragged points to the grid (hold Alt to place freely)" }, snapBox, "snap to grid"),
          h("button", { class: "btn small", onclick: () => this.undoRedo(-1), title: "Undo (Ctrl+Z)" }, "↶ Undo"),
          h("button", { class: "btn small", onclick: () => this.undoRedo(1), title: "Redo (Ctrl+Shift+Z)" }, "↷ Redo"),
        ),
      ),
      h("div", { class: "svg-wrap" }, this.svg),
      h(
        "div",
        { class: "legend" },
        h("span", {}, h("i", { class: "dot ins" }), "insertion"),
        h("span", {}, h("i", { class: "dot exit" }), "exit"),
        h("span", {}, h("i", { class: "dot bad" }), "invalid (hover for the reason)"),
        h("span", {}, h("i", { class: "dot done" }), "done"),
        h("span", { class: "muted" }, "drag points, stitch lines or incision ends; grid 0.5 cm"),
      ),
      h(
        "div",
        { class: "photo-row" },
        h("label", { class: "btn small", for: "photo-input" }, "Upload tissue photo…"),
        photoInput,
        h("button", { class: "btn small", onclick: () => this.startCalibration(), "data-testid": "calibrate-button" }, "Calibrate scale (2 points)"),
        h("button", { class: "btn small", onclick: () => this.removePhoto() }, "Use rendered pad"),
      ),
      this.calibPanel,
    );

    const field = (label: string, input: HTMLElement, unit = "") =>
      h("label", { class: "field" }, h("span", {}, label), input, unit ? h("small", {}, unit) : null);

    const right = h(
      "section",
      { class: "panel plan-right" },
      h("h2", {}, "Sutures"),
      h(
        "div",
        { class: "fields" },
        field("Number of sutures", this.countInput),
        field("Spacing", this.spacingInput, "cm"),
        field("Bite width (each side)", this.biteInput, "cm"),
        field("Insertions", this.sideSelect),
      ),
      h(
        "div",
        { class: "actions" },
        this.validateButton,
        this.optimizeButton,
        this.goButton,
      ),
      h(
        "div",
        { class: "actions secondary" },
        h("label", { class: "chk" }, liveBox, "validate while editing"),
        h("button", { class: "btn small", onclick: () => this.edit(snapAll(this.plan)) }, "Snap all to grid"),
        h("button", { class: "btn small", onclick: () => this.edit(addStitchInGap(this.plan).plan), "data-testid": "add-stitch" }, "+ Stitch"),
        h("button", {
          class: "btn small",
          onclick: () => editor.serverPlan && this.edit(structuredClone(editor.serverPlan)),
          title: "Back to the plan loaded in the server",
        }, "Revert"),
      ),
      this.summary,
      h(
        "div",
        { class: "table-wrap" },
        h(
          "table",
          { class: "coords", "data-testid": "coords-table" },
          h(
            "thead",
            {},
            h("tr", {}, h("th", { rowspan: 2 }, "#"), h("th", { colspan: 2 }, "insertion (cm)"), h("th", { colspan: 2 }, "exit (cm)"), h("th", { rowspan: 2 }, "bite"), h("th", { rowspan: 2 }, "status"), h("th", { rowspan: 2 })),
            h("tr", {}, h("th", {}, "x"), h("th", {}, "y"), h("th", {}, "x"), h("th", {}, "y")),
          ),
          this.table,
        ),
      ),
    );
    return h("div", { class: "plan-page" }, left, right);
  }

  private isEvenLayout(): boolean {
    try {
      const even = layoutCount(this.plan, this.plan.stitches.length);
      return even.every((st, i) => dist(st.insertion_cm, this.plan.stitches[i]!.insertion_cm) < 1e-6 && dist(st.exit_cm, this.plan.stitches[i]!.exit_cm) < 1e-6);
    } catch {
      return false;
    }
  }

  // -------------------------------------------------------------------------------- rendering

  private viewBox(): ViewBox {
    const t = this.plan.tissue;
    return { x: -MARGIN, y: -MARGIN, w: t.width_cm * this.k + 2 * MARGIN, h: t.height_cm * this.k + 2 * MARGIN };
  }

  /** Centimetres -> view units. */
  private v(p: Vec2): Vec2 {
    return [p[0] * this.k, p[1] * this.k];
  }

  private renderAll(): void {
    if (!editor.plan || !this.svg) return;
    const t = this.plan.tissue;
    this.k = 12 / Math.max(t.width_cm, t.height_cm * 1.5);
    const vb = this.viewBox();
    this.svg.setAttribute("viewBox", `${vb.x} ${vb.y} ${vb.w} ${vb.h}`);
    this.svg.dataset.unitsPerCm = String(this.k);
    this.svg.dataset.widthCm = String(t.width_cm);
    this.svg.dataset.heightCm = String(t.height_cm);
    this.renderPad();
    this.renderIncision();
    this.renderStitches();
    this.renderCalibration();
    this.renderFields();
    this.renderTable();
    this.renderSummary();
  }

  private renderPad(): void {
    const { pad, grid } = this.layers;
    clear(pad);
    clear(grid);
    const t = this.plan.tissue;
    const [W, H] = this.v([t.width_cm, t.height_cm]);
    if (editor.photo) {
      pad.appendChild(s("image", { href: editor.photo.url, x: 0, y: 0, width: W, height: H, preserveAspectRatio: "none" }));
      pad.appendChild(s("rect", { x: 0, y: 0, width: W, height: H, fill: "none", stroke: "#333", "stroke-width": 0.03 }));
    } else {
      pad.appendChild(s("rect", { x: 0, y: 0, width: W, height: H, rx: 0.35, fill: "url(#tissue-fill)", stroke: "#b86f5f", "stroke-width": 0.05 }));
      pad.appendChild(s("rect", { x: 0, y: 0, width: W, height: H, rx: 0.35, fill: "url(#tissue-fibres)" }));
    }
    const k = this.k;
    const g = this.plan.grid_cm;
    const major = (v: number) => Math.abs(v - Math.round(v)) < 1e-6;
    // Labels every centimetre (every 2 cm on a large pad).
    const every = t.width_cm > 24 ? 2 : 1;
    const label = (v: number) => major(v) && Math.round(v) % every === 0;
    for (const x of gridLines(t.width_cm, g)) {
      grid.appendChild(s("line", { x1: x * k, y1: 0, x2: x * k, y2: H, class: major(x) ? "grid major" : "grid" }));
      if (label(x)) grid.appendChild(s("text", { x: x * k, y: -0.15, class: "axis", "text-anchor": "middle" }, String(Math.round(x))));
    }
    for (const y of gridLines(t.height_cm, g)) {
      grid.appendChild(s("line", { x1: 0, y1: y * k, x2: W, y2: y * k, class: major(y) ? "grid major" : "grid" }));
      if (label(y)) grid.appendChild(s("text", { x: -0.15, y: y * k + 0.07, class: "axis", "text-anchor": "end" }, String(Math.round(y))));
    }
  }

  private renderIncision(): void {
    const layer = this.layers.incision;
    clear(layer);
    const a = this.v(this.plan.incision.start_cm);
    const b = this.v(this.plan.incision.end_cm);
    layer.appendChild(s("line", { x1: a[0], y1: a[1], x2: b[0], y2: b[1], class: "incision" }));
    layer.appendChild(s("line", { x1: a[0], y1: a[1], x2: b[0], y2: b[1], class: "incision-core" }));
    for (const end of ["start_cm", "end_cm"] as const) {
      const p = this.plan.incision[end];
      const q = this.v(p);
      layer.appendChild(
        s("circle", { cx: q[0], cy: q[1], r: 0.16, class: "incision-end handle", "data-testid": end === "start_cm" ? "incision-start" : "incision-end", "data-end": end },
          s("title", {}, `incision ${end === "start_cm" ? "start" : "end"} (${fmt(p[0])}, ${fmt(p[1])}) cm`)),
      );
    }
  }

  /** Diagnostics per stitch (of the current report, if it is for this plan). */
  private diagnostics(): { perStitch: Map<number, Diagnostic[]>; planWide: Diagnostic[]; fresh: boolean } {
    const perStitch = new Map<number, Diagnostic[]>();
    const planWide: Diagnostic[] = [];
    const r = editor.report;
    const fresh = !!r && editor.reportFor === JSON.stringify(editor.plan);
    for (const d of r?.diagnostics ?? []) {
      if (d.stitch === null || d.stitch === undefined) planWide.push(d);
      else {
        if (!perStitch.has(d.stitch)) perStitch.set(d.stitch, []);
        perStitch.get(d.stitch)!.push(d);
      }
    }
    return { perStitch, planWide, fresh };
  }

  private renderStitches(): void {
    const layer = this.layers.stitches;
    clear(layer);
    const { perStitch, fresh } = this.diagnostics();
    this.plan.stitches.forEach((st, i) => {
      const diags = perStitch.get(i) ?? [];
      const reason = diags.map((d) => `${d.code}: ${d.message}`).join("\n");
      const g = s("g", { class: `stitch${diags.length ? " invalid" : ""}${fresh ? "" : " stale"}`, "data-stitch": i, "data-testid": "stitch" });
      const [a, b] = [this.v(st.insertion_cm), this.v(st.exit_cm)];
      g.appendChild(s("line", { x1: a[0], y1: a[1], x2: b[0], y2: b[1], class: "stitch-line handle", "data-stitch": i, "data-role": "line" }));
      g.appendChild(s("line", { x1: a[0], y1: a[1], x2: b[0], y2: b[1], class: "stitch-hit handle", "data-stitch": i, "data-role": "line" }));
      const pt = (p: Vec2, kind: PointKind) =>
        s("circle", {
          cx: p[0] * this.k, cy: p[1] * this.k, r: 0.14,
          class: `pt ${kind} handle`,
          "data-testid": kind === "insertion" ? "insertion-point" : "exit-point",
          "data-stitch": i,
          "data-role": kind,
          "data-x": tidy(p[0]),
          "data-y": tidy(p[1]),
        }, s("title", {}, `stitch ${i + 1} ${kind} (${fmt(p[0])}, ${fmt(p[1])}) cm${reason ? `\n${reason}` : ""}`));
      g.appendChild(pt(st.insertion_cm, "insertion"));
      g.appendChild(pt(st.exit_cm, "exit"));
      // Number beside the insertion point, away from the incision.
      const off = [a[0] - b[0], a[1] - b[1]];
      const n = Math.hypot(off[0]!, off[1]!) || 1;
      g.appendChild(s("text", { x: a[0] + (off[0]! / n) * 0.38, y: a[1] + (off[1]! / n) * 0.38 + 0.1, class: "stitch-num", "text-anchor": "middle" }, String(i + 1)));
      if (diags.length) {
        g.appendChild(s("title", {}, reason));
        g.appendChild(
          s("text", { x: b[0] - (off[0]! / n) * 0.35, y: b[1] - (off[1]! / n) * 0.35 + 0.08, class: "stitch-reason", "text-anchor": "middle", "data-testid": "stitch-reason" }, diags[0]!.code),
        );
      }
      layer.appendChild(g);
    });
    this.renderStitchStates();
  }

  /** Done/current marks from the task (cheap: classes only). */
  private renderStitchStates(): void {
    if (!this.layers) return;
    const t = live.task;
    const loaded = editor.serverPlan && editor.plan && JSON.stringify(editor.serverPlan.stitches) === JSON.stringify(editor.plan.stitches);
    this.layers.stitches.querySelectorAll<SVGGElement>("g.stitch").forEach((g) => {
      const i = Number(g.dataset.stitch);
      const done = !!t && !!loaded && i < t.completed_stitches;
      const current = !!t && !!loaded && t.stitch === i && t.phase !== "idle" && t.phase !== "done";
      g.classList.toggle("done", done);
      g.classList.toggle("current", current);
      g.classList.toggle("hovered", this.hovered === i);
    });
  }

  private renderFields(): void {
    const p = this.plan;
    const focused = document.activeElement;
    if (focused !== this.countInput) this.countInput.value = String(p.stitches.length);
    if (focused !== this.spacingInput) this.spacingInput.value = String(tidy(Math.round((meanSpacing(p) ?? 0) * 100) / 100));
    if (focused !== this.biteInput) this.biteInput.value = String(tidy(Math.round((meanBite(p) ?? p.bite_cm) * 100) / 100));
    this.sideSelect.value = p.insert_on_left ? "left" : "right";
  }

  private renderTable(): void {
    const rows = this.table.rows;
    const n = this.plan.stitches.length;
    if (rows.length !== n) {
      clear(this.table);
      for (let i = 0; i < n; i++) this.table.appendChild(this.buildRow(i));
    }
    const { perStitch, fresh } = this.diagnostics();
    this.plan.stitches.forEach((st, i) => {
      const row = this.table.rows[i]!;
      const inputs = row.querySelectorAll<HTMLInputElement>("input");
      const vals = [st.insertion_cm[0], st.insertion_cm[1], st.exit_cm[0], st.exit_cm[1]];
      inputs.forEach((inp, k) => {
        if (document.activeElement !== inp) inp.value = String(tidy(Math.round(vals[k]! * 1000) / 1000));
      });
      row.cells[5]!.textContent = fmt(dist(st.insertion_cm, st.exit_cm), 2);
      const diags = perStitch.get(i) ?? [];
      const cell = row.cells[6]!;
      cell.className = `status ${diags.length ? "bad" : fresh && editor.report ? "good" : "muted"}`;
      cell.textContent = diags.length ? diags.map((d) => d.message).join("; ") : fresh && editor.report ? "ok" : "…";
      cell.title = diags.map((d) => `${d.code} (${d.field}): ${d.message}`).join("\n");
      row.classList.toggle("invalid", diags.length > 0);
      row.classList.toggle("hovered", this.hovered === i);
    });
  }

  private buildRow(i: number): HTMLTableRowElement {
    const mk = (kind: PointKind, axis: 0 | 1) => {
      const inp = h("input", { type: "number", step: 0.5, class: "coord", "data-testid": `coord-${kind}-${axis ? "y" : "x"}`, "aria-label": `stitch ${i + 1} ${kind} ${axis ? "y" : "x"} (cm)` });
      inp.addEventListener("input", () => {
        const v = Number(inp.value);
        if (inp.value === "" || !Number.isFinite(v)) return;
        const st = this.plan.stitches[i];
        if (!st) return;
        const p: Vec2 = [...(kind === "insertion" ? st.insertion_cm : st.exit_cm)] as Vec2;
        p[axis] = v;
        this.edit(movePoint(this.plan, i, kind, p));
      });
      return h("td", {}, inp);
    };
    const row = h(
      "tr",
      { "data-stitch": i },
      h("td", { class: "num" }, String(i + 1)),
      mk("insertion", 0),
      mk("insertion", 1),
      mk("exit", 0),
      mk("exit", 1),
      h("td", { class: "num" }),
      h("td", { class: "status" }),
      h("td", {}, h("button", { class: "btn tiny", title: `Remove stitch ${i + 1}`, onclick: () => this.edit(removeStitch(this.plan, i)) }, "✕")),
    );
    row.addEventListener("mouseenter", () => this.hover(i));
    row.addEventListener("mouseleave", () => this.hover(null));
    return row;
  }

  private hover(i: number | null): void {
    this.hovered = i;
    this.renderStitchStates();
    Array.from(this.table.rows).forEach((r, k) => r.classList.toggle("hovered", k === i));
  }

  private renderSummary(): void {
    if (!this.summary || !editor.plan) return;
    clear(this.summary);
    const { planWide, perStitch, fresh } = this.diagnostics();
    const r = editor.report;
    const dirty = editor.serverPlan && JSON.stringify(editor.serverPlan) !== JSON.stringify(editor.plan);
    const head = !r
      ? h("div", { class: "muted" }, "Not validated yet")
      : r.valid
        ? h("div", { class: "good" }, fresh ? "✓ Valid plan" : "✓ Valid (before the last edit; checking…)")
        : h("div", { class: "bad" }, `✗ ${r.diagnostics.length} finding(s) in ${perStitch.size} stitch(es)${planWide.length ? " and the plan" : ""}${fresh ? "" : " (checking…)"}`);
    this.summary.appendChild(head);
    if (dirty) this.summary.appendChild(h("div", { class: "muted" }, "Edited here; Go loads it into the server."));
    if (planWide.length) {
      this.summary.appendChild(h("ul", { class: "diag-list" }, ...planWide.map((d) => h("li", {}, h("code", {}, d.code), ` ${d.field}: ${d.message}`))));
    }
  }

  // -------------------------------------------------------------------------------- dragging

  private toCm(e: PointerEvent): Vec2 {
    const r = this.svg.getBoundingClientRect();
    const p = screenToView([e.clientX, e.clientY], { left: r.left, top: r.top, width: r.width, height: r.height }, this.viewBox());
    return [p[0] / this.k, p[1] / this.k];
  }

  private onPointerDown = (e: PointerEvent): void => {
    if (!editor.plan || e.button !== 0) return;
    const target = e.target as SVGElement;
    const p = this.toCm(e);
    if (this.calibPoints) {
      this.addCalibPoint(p);
      return;
    }
    const role = target.dataset?.role;
    const idx = Number(target.dataset?.stitch);
    if (role === "insertion" || role === "exit") {
      const st = this.plan.stitches[idx]!;
      this.drag = { kind: "point", stitch: idx, point: role, at: role === "insertion" ? st.insertion_cm : st.exit_cm, pointer: p, moved: false };
    } else if (role === "line") {
      this.drag = { kind: "stitch", stitch: idx, at: this.plan.stitches[idx]!, pointer: p, moved: false };
    } else if (target.dataset?.end) {
      const end = target.dataset.end as "start_cm" | "end_cm";
      this.drag = { kind: "incision", end, at: this.plan.incision[end], pointer: p, moved: false };
    } else {
      return;
    }
    e.preventDefault();
    this.svg.setPointerCapture(e.pointerId);
    this.svg.classList.add("dragging");
    editor.undo.push(editor.plan);
    editor.redo = [];
  };

  private onPointerMove = (e: PointerEvent): void => {
    const d = this.drag;
    if (!d || !editor.plan) {
      const role = (e.target as SVGElement).dataset?.stitch;
      const i = role === undefined ? null : Number(role);
      if (i !== this.hovered) this.hover(i);
      return;
    }
    const p = this.toCm(e);
    const grid = editor.snap && !e.altKey ? this.plan.grid_cm : null;
    const t = this.plan.tissue;
    d.moved = true;
    if (d.kind === "point") {
      const to = dragPoint(d.at, d.pointer, p, t, { grid });
      editor.plan = movePoint(this.plan, d.stitch, d.point, to);
    } else if (d.kind === "stitch") {
      const st = dragStitch(d.at, d.pointer, p, t, { grid });
      editor.plan = { ...this.plan, stitches: this.plan.stitches.map((x, j) => (j === d.stitch ? st : x)) };
    } else {
      const to = dragPoint(d.at, d.pointer, p, t, { grid });
      editor.plan = { ...this.plan, incision: { ...this.plan.incision, [d.end]: to } };
    }
    // Edits show at once: redraw the drawing and the table (the svg root keeps the capture).
    this.renderIncision();
    this.renderStitches();
    this.renderFields();
    this.renderTable();
    this.renderSummary();
  };

  private onPointerUp = (e: PointerEvent): void => {
    const d = this.drag;
    if (!d) return;
    this.drag = null;
    this.svg.classList.remove("dragging");
    if (this.svg.hasPointerCapture(e.pointerId)) this.svg.releasePointerCapture(e.pointerId);
    if (!d.moved) {
      editor.undo.pop();
      return;
    }
    this.scheduleValidate(0);
  };

  private onKey = (e: KeyboardEvent): void => {
    const tag = (e.target as HTMLElement)?.tagName;
    if (tag === "INPUT" || tag === "SELECT" || tag === "TEXTAREA") return;
    if ((e.ctrlKey || e.metaKey) && e.key.toLowerCase() === "z") {
      e.preventDefault();
      this.undoRedo(e.shiftKey ? 1 : -1);
    }
  };

  private undoRedo(dir: -1 | 1): void {
    const from = dir < 0 ? editor.undo : editor.redo;
    const to = dir < 0 ? editor.redo : editor.undo;
    const p = from.pop();
    if (!p || !editor.plan) return;
    to.push(editor.plan);
    editor.plan = p;
    this.renderAll();
    this.scheduleValidate();
  }

  // -------------------------------------------------------------------------------- photo

  private loadPhoto(file: File): void {
    const url = URL.createObjectURL(file);
    const img = new Image();
    img.onload = () => {
      if (editor.photo) URL.revokeObjectURL(editor.photo.url);
      editor.photo = { url, width_px: img.naturalWidth, height_px: img.naturalHeight, name: file.name };
      // Until calibrated, keep the pad's width: px/cm from the photo's width.
      const guess = img.naturalWidth / this.plan.tissue.width_cm;
      this.edit(fitPlanToPhoto(this.plan, img.naturalWidth, img.naturalHeight, guess));
      toast(`Photo ${file.name} (${img.naturalWidth} × ${img.naturalHeight} px): calibrate its scale with two points`, "info", 8000);
      this.startCalibration();
    };
    img.onerror = () => {
      URL.revokeObjectURL(url);
      toast(`${file.name} is not an image the browser can show`, "error");
    };
    img.src = url;
  }

  private removePhoto(): void {
    if (!editor.photo) return;
    URL.revokeObjectURL(editor.photo.url);
    editor.photo = null;
    this.calibPoints = null;
    this.renderAll();
  }

  private startCalibration(): void {
    if (!editor.photo) {
      toast("Upload a photo first: the rendered pad is calibrated already", "info");
      return;
    }
    this.calibPoints = [];
    this.renderCalibration();
  }

  private photoPx(p_cm: Vec2): Vec2 {
    const ph = editor.photo!;
    const t = this.plan.tissue;
    return [(p_cm[0] * ph.width_px) / t.width_cm, (p_cm[1] * ph.height_px) / t.height_cm];
  }

  private addCalibPoint(p_cm: Vec2): void {
    if (!this.calibPoints) return;
    if (this.calibPoints.length >= 2) this.calibPoints = [];
    this.calibPoints.push(p_cm);
    this.renderCalibration();
  }

  private renderCalibration(): void {
    if (!this.layers) return;
    clear(this.layers.calib);
    clear(this.calibPanel);
    const pts = this.calibPoints;
    if (!pts || !editor.photo) {
      this.svg.classList.remove("calibrating");
      if (editor.photo) {
        this.calibPanel.appendChild(
          h("div", { class: "muted" }, `Photo ${editor.photo.name}: ${fmt(this.plan.calibration.px_per_cm, 1)} px/cm, pad ${fmt(this.plan.tissue.width_cm, 1)} × ${fmt(this.plan.tissue.height_cm, 1)} cm`),
        );
      }
      return;
    }
    this.svg.classList.add("calibrating");
    const vp = pts.map((p) => this.v(p));
    vp.forEach((p, i) => {
      this.layers.calib.appendChild(s("circle", { cx: p[0], cy: p[1], r: 0.12, class: "calib-pt" }));
      this.layers.calib.appendChild(s("text", { x: p[0] + 0.2, y: p[1] - 0.15, class: "calib-label" }, i ? "B" : "A"));
    });
    if (vp.length === 2) {
      this.layers.calib.appendChild(s("line", { x1: vp[0]![0], y1: vp[0]![1], x2: vp[1]![0], y2: vp[1]![1], class: "calib-line" }));
    }
    const distInput = h("input", { type: "number", min: 0.1, step: 0.1, value: 1, "data-testid": "calib-distance" });
    const apply = h("button", {
      class: "btn small primary",
      disabled: pts.length !== 2,
      onclick: () => {
        try {
          const pxPerCm = twoPointScale(this.photoPx(pts[0]!), this.photoPx(pts[1]!), Number(distInput.value));
          const ph = editor.photo!;
          this.calibPoints = null;
          this.edit(fitPlanToPhoto(this.plan, ph.width_px, ph.height_px, pxPerCm, { keepOnPad: true }));
          toast(`Scale: ${fmt(pxPerCm, 1)} px/cm; the pad is ${fmt(this.plan.tissue.width_cm, 1)} × ${fmt(this.plan.tissue.height_cm, 1)} cm`, "ok");
        } catch (e) {
          toast(describe(e), "error");
        }
      },
    }, "Apply scale");
    this.calibPanel.appendChild(
      h(
        "div",
        { class: "calib-box" },
        h("strong", {}, "Scale calibration: "),
        pts.length < 2 ? `click point ${pts.length ? "B" : "A"} on the photo` : "distance A–B on the tissue:",
        " ",
        distInput,
        " cm ",
        apply,
        h("button", { class: "btn small", onclick: () => { this.calibPoints = null; this.renderCalibration(); } }, "Cancel"),
      ),
    );
  }
}
