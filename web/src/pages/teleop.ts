// Teleop: the browser as a virtual haptic device over `WS /api/v1/teleop`.
//
// Input: keyboard (W/S, A/D, R/F: linear x/y/z; J/L, I/K, Q/E: angular x/y/z), the mouse on the
// device pad (drag = x/y like a joystick, right-drag = rotation, wheel = z), and a gamepad when
// one is present (left stick x/y, triggers z, right stick rotation, A = clutch, B = wrist).
// The clutch (hold Space) decouples the device as on the da Vinci: while it is held the arm
// holds and the device can be repositioned. The wrist pedal (hold Shift) sends orientation to the
// instrument joints only. G toggles the jaw, 1..7 mark primitive start/end.
//
// Nothing is sent until "Teleoperate" is switched on. Then (server/src/api/teleop.rs) every 5 ms:
// {"type":"input", arm, linear:[m/s], angular:[rad/s], clutch, wrist, jaw, marker?: {primitive,
// event, stitch}}; on a mode change {"type":"mode", ik_mode}; when switched off {"type":"release"}.
// The server holds the arm after 200 ms without input. Its `state` replies carry force_cue_world [N],
// cost {H, mu, ...}, adaptive {used, decided, active_joints}, ik_error; `held` and `error` too.

import { ApiError, describe, get, post, routeExists } from "../lib/api";
import { clear, fmt, h, type Page, toast } from "../lib/dom";
import { bus, live } from "../lib/store";
import { PRIMITIVES, type ArmName, type Plan } from "../lib/types";
import { wsUrl } from "../lib/stream";

const IK_MODES = [
  { value: "conventional", label: "conventional (16)-(19)" },
  { value: "manipulability-max", label: "manipulability max (28)" },
  { value: "adaptive", label: "adaptive (4.2)" },
];
const JOINTS = ["j1", "j2", "j3", "j4", "j5", "j6", "j7", "roll", "pitch", "yaw"];

type Vec3 = [number, number, number];

interface Feedback {
  type?: string;
  /** In world axes (the stream's and `/robot`'s cue is in the arm's base axes). */
  force_cue_world?: number[];
  cost?: { H?: number; mu?: number; joint_limits?: number; singularity?: number; error?: string } | null;
  adaptive?: { used?: string; decided?: string; active_joints?: number[]; goal_manipulability?: number } | null;
  ik_mode?: string;
  ik_modes?: string[];
  ik_error?: string | null;
  held?: boolean;
  q?: number[];
  reason?: string;
  code?: string;
  message?: string;
  [k: string]: unknown;
}

const KEYMAP: Record<string, { lin?: Vec3; ang?: Vec3 }> = {
  KeyW: { lin: [0, 1, 0] }, KeyS: { lin: [0, -1, 0] },
  KeyD: { lin: [1, 0, 0] }, KeyA: { lin: [-1, 0, 0] },
  KeyR: { lin: [0, 0, 1] }, KeyF: { lin: [0, 0, -1] },
  ArrowUp: { lin: [0, 1, 0] }, ArrowDown: { lin: [0, -1, 0] },
  ArrowRight: { lin: [1, 0, 0] }, ArrowLeft: { lin: [-1, 0, 0] },
  KeyL: { ang: [1, 0, 0] }, KeyJ: { ang: [-1, 0, 0] },
  KeyI: { ang: [0, 1, 0] }, KeyK: { ang: [0, -1, 0] },
  KeyE: { ang: [0, 0, 1] }, KeyQ: { ang: [0, 0, -1] },
};

export class TeleopPage implements Page {
  private worker: Worker | null = null;
  private rate = 0;
  private state: "checking" | "missing" | "connecting" | "open" | "closed" = "checking";
  private keys = new Set<string>();
  private clutch = false;
  private clutchLatched = false;
  private wrist = false;
  private wristLatched = false;
  private jaw = 1;
  private arm: ArmName = "primary";
  private ikMode = "conventional";
  private speed = 0.02; // m/s at full deflection
  private angSpeed = 0.5; // rad/s
  private mouse: { start: [number, number]; now: [number, number]; rotate: boolean } | null = null;
  private wheel = 0;
  private seq = 0;
  private sendTimer: number | null = null;
  private retryTimer: number | null = null;
  private pendingMarker: { primitive: string; event: "start" | "end"; stitch?: number } | null = null;
  private feedback: Feedback = {};
  private lastPosted = "";
  private recording: { id: unknown; started: number; markers: { t: number; primitive: string; event: string }[] } | null = null;
  private openMarks = new Set<string>();
  private els!: {
    conn: HTMLElement; clutch: HTMLElement; wrist: HTMLElement; input: HTMLElement; cue: HTMLElement;
    config: HTMLElement; joints: HTMLElement; fb: HTMLElement; rec: HTMLElement; recBtn: HTMLButtonElement;
    markers: HTMLElement; pad: HTMLElement; gamepad: HTMLElement; ik: HTMLSelectElement;
    engage: HTMLButtonElement; stitch: HTMLInputElement; demoName: HTMLInputElement; error: HTMLElement;
  };
  private disposed = false;
  private cell: import("../lib/cell3d").CellView | null = null;
  private offTelemetry: (() => void) | null = null;
  private engaged = false;
  private lastError = "";
  private lastInput: { lin: Vec3; ang: Vec3 } = { lin: [0, 0, 0], ang: [0, 0, 0] };

  mount(root: HTMLElement): void {
    root.appendChild(this.build());
    window.addEventListener("keydown", this.onKeyDown);
    window.addEventListener("keyup", this.onKeyUp);
    window.addEventListener("blur", this.onBlur);
    void this.connect();
    void this.init3d();
    this.sendTimer = window.setInterval(() => this.tick(), 5);
  }

  unmount(): void {
    this.disposed = true;
    window.removeEventListener("keydown", this.onKeyDown);
    window.removeEventListener("keyup", this.onKeyUp);
    window.removeEventListener("blur", this.onBlur);
    if (this.sendTimer !== null) window.clearInterval(this.sendTimer);
    if (this.retryTimer !== null) window.clearTimeout(this.retryTimer);
    if (this.engaged) this.send({ type: "release" });
    this.worker?.postMessage({ cmd: "close" });
    const w = this.worker;
    window.setTimeout(() => w?.terminate(), 200);
    this.offTelemetry?.();
    this.cell?.dispose();
  }

  private async init3d(): Promise<void> {
    const el = document.querySelector<HTMLElement>("[data-testid=teleop-view]");
    if (!el) return;
    try {
      const { CellView } = await import("../lib/cell3d");
      if (this.disposed) return;
      this.cell = new CellView(el);
      this.cell.setPlan(await get<Plan>("/plan"));
      this.offTelemetry = bus.on("telemetry", (t) => this.cell?.update(t, live.task));
    } catch (e) {
      el.appendChild(h("div", { class: "no-webgl" }, `3D view unavailable (${describe(e)})`));
    }
  }

  // ------------------------------------------------------------------------------ connection

  private async connect(): Promise<void> {
    this.setState("checking");
    if (!(await routeExists("/teleop"))) {
      this.setState("missing");
      return;
    }
    if (this.disposed) return;
    this.setState("connecting");
    if (!this.worker) {
      this.worker = new Worker(new URL("../lib/teleopWorker.ts", import.meta.url), { type: "module" });
      this.worker.onmessage = (e: MessageEvent<{ kind: string; data?: string; sent?: number }>) => this.onWorker(e.data);
    }
    this.worker.postMessage({ cmd: "connect", url: wsUrl("/teleop") });
  }

  private onWorker(m: { kind: string; data?: string; sent?: number }): void {
    if (this.disposed) return;
    if (m.kind === "open") {
      this.setState("open");
      if (this.engaged) this.sendConfig();
    } else if (m.kind === "close") {
      this.setState("closed");
      this.retryTimer = window.setTimeout(() => void this.connect(), 2000);
    } else if (m.kind === "rate") {
      this.rate = m.sent ?? 0;
    } else if (m.kind === "msg" && m.data) {
      try {
        this.onServer(JSON.parse(m.data) as Feedback);
      } catch {
        /* not JSON: ignore */
      }
    }
  }

  private onServer(msg: Feedback): void {
    if (msg.type === "error") {
      this.lastError = `${msg.code ?? "error"}: ${msg.message ?? ""}`;
    } else if (msg.type === "held") {
      this.lastError = `held (${msg.reason ?? "?"})`;
    } else if (msg.type === "state") {
      this.lastError = msg.ik_error ? `IK refused the step: ${msg.ik_error}` : "";
      this.feedback = { ...this.feedback, ...msg };
    } else {
      this.feedback = { ...this.feedback, ...msg };
    }
    if (msg.type === "hello" && msg.ik_mode) {
      this.ikMode = msg.ik_mode;
      this.els.ik.value = msg.ik_mode;
    }
    if (Array.isArray(msg.ik_modes)) this.adoptModes(msg.ik_modes);
    this.renderFeedback();
  }

  private setState(s: TeleopPage["state"]): void {
    this.state = s;
    const text: Record<TeleopPage["state"], string> = {
      checking: "checking for the teleop endpoint…",
      missing: "Teleoperation is not available on this server yet (WS /api/v1/teleop: 404). The device below still shows what it would send.",
      connecting: "connecting…",
      open: "connected: switch Teleoperate on to stream the device",
      closed: "disconnected: retrying",
    };
    if (this.els) {
      this.els.conn.textContent = text[s];
      this.els.conn.className = `teleop-conn ${s}`;
    }
  }

  private adoptModes(modes: string[]): void {
    const sel = this.els.ik;
    if (modes.join() === Array.from(sel.options).map((o) => o.value).join()) return;
    clear(sel);
    const labels = new Map(IK_MODES.map((m) => [m.value, m.label]));
    for (const m of modes) sel.appendChild(h("option", { value: m }, labels.get(m) ?? m));
    if (modes.includes(this.ikMode)) sel.value = this.ikMode;
  }

  private send(msg: unknown): void {
    this.worker?.postMessage({ cmd: "send", msg });
  }

  private sendConfig(): void {
    this.send({ type: "mode", ik_mode: this.ikMode });
  }

  private setEngaged(on: boolean): void {
    this.engaged = on;
    if (!on) {
      this.lastPosted = "null";
      this.worker?.postMessage({ cmd: "input", input: null });
      this.send({ type: "release" });
    }
    else this.sendConfig();
    this.els.engage.classList.toggle("on", on);
    this.els.engage.textContent = on ? "■ Stop teleoperation" : "▶ Teleoperate";
  }

  // ------------------------------------------------------------------------------ input

  private onKeyDown = (e: KeyboardEvent): void => {
    const tag = (e.target as HTMLElement)?.tagName;
    if (tag === "INPUT" || tag === "SELECT" || tag === "TEXTAREA") return;
    if (e.code === "Space") {
      e.preventDefault();
      this.clutch = true;
    } else if (e.key === "Shift") {
      this.wrist = true;
    } else if (e.code === "KeyG" && !e.repeat) {
      this.jaw = this.jaw > 0.5 ? 0 : 1;
    } else if (/^Digit[1-7]$/.test(e.code) && !e.repeat) {
      this.toggleMarker(PRIMITIVES[Number(e.code.slice(5)) - 1]!);
    } else if (KEYMAP[e.code]) {
      e.preventDefault();
      this.keys.add(e.code);
    }
  };

  private onKeyUp = (e: KeyboardEvent): void => {
    if (e.code === "Space") this.clutch = false;
    else if (e.key === "Shift") this.wrist = false;
    this.keys.delete(e.code);
  };

  private onBlur = (): void => {
    this.keys.clear();
    this.clutch = false;
    this.wrist = false;
    this.mouse = null;
  };

  private gamepad(): { lin: Vec3; ang: Vec3; clutch: boolean; wrist: boolean } | null {
    const pads = typeof navigator.getGamepads === "function" ? navigator.getGamepads() : [];
    const gp = Array.from(pads ?? []).find((p) => p && p.connected);
    if (!gp) return null;
    const dz = (v: number | undefined) => (v === undefined || Math.abs(v) < 0.12 ? 0 : v);
    const trig = (i: number) => gp.buttons[i]?.value ?? 0;
    return {
      lin: [dz(gp.axes[0]), -dz(gp.axes[1]), trig(7) - trig(6)],
      ang: [dz(gp.axes[3]), -dz(gp.axes[2]), (gp.buttons[5]?.value ?? 0) - (gp.buttons[4]?.value ?? 0)],
      clutch: !!gp.buttons[0]?.pressed,
      wrist: !!gp.buttons[1]?.pressed,
    };
  }

  private tick(): void {
    const lin: Vec3 = [0, 0, 0];
    const ang: Vec3 = [0, 0, 0];
    for (const k of this.keys) {
      const m = KEYMAP[k]!;
      m.lin?.forEach((v, i) => (lin[i] += v));
      m.ang?.forEach((v, i) => (ang[i] += v));
    }
    if (this.mouse) {
      const dx = (this.mouse.now[0] - this.mouse.start[0]) / 80;
      const dy = -(this.mouse.now[1] - this.mouse.start[1]) / 80;
      const c = (v: number) => Math.max(-1, Math.min(1, v));
      if (this.mouse.rotate) {
        ang[1] += c(dx);
        ang[0] += c(-dy);
      } else {
        lin[0] += c(dx);
        lin[1] += c(dy);
      }
    }
    if (this.wheel !== 0) {
      lin[2] += Math.max(-1, Math.min(1, this.wheel));
      this.wheel *= 0.9;
      if (Math.abs(this.wheel) < 0.02) this.wheel = 0;
    }
    const gp = this.gamepad();
    if (gp) {
      gp.lin.forEach((v, i) => (lin[i] += v));
      gp.ang.forEach((v, i) => (ang[i] += v));
    }
    const clutch = this.clutch || this.clutchLatched || !!gp?.clutch;
    const wrist = this.wrist || this.wristLatched || !!gp?.wrist;
    const cl = (v: number) => Math.max(-1, Math.min(1, v));
    const linear = lin.map((v) => cl(v) * this.speed) as Vec3;
    const angular = ang.map((v) => cl(v) * this.angSpeed) as Vec3;
    this.lastInput = { lin: linear, ang: angular };
    this.seq++;
    // The worker streams the latest input every 4 ms; this only updates it.
    const input = this.engaged
      ? { type: "input", arm: this.arm, linear: clutch ? [0, 0, 0] : linear, angular: clutch ? [0, 0, 0] : angular, clutch, wrist, jaw: this.jaw }
      : null;
    const key = JSON.stringify(input);
    if (key !== this.lastPosted) {
      this.lastPosted = key;
      this.worker?.postMessage({ cmd: "input", input });
    }
    if (this.pendingMarker) {
      this.worker?.postMessage({ cmd: "marker", marker: this.pendingMarker });
      this.pendingMarker = null;
    }
    if (this.seq % 10 === 0) this.renderInput(clutch, wrist, !!gp);
  }

  private toggleMarker(primitive: string): void {
    if (!this.engaged) {
      toast("Markers go with the device input: switch Teleoperate on first", "info");
      return;
    }
    const event = this.openMarks.has(primitive) ? "end" : "start";
    if (event === "start") this.openMarks.add(primitive);
    else this.openMarks.delete(primitive);
    const stitch = Number(this.els.stitch.value) - 1;
    this.pendingMarker = { primitive, event, ...(Number.isInteger(stitch) && stitch >= 0 ? { stitch } : {}) };
    if (this.recording) this.recording.markers.push({ t: (performance.now() - this.recording.started) / 1000, primitive, event });
    this.renderMarkers();
  }

  // ------------------------------------------------------------------------------ recording

  private async toggleRecording(): Promise<void> {
    const btn = this.els.recBtn;
    btn.disabled = true;
    try {
      if (!this.recording) {
        const name = this.els.demoName.value.trim();
        const r = await post<{ recording_id?: unknown }>("/demos/start", name ? { name } : {});
        this.recording = { id: r?.recording_id ?? null, started: performance.now(), markers: [] };
        this.openMarks.clear();
        toast("Recording the demonstration", "ok");
      } else {
        // Close open segments first, so that every start has an end.
        if (this.engaged) for (const p of [...this.openMarks]) this.toggleMarker(p);
        const r = await post<Record<string, unknown>>("/demos/stop");
        const id = r?.recording_id ?? r?.id ?? this.recording.id;
        toast(`Demonstration saved${id !== null && id !== undefined ? ` as recording ${String(id)}` : ""}: see Recordings`, "ok", 8000);
        this.recording = null;
      }
    } catch (e) {
      if (e instanceof ApiError && e.missing) toast("Demonstration recording is not available on this server yet (POST /api/v1/demos/start: 404)", "error", 8000);
      else toast(`Recording: ${describe(e)}`, "error", 8000);
    } finally {
      btn.disabled = false;
      this.renderMarkers();
    }
  }

  // ------------------------------------------------------------------------------ view

  private build(): HTMLElement {
    const conn = h("div", { class: "teleop-conn", "data-testid": "teleop-connection" });
    const ik = h("select", { "data-testid": "ik-mode" }, ...IK_MODES.map((m) => h("option", { value: m.value }, m.label)));
    ik.addEventListener("change", () => {
      this.ikMode = ik.value;
      this.sendConfig();
    });
    const armSel = h("select", { "data-testid": "teleop-arm" }, h("option", { value: "primary" }, "primary"), h("option", { value: "secondary" }, "secondary"));
    armSel.addEventListener("change", () => {
      this.arm = armSel.value as ArmName;
      this.sendConfig();
    });
    const speed = h("input", { type: "range", min: 0.002, max: 0.1, step: 0.002, value: this.speed });
    const speedLabel = h("span", {}, `${fmt(this.speed * 100, 1)} cm/s`);
    speed.addEventListener("input", () => {
      this.speed = Number(speed.value);
      speedLabel.textContent = `${fmt(this.speed * 100, 1)} cm/s`;
    });
    const jaw = h("input", { type: "range", min: 0, max: 1, step: 0.05, value: this.jaw });
    jaw.addEventListener("input", () => (this.jaw = Number(jaw.value)));

    const pad = h("div", { class: "device-pad", "data-testid": "device-pad", tabindex: 0 }, h("div", { class: "pad-knob" }), h("span", { class: "pad-hint" }, "drag: x/y · right-drag: rotate · wheel: z"));
    pad.addEventListener("pointerdown", (e) => {
      pad.setPointerCapture(e.pointerId);
      this.mouse = { start: [e.clientX, e.clientY], now: [e.clientX, e.clientY], rotate: e.button === 2 || e.ctrlKey };
    });
    pad.addEventListener("pointermove", (e) => {
      if (this.mouse) this.mouse.now = [e.clientX, e.clientY];
    });
    const up = () => (this.mouse = null);
    pad.addEventListener("pointerup", up);
    pad.addEventListener("pointercancel", up);
    pad.addEventListener("contextmenu", (e) => e.preventDefault());
    pad.addEventListener("wheel", (e) => {
      e.preventDefault();
      this.wheel = Math.max(-1, Math.min(1, this.wheel - Math.sign(e.deltaY) * 0.5));
    }, { passive: false });

    const pedal = (label: string, key: string, testid: string, onToggle: (on: boolean) => void) => {
      const el = h("button", { class: "pedal", "data-testid": testid, title: `hold ${key}, or click to latch` }, h("strong", {}, label), h("small", {}, key));
      el.addEventListener("click", () => {
        const on = !el.classList.contains("latched");
        el.classList.toggle("latched", on);
        onToggle(on);
      });
      return el;
    };
    const clutch = pedal("CLUTCH", "Space", "clutch", (on) => (this.clutchLatched = on));
    const wrist = pedal("WRIST", "Shift", "wrist-pedal", (on) => (this.wristLatched = on));

    const recBtn = h("button", { class: "btn rec", "data-testid": "record-button", onclick: () => void this.toggleRecording() }, "● Record");
    const engage = h("button", { class: "btn primary engage", "data-testid": "teleop-engage", onclick: () => this.setEngaged(!this.engaged) }, "▶ Teleoperate");
    const stitch = h("input", { type: "number", min: 1, step: 1, value: (live.task?.stitch ?? 0) + 1, class: "small-num", "data-testid": "marker-stitch" });
    const demoName = h("input", { type: "text", placeholder: "demo name", maxlength: 64, "data-testid": "demo-name" });
    const markerBtns = h(
      "div",
      { class: "marker-btns" },
      ...PRIMITIVES.map((p, i) => h("button", { class: "btn small", "data-primitive": p, title: `key ${i + 1}`, onclick: () => this.toggleMarker(p) }, `${i + 1} ${p}`)),
    );

    this.els = {
      conn,
      clutch,
      wrist,
      input: h("div", { class: "input-readout mono" }),
      cue: h("div", { class: "cue-big", "data-testid": "force-cue" }),
      config: h("div", { class: "config", "data-testid": "active-config" }),
      joints: h("div", { class: "joint-chips" }),
      fb: h("dl", { class: "info" }),
      rec: h("div", { class: "rec-status" }),
      recBtn,
      markers: h("ol", { class: "marker-list" }),
      pad,
      gamepad: h("div", { class: "muted" }),
      ik,
      engage,
      stitch,
      demoName,
      error: h("div", { class: "teleop-error", "data-testid": "teleop-error" }),
    };
    this.setState(this.state);
    this.renderFeedback();
    this.renderMarkers();

    return h(
      "div",
      { class: "teleop-page" },
      h(
        "section",
        { class: "panel" },
        h("h2", {}, "Virtual haptic device"),
        conn,
        h("div", { class: "fields" },
          h("label", { class: "field" }, h("span", {}, "IK mode"), ik),
          h("label", { class: "field" }, h("span", {}, "Arm"), armSel),
          h("label", { class: "field" }, h("span", {}, "Speed"), speed, speedLabel),
          h("label", { class: "field" }, h("span", {}, "Jaw (G)"), jaw),
        ),
        h("div", { class: "actions" }, engage),
        this.els.error,
        h("div", { class: "pedals" }, clutch, wrist),
        pad,
        this.els.input,
        this.els.gamepad,
        h("details", { class: "keys" }, h("summary", {}, "Keys"),
          h("ul", {},
            h("li", {}, "Space (hold): clutch; the arm holds while you reposition the device"),
            h("li", {}, "Shift (hold): wrist pedal; orientation drives the instrument only"),
            h("li", {}, "W/S, A/D, R/F (or arrows): move y, x, z"),
            h("li", {}, "J/L, I/K, Q/E: rotate about x, y, z"),
            h("li", {}, "G: open/close the jaw; 1–7: primitive marker start/end; Esc: e-stop"),
          )),
      ),
      h(
        "section",
        { class: "panel" },
        h("h2", {}, "Feedback"),
        h("div", { class: "view3d small", "data-testid": "teleop-view" }),
        h("h3", {}, "Force cue (24)"),
        this.els.cue,
        h("h3", {}, "Active adaptive configuration"),
        this.els.config,
        this.els.joints,
        this.els.fb,
      ),
      h(
        "section",
        { class: "panel" },
        h("h2", {}, "Demonstration"),
        h("div", { class: "actions" }, demoName, recBtn),
        this.els.rec,
        h("h3", {}, "Primitive markers"),
        h("label", { class: "chk" }, "stitch ", stitch),
        markerBtns,
        this.els.markers,
      ),
    );
  }

  private renderInput(clutch: boolean, wrist: boolean, gamepad: boolean): void {
    this.els.clutch.classList.toggle("on", clutch);
    this.els.wrist.classList.toggle("on", wrist);
    const { lin, ang } = this.lastInput;
    this.els.input.textContent = `v = [${lin.map((v) => fmt(v * 100, 1)).join(", ")}] cm/s   ω = [${ang.map((v) => fmt(v, 2)).join(", ")}] rad/s   jaw ${fmt(this.jaw, 2)}   ${!this.engaged ? "(not teleoperating: nothing sent)" : clutch ? "(clutch: the arm holds)" : "→ sent"}`;
    this.els.error.textContent = this.engaged ? this.lastError : "";
    if (this.state === "open") this.els.conn.textContent = this.engaged ? `teleoperating the ${this.arm} arm: ${this.rate} inputs/s` : "connected: switch Teleoperate on to stream the device";
    this.els.gamepad.textContent = gamepad ? "Gamepad connected: sticks and triggers add to the input." : "";
    const knob = this.els.pad.firstChild as HTMLElement;
    const k = (v: number) => `${Math.max(-1, Math.min(1, v / (this.speed || 1))) * 40}px`;
    knob.style.transform = `translate(${k(lin[0])}, ${k(-lin[1])})`;
    if (this.recording) this.els.rec.textContent = `recording ${fmt((performance.now() - this.recording.started) / 1000, 1)} s${live.task ? ` · task ${live.task.phase}` : ""}`;
  }

  private renderFeedback(): void {
    const f = this.feedback;
    const cue = Array.isArray(f.force_cue_world) ? f.force_cue_world : null;
    const mag = cue ? Math.hypot(cue[0] ?? 0, cue[1] ?? 0, cue[2] ?? 0) : 0;
    const k = mag > 1e-9 ? (Math.min(1, mag / 5) * 70) / mag : 0;
    this.els.cue.innerHTML = `<svg viewBox="-90 -90 180 180" width="180" height="180" aria-label="force cue, top view">
      <circle r="80" fill="#f9fafb" stroke="#d1d5db"/><line x1="-80" y1="0" x2="80" y2="0" stroke="#e5e7eb"/><line x1="0" y1="-80" x2="0" y2="80" stroke="#e5e7eb"/>
      <text x="74" y="-4" font-size="10" fill="#6b7280">x</text><text x="4" y="-72" font-size="10" fill="#6b7280">y</text>
      <defs><marker id="cue-ah" markerWidth="8" markerHeight="8" refX="4" refY="4" orient="auto"><path d="M0,0 L8,4 L0,8 z" fill="#dc2626"/></marker></defs>
      ${cue && mag * k > 4 ? `<line x1="0" y1="0" x2="${(cue[0] ?? 0) * k}" y2="${-(cue[1] ?? 0) * k}" stroke="#dc2626" stroke-width="5" marker-end="url(#cue-ah)"/>` : ""}
      <rect x="84" y="${-Math.max(0, (cue?.[2] ?? 0) * k)}" width="5" height="${Math.abs((cue?.[2] ?? 0) * k)}" fill="#dc2626"/>
    </svg><div class="mono">${cue ? `F = [${cue.slice(0, 3).map((v) => fmt(v, 2)).join(", ")}] N, |F| = ${fmt(mag, 2)} N` : "no force cue yet"}</div>`;
    const ad = f.adaptive;
    this.els.config.textContent = ad?.used
      ? `${ad.used} set${ad.decided && ad.decided !== ad.used ? ` (decided ${ad.decided}; switched: μ at the goal too low)` : ""}`
      : this.ikMode === "adaptive" ? "waiting for input" : "– (adaptive mode only)";
    clear(this.els.joints);
    const aj = ad?.active_joints;
    JOINTS.forEach((j, i) => {
      const on = Array.isArray(aj) ? aj.includes(i) : this.ikMode !== "adaptive";
      this.els.joints.appendChild(h("span", { class: `chip${on ? " on" : ""}` }, j));
    });
    clear(this.els.fb);
    const rows: [string, string][] = [
      ["IK mode", String(f.ik_mode ?? this.ikMode)],
      ["μ", fmt(f.cost?.mu, 4)],
      ["H", fmt(f.cost?.H, 4)],
      ["H joint limits", fmt(f.cost?.joint_limits, 4)],
      ["H singularity", fmt(f.cost?.singularity, 4)],
      ["goal μ (adaptive)", fmt(ad?.goal_manipulability, 4)],
    ];
    for (const [k2, v] of rows) this.els.fb.append(h("dt", {}, k2), h("dd", {}, v));
  }

  private renderMarkers(): void {
    this.els.recBtn.textContent = this.recording ? "■ Stop" : "● Record";
    this.els.recBtn.classList.toggle("on", !!this.recording);
    if (!this.recording) this.els.rec.textContent = "not recording";
    document.querySelectorAll<HTMLButtonElement>(".marker-btns button").forEach((b) => b.classList.toggle("on", this.openMarks.has(b.dataset.primitive!)));
    clear(this.els.markers);
    for (const m of this.recording?.markers ?? []) {
      this.els.markers.appendChild(h("li", {}, `${fmt(m.t, 2)} s  ${m.primitive} ${m.event}`));
    }
  }
}
