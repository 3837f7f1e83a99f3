// The shell: token check, header with the task status and the always-visible e-stop, routing.

import "./style.css";

import { ApiError, describe, get, onUnauthorized, post } from "./lib/api";
import { clear, h, type Page, toast } from "./lib/dom";
import { bus, live, setTask } from "./lib/store";
import { refreshTask, startStream, stopStream } from "./lib/stream";
import { initToken, setToken } from "./lib/token";
import type { TaskView } from "./lib/types";
import { currentRoute, type Route } from "./router";

const app = document.getElementById("app")!;

const loaders: Record<Route, () => Promise<Page>> = {
  plan: async () => new (await import("./pages/plan")).PlanPage(),
  monitor: async () => new (await import("./pages/monitor")).MonitorPage(),
  teleop: async () => new (await import("./pages/teleop")).TeleopPage(),
  models: async () => new (await import("./pages/models")).ModelsPage(),
  recordings: async () => new (await import("./pages/recordings")).RecordingsPage(),
};

const TITLES: Record<Route, string> = {
  plan: "Plan",
  monitor: "Execution",
  teleop: "Teleop",
  models: "Models",
  recordings: "Recordings",
};

let page: Page | null = null;
let pageRoot: HTMLElement | null = null;
let shellBuilt = false;
let mountSeq = 0;

// ------------------------------------------------------------------------------------- token

function tokenScreen(reason: "missing" | "rejected" | "unreachable", detail = ""): void {
  stopStream();
  page?.unmount();
  page = null;
  shellBuilt = false;
  clear(app);
  const input = h("input", { type: "password", id: "token-input", "data-testid": "token-input", placeholder: "token", autocomplete: "off", spellcheck: "false" });
  const submit = (e: Event) => {
    e.preventDefault();
    const t = input.value.trim();
    if (!t) return;
    setToken(t);
    void boot();
  };
  const titles = {
    missing: "An access token is needed",
    rejected: "The access token was rejected",
    unreachable: "The suture server cannot be reached",
  };
  const texts = {
    missing:
      "Open the UI with the address that `suture serve` prints (it ends in ?token=…), or paste the token below. It is kept for this browser tab only.",
    rejected:
      "The server answered 401: the token is wrong, or the server was restarted with another one. Open the address `suture serve` printed, or paste the current token.",
    unreachable: `The API did not answer (${detail}). Is \`suture serve\` running?`,
  };
  app.appendChild(
    h(
      "div",
      { class: "token-screen", "data-testid": `token-${reason}` },
      h(
        "form",
        { class: "token-card", onsubmit: submit },
        h("div", { class: "brand big" }, "suture"),
        h("h1", {}, titles[reason]),
        h("p", {}, texts[reason]),
        reason === "unreachable"
          ? h("button", { class: "btn primary", type: "button", onclick: () => void boot() }, "Retry")
          : h("div", { class: "token-row" }, input, h("button", { class: "btn primary", type: "submit" }, "Connect")),
      ),
    ),
  );
  if (reason !== "unreachable") input.focus();
}

// ------------------------------------------------------------------------------------- e-stop

async function estop(): Promise<void> {
  const btn = document.querySelector<HTMLButtonElement>("[data-testid=estop-button]");
  btn?.classList.add("pressed");
  try {
    const r = await post<{ task?: TaskView }>("/estop");
    if (r?.task) setTask(r.task);
    toast("E-STOP engaged: brakes on", "error");
  } catch (e) {
    toast(`E-STOP request failed: ${describe(e)}: use the hardware e-stop`, "error", 15000);
  } finally {
    btn?.classList.remove("pressed");
    refreshTask();
  }
}

async function taskAction(path: string, label: string): Promise<void> {
  try {
    const r = await post<{ task?: TaskView }>(path);
    if (r?.task) setTask(r.task);
  } catch (e) {
    toast(`${label}: ${describe(e)}`, "error", 8000);
  } finally {
    refreshTask();
  }
}

// ------------------------------------------------------------------------------------- shell

function buildShell(): void {
  clear(app);
  const nav = h(
    "nav",
    { class: "tabs" },
    ...(Object.keys(TITLES) as Route[]).map((r) => h("a", { href: `#/${r}`, "data-route": r, "data-testid": `nav-${r}` }, TITLES[r])),
  );
  const status = h(
    "div",
    { class: "status" },
    h("span", { class: "label" }, "phase"),
    h("span", { class: "pill phase", "data-testid": "phase" }, "…"),
    h("span", { class: "pill meta", "data-testid": "meta-state" }, "…"),
    h("span", { class: "label" }, "stitch"),
    h(
      "span",
      { class: "progress-wrap" },
      h("span", { class: "progress-text", "data-testid": "stitch-progress" }, "–"),
      h("span", { class: "bar" }, h("span", { class: "fill" })),
    ),
    h("span", { class: "conn", "data-testid": "connection", title: "telemetry stream" }),
  );
  const estopBtn = h(
    "button",
    { class: "estop", "data-testid": "estop-button", title: "Emergency stop (Esc)", onclick: () => void estop() },
    h("span", {}, "E-STOP"),
    h("small", {}, "Esc"),
  );
  const header = h("header", { class: "top" }, h("div", { class: "brand" }, "suture"), nav, status, estopBtn);
  const banner = h("div", { class: "fault-banner hidden", "data-testid": "fault-banner", role: "alert" });
  pageRoot = h("main", { class: "page" });
  app.append(header, banner, pageRoot);
  shellBuilt = true;
  renderStatus(live.task);
}

function renderStatus(t: TaskView | null): void {
  if (!shellBuilt) return;
  const phase = app.querySelector<HTMLElement>("[data-testid=phase]")!;
  const meta = app.querySelector<HTMLElement>("[data-testid=meta-state]")!;
  const prog = app.querySelector<HTMLElement>("[data-testid=stitch-progress]")!;
  const fill = app.querySelector<HTMLElement>(".progress-wrap .fill")!;
  const banner = app.querySelector<HTMLElement>("[data-testid=fault-banner]")!;
  if (!t) return;
  phase.textContent = t.phase;
  phase.dataset.phase = t.phase;
  meta.textContent = t.meta_state;
  meta.dataset.meta = t.meta_state;
  prog.textContent = `${t.completed_stitches} / ${t.total_stitches}`;
  prog.dataset.completed = String(t.completed_stitches);
  prog.dataset.total = String(t.total_stitches);
  fill.style.width = `${t.total_stitches ? (100 * t.completed_stitches) / t.total_stitches : 0}%`;
  const fault = t.meta_state === "fault";
  banner.classList.toggle("hidden", !fault && !t.estop_latched);
  clear(banner);
  if (fault || t.estop_latched) {
    const parts: (HTMLElement | null)[] = [
      h("strong", {}, t.estop_latched ? "E-STOP LATCHED" : "FAULT"),
      h("span", {}, t.last_error ? ` ${t.last_error}` : t.estop_latched ? " Brakes engaged; nothing moves." : ""),
      t.estop_latched
        ? h("button", { class: "btn small", "data-testid": "estop-release", onclick: () => void taskAction("/estop/release", "Release") }, "Release e-stop")
        : null,
      !t.estop_latched
        ? h("button", { class: "btn small", "data-testid": "reset-button", onclick: () => void taskAction("/task/reset", "Reset") }, "Reset")
        : null,
    ];
    banner.append(...parts.filter((p): p is HTMLElement => p !== null));
  }
}

function renderConnection(c: boolean): void {
  const el = app.querySelector<HTMLElement>("[data-testid=connection]");
  if (!el) return;
  el.classList.toggle("up", c);
  el.title = c ? "telemetry stream connected" : "telemetry stream disconnected (reconnecting)";
}

async function mountRoute(): Promise<void> {
  if (!shellBuilt || !pageRoot) return;
  const route = currentRoute();
  const seq = ++mountSeq;
  app.querySelectorAll<HTMLAnchorElement>("nav.tabs a").forEach((a) => a.classList.toggle("active", a.dataset.route === route));
  document.title = `suture · ${TITLES[route]}`;
  page?.unmount();
  page = null;
  clear(pageRoot);
  const next = await loaders[route]();
  if (seq !== mountSeq || !pageRoot) return;
  page = next;
  pageRoot.dataset.route = route;
  page.mount(pageRoot);
}

// ------------------------------------------------------------------------------------- boot

let wired = false;

function wireOnce(): void {
  if (wired) return;
  wired = true;
  bus.on("task", renderStatus);
  bus.on("connection", renderConnection);
  bus.on("unauthorized", () => tokenScreen("rejected"));
  onUnauthorized(() => tokenScreen("rejected"));
  window.addEventListener("hashchange", () => void mountRoute());
  // Esc is the e-stop everywhere (also inside inputs), while the UI is connected.
  window.addEventListener(
    "keydown",
    (e) => {
      if (e.key === "Escape" && shellBuilt && !e.repeat) {
        e.preventDefault();
        void estop();
      }
    },
    { capture: true },
  );
}

async function boot(): Promise<void> {
  wireOnce();
  const token = initToken();
  if (!token) {
    tokenScreen("missing");
    return;
  }
  try {
    setTask(await get<TaskView>("/task"));
  } catch (e) {
    if (e instanceof ApiError && e.status === 401) {
      tokenScreen("rejected");
    } else {
      tokenScreen("unreachable", describe(e));
    }
    return;
  }
  buildShell();
  startStream();
  await mountRoute();
}

void boot();
