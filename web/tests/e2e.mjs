#!/usr/bin/env node
// Browser end-to-end test of the suture UI against the real server.
//
// Builds nothing: it needs web/dist (npm run build) and the server binary (SUTURE_BIN, default
// ../target/debug/suture relative to web/). It starts `suture serve` on a free loopback port with
// a temporary data dir and a high --sim-speed, drives Debian's Chromium (playwright-core,
// CHROMIUM, default /usr/bin/chromium) headless, and:
//   1. checks the token screens (missing, wrong token -> 401);
//   2. opens the plan page, drags a point across the incision and sees the server's reason on
//      the invalid stitch, sets the count to 8, drags a point, validates, presses Go, and waits
//      until `phase` reads `done` (8 / 8 stitches);
//   3. in a second run (a fresh server at a lower sim speed, so that an insert lasts long enough
//      to hit) presses the e-stop in the middle of an insert and sees the fault (and no motion),
//      releases and resets, and checks the Esc key;
//   4. teleoperates with the keyboard while recording a demonstration with primitive markers,
//      sees the force cue, opens the models page, and exports the demonstration from the
//      recordings page; fails on any page error.
// Screenshots go to web/test-artifacts/ (with the server log). Exits non-zero on failure and
// always stops the server.
//
// If the server does not serve web/dist at "/" yet, the test serves it itself from a small
// same-origin proxy in front of the server (and says so).

import { spawn } from "node:child_process";
import fs from "node:fs";
import http from "node:http";
import net from "node:net";
import os from "node:os";
import path from "node:path";
import { fileURLToPath } from "node:url";

import { chromium } from "playwright-core";

const WEB = path.resolve(path.dirname(fileURLToPath(import.meta.url)), "..");
const ROOT = path.resolve(WEB, "..");
const BIN = path.resolve(WEB, process.env.SUTURE_BIN ?? "../target/debug/suture");
const CHROMIUM = process.env.CHROMIUM ?? "/usr/bin/chromium";
const DIST = path.join(WEB, "dist");
const ART = path.join(WEB, "test-artifacts");
const SPEED = process.env.SUTURE_SIM_SPEED ?? "40";
const ESTOP_SPEED = process.env.SUTURE_ESTOP_SIM_SPEED ?? "4";
const TOKEN = `e2e-${process.pid}-${Date.now().toString(36)}`;
const RUN_TIMEOUT_MS = Number(process.env.E2E_RUN_TIMEOUT_MS ?? 300_000);
const TOTAL_TIMEOUT_MS = Number(process.env.E2E_TIMEOUT_MS ?? 600_000);

const cleanups = [];
const servers = [];
let failed = false;
let currentPage = null;

function log(...a) {
  console.log(`[e2e ${new Date().toISOString().slice(11, 23)}]`, ...a);
}

function freePort() {
  return new Promise((resolve, reject) => {
    const s = net.createServer();
    s.unref();
    s.on("error", reject);
    s.listen(0, "127.0.0.1", () => {
      const { port } = s.address();
      s.close(() => resolve(port));
    });
  });
}

const sleep = (ms) => new Promise((r) => setTimeout(r, ms));

async function fetchJson(url, opts = {}) {
  const res = await fetch(url, opts);
  const text = await res.text();
  let body = null;
  try {
    body = JSON.parse(text);
  } catch {
    body = text;
  }
  return { status: res.status, body };
}

function killServer(server) {
  if (server && server.exitCode === null && server.signalCode === null) {
    try {
      server.kill("SIGTERM");
    } catch {}
    setTimeout(() => {
      if (server.exitCode === null && server.signalCode === null) {
        try {
          server.kill("SIGKILL");
        } catch {}
      }
    }, 3000).unref();
  }
}

const killServers = () => servers.forEach(killServer);

process.on("exit", () => {
  for (const s of servers) {
    if (s.exitCode === null) {
      try {
        s.kill("SIGKILL");
      } catch {}
    }
  }
});
for (const sig of ["SIGINT", "SIGTERM"]) {
  process.on(sig, () => {
    killServers();
    process.exit(130);
  });
}

async function startServer(speed, name, extra = []) {
  if (!fs.existsSync(BIN)) throw new Error(`no server binary at ${BIN} (cargo build -p suture-server, or set SUTURE_BIN)`);
  const port = await freePort();
  const dataDir = fs.mkdtempSync(path.join(os.tmpdir(), "suture-e2e-"));
  cleanups.push(() => fs.rmSync(dataDir, { recursive: true, force: true }));
  const logFile = fs.createWriteStream(path.join(ART, `${name}.log`));
  const args = ["serve", "--addr", `127.0.0.1:${port}`, "--token", TOKEN, "--data-dir", dataDir, "--sim-speed", String(speed), ...extra];
  log("starting", BIN, args.join(" "));
  const server = spawn(BIN, args, { cwd: ROOT, stdio: ["ignore", "pipe", "pipe"], env: { ...process.env, RUST_LOG: process.env.RUST_LOG ?? "info" } });
  servers.push(server);
  server.stdout.pipe(logFile);
  server.stderr.pipe(logFile);
  const base = `http://127.0.0.1:${port}`;
  const deadline = Date.now() + 60_000;
  while (Date.now() < deadline) {
    if (server.exitCode !== null) throw new Error(`the server exited with ${server.exitCode} (see test-artifacts/${name}.log)`);
    try {
      const r = await fetchJson(`${base}/api/v1/health`);
      if (r.status === 200) break;
    } catch {}
    await sleep(200);
  }
  if (Date.now() >= deadline) throw new Error("the server did not become healthy within 60 s");
  const index = await fetch(`${base}/`).then((r) => r.text()).catch(() => "");
  let ui = base;
  if (!index.includes('id="app"')) {
    ui = await startProxy(base);
    log(`NOTE: the server does not serve web/dist at / yet; serving it from a same-origin proxy at ${ui}`);
  }
  return { api: base, ui, proc: server };
}

/** A same-origin static server for web/dist with /api (HTTP and WebSocket) proxied. */
async function startProxy(apiBase) {
  const api = new URL(apiBase);
  const types = { ".html": "text/html", ".js": "text/javascript", ".css": "text/css", ".svg": "image/svg+xml", ".png": "image/png", ".json": "application/json" };
  const srv = http.createServer((req, res) => {
    if (req.url.startsWith("/api/")) {
      const p = http.request({ host: api.hostname, port: api.port, method: req.method, path: req.url, headers: req.headers }, (r) => {
        res.writeHead(r.statusCode, r.headers);
        r.pipe(res);
      });
      p.on("error", () => res.destroy());
      req.pipe(p);
      return;
    }
    const rel = decodeURIComponent(new URL(req.url, "http://x").pathname);
    let file = path.join(DIST, rel);
    if (!file.startsWith(DIST) || !fs.existsSync(file) || fs.statSync(file).isDirectory()) file = path.join(DIST, "index.html");
    res.writeHead(200, { "content-type": types[path.extname(file)] ?? "application/octet-stream" });
    fs.createReadStream(file).pipe(res);
  });
  srv.on("upgrade", (req, socket, head) => {
    const up = net.connect(Number(api.port), api.hostname, () => {
      up.write(`${req.method} ${req.url} HTTP/1.1\r\n${Object.entries(req.headers).map(([k, v]) => `${k}: ${v}`).join("\r\n")}\r\n\r\n`);
      if (head?.length) up.write(head);
      up.pipe(socket);
      socket.pipe(up);
    });
    up.on("error", () => socket.destroy());
    socket.on("error", () => up.destroy());
  });
  const port = await freePort();
  await new Promise((r) => srv.listen(port, "127.0.0.1", r));
  cleanups.push(() => srv.close());
  return `http://127.0.0.1:${port}`;
}

function assert(cond, msg) {
  if (!cond) throw new Error(`assertion failed: ${msg}`);
}

async function shot(page, name) {
  const file = path.join(ART, `${name}.png`);
  await page.screenshot({ path: file, fullPage: false });
  log("screenshot", path.relative(WEB, file));
}

async function waitPhase(page, want, timeout) {
  const want_ = Array.isArray(want) ? want : [want];
  await page.waitForFunction(
    (w) => w.includes(document.querySelector("[data-testid=phase]")?.textContent ?? ""),
    want_,
    { timeout, polling: 100 },
  );
  return page.getByTestId("phase").textContent();
}

/** The screen position of a plan point (image cm) inside the plan view. */
async function cmToScreen(page, p) {
  return page.evaluate(([x, y]) => {
    const svg = document.querySelector("[data-testid=plan-view]");
    const k = Number(svg.dataset.unitsPerCm ?? 1);
    const pt = svg.createSVGPoint();
    pt.x = x * k;
    pt.y = y * k;
    const s = pt.matrixTransform(svg.getScreenCTM());
    return [s.x, s.y];
  }, p);
}

async function dragTo(page, locator, toCm) {
  const box = await locator.boundingBox();
  assert(box, "the point to drag is visible");
  const [x0, y0] = [box.x + box.width / 2, box.y + box.height / 2];
  const [x1, y1] = await cmToScreen(page, toCm);
  await page.mouse.move(x0, y0);
  await page.mouse.down();
  await page.mouse.move((x0 + x1) / 2, (y0 + y1) / 2, { steps: 4 });
  await page.mouse.move(x1, y1, { steps: 4 });
  await page.mouse.up();
}

const pointOf = async (loc) => [Number(await loc.getAttribute("data-x")), Number(await loc.getAttribute("data-y"))];

async function main() {
  if (!fs.existsSync(path.join(DIST, "index.html"))) throw new Error("web/dist is missing: run `npm run build` (make web-build) first");
  if (!fs.existsSync(CHROMIUM)) throw new Error(`no Chromium at ${CHROMIUM} (apt-get install -y chromium, or set CHROMIUM)`);
  fs.mkdirSync(ART, { recursive: true });
  for (const f of fs.readdirSync(ART)) if (/\.(png|log)$/.test(f)) fs.rmSync(path.join(ART, f));

  // An empty model folder: the repository's models/ (trained by `make run`) must not leak in.
  const noModels = fs.mkdtempSync(path.join(os.tmpdir(), "suture-e2e-no-models-"));
  cleanups.push(() => fs.rmSync(noModels, { recursive: true, force: true }));
  const first = await startServer(SPEED, "server-run1", ["--models", noModels]);
  let apiBase = first.api;
  const ui = first.ui;
  const auth = { Authorization: `Bearer ${TOKEN}` };

  const profile = fs.mkdtempSync(path.join(os.tmpdir(), "suture-e2e-chromium-"));
  cleanups.push(() => fs.rmSync(profile, { recursive: true, force: true }));
  const context = await chromium.launchPersistentContext(profile, {
    executablePath: CHROMIUM,
    headless: true,
    viewport: { width: 1600, height: 1000 },
    args: [
      "--no-sandbox",
      "--disable-gpu",
      "--disable-quic",
      "--no-first-run",
      "--disable-background-networking",
      "--disable-component-update",
      "--disable-sync",
      // WebGL through the software rasteriser, for the 3D view.
      "--enable-unsafe-swiftshader",
      "--use-angle=swiftshader",
    ],
  });
  cleanups.unshift(() => context.close().catch(() => {}));
  const page = context.pages()[0] ?? (await context.newPage());
  currentPage = page;
  const errors = [];
  page.on("pageerror", (e) => errors.push(`page error: ${e.message}`));
  page.on("console", (m) => {
    // 401/404 answers are expected (token screens, probes); so are socket errors while the test
    // swaps servers (the stream itself is checked through the connection indicator).
    if (m.type() === "error" && !/status of 40[14]|Failed to load resource|WebSocket connection to/.test(m.text())) errors.push(`console error: ${m.text()}`);
  });
  page.setDefaultTimeout(20_000);

  // ------------------------------------------------------------------ token screens
  await page.goto(`${ui}/#/plan`);
  await page.getByTestId("token-missing").waitFor();
  await shot(page, "00-token-missing");
  await page.evaluate(() => sessionStorage.clear());
  await page.goto(`${ui}/?token=wrong-token#/plan`);
  await page.getByTestId("token-rejected").waitFor();
  await shot(page, "00-token-rejected");
  log("token screens: missing and rejected (401) shown");

  // ------------------------------------------------------------------ plan page
  await page.goto(`${ui}/?token=${TOKEN}#/plan`);
  await page.getByTestId("plan-view").waitFor();
  await page.waitForFunction(() => document.querySelectorAll("[data-testid=insertion-point]").length === 10);
  assert(!page.url().includes("token="), `the token is removed from the address bar (${page.url()})`);
  assert((await page.getByTestId("suture-count").inputValue()) === "10", "default count 10");
  assert((await page.getByTestId("exit-point").count()) === 10, "one exit point per stitch");
  assert((await page.getByTestId("phase").textContent()) === "idle", "phase idle at start");
  await page.waitForFunction(() => document.querySelector("[data-testid=validation-summary]")?.textContent?.includes("Valid plan"), null, { timeout: 30_000 });
  await shot(page, "01-plan-default");

  // Drag stitch 1's exit point across the incision: the server says why it is invalid.
  const exit0 = page.getByTestId("exit-point").nth(0);
  const before = await pointOf(exit0);
  await dragTo(page, exit0, [before[0], before[1] + 2]);
  const after = await pointOf(exit0);
  assert(Math.abs(after[0] - before[0]) < 1e-6 && Math.abs(after[1] - (before[1] + 2)) < 1e-6, `the exit point moved by 2 cm in y (${before} -> ${after})`);
  assert(Number(await page.getByTestId("coord-exit-y").nth(0).inputValue()) === after[1], "the table shows the dragged point at once");
  await page.locator("g.stitch.invalid [data-testid=stitch-reason]").first().waitFor({ timeout: 30_000 });
  const reason = await page.locator("g.stitch.invalid [data-testid=stitch-reason]").first().textContent();
  const status = await page.locator("table.coords tbody tr").nth(0).locator("td.status").textContent();
  log(`invalid stitch flagged: ${reason} / "${status}"`);
  assert(reason && reason.length > 0, "a reason code is shown on the stitch");
  await shot(page, "02-plan-invalid-stitch");

  // Count 8: redistributed at once.
  await page.getByTestId("suture-count").fill("8");
  await page.waitForFunction(() => document.querySelectorAll("[data-testid=insertion-point]").length === 8);
  assert((await page.getByTestId("exit-point").count()) === 8, "8 exit points");
  // A small drag that keeps the plan valid: stitch 2's insertion point 0.5 cm to the right.
  const ins1 = page.getByTestId("insertion-point").nth(1);
  const p1 = await pointOf(ins1);
  await dragTo(page, ins1, [p1[0] + 0.5, p1[1]]);
  const p1b = await pointOf(ins1);
  assert(Math.abs(p1b[0] - p1[0]) > 0.2 && p1b[1] === p1[1], `insertion point dragged (${p1} -> ${p1b})`);
  await page.getByTestId("validate-button").click();
  await page.waitForFunction(() => {
    const t = document.querySelector("[data-testid=validation-summary]")?.textContent ?? "";
    return t.includes("Valid plan") || (t.includes("finding") && !t.includes("checking"));
  }, null, { timeout: 30_000 });
  const summary = await page.getByTestId("validation-summary").textContent();
  assert(summary.includes("Valid plan"), `the edited 8-stitch plan validates: ${summary} ${await page.locator("table.coords td.bad").allTextContents()}`);
  await shot(page, "03-plan-8-validated");

  // Go: the plan loads into the server and runs.
  await page.getByTestId("go-button").click();
  await page.waitForURL(/#\/monitor/);
  await waitPhase(page, ["homing", "approach", "grasp", "insert", "localize_tip", "pull_out", "handover", "knot"], 30_000);
  const plan = (await fetchJson(`${apiBase}/api/v1/plan`, { headers: auth })).body;
  assert(plan.stitches.length === 8, `the server runs the 8-stitch plan (${plan.stitches.length})`);
  assert(Math.abs(plan.stitches[1].insertion_cm[0] - p1b[0]) < 1e-9, "the server has the dragged point");
  await page.waitForFunction(() => document.querySelector("[data-testid=connection]")?.classList.contains("up"), null, { timeout: 10_000 });
  await page.waitForFunction(() => document.querySelector("[data-testid=fk-note]")?.textContent?.includes("tip within") || document.querySelector(".no-webgl"), null, { timeout: 10_000 });
  if (await page.locator(".no-webgl").count()) {
    log(`WARNING: no WebGL in this browser, the 3D view is not checked: ${await page.locator(".no-webgl").textContent()}`);
  } else {
    const fk = await page.getByTestId("fk-note").textContent();
    const fkMm = Number(/within ([\d.]+) mm/.exec(fk)?.[1] ?? NaN);
    assert(fkMm < 1, `the 3D view's FK matches the streamed tip pose (${fk})`);
    log(`3D view: browser FK within ${fkMm} mm of the streamed tip`);
  }
  await waitPhase(page, ["insert", "localize_tip", "pull_out"], 60_000);
  await sleep(400);
  await shot(page, "04-monitor-running");
  const t0 = Date.now();
  await waitPhase(page, "done", RUN_TIMEOUT_MS);
  log(`run 1 done in ${((Date.now() - t0) / 1000).toFixed(1)} s after the first insert`);
  await page.waitForFunction(() => document.querySelector("[data-testid=stitch-progress]")?.textContent === "8 / 8");
  // No models in this server's folder: the monitor says the last motion ran on the plan.
  const sources = await page.getByTestId("motion-sources").textContent();
  assert(sources === "primary geometric · secondary geometric", `the monitor shows each arm's motion source (${sources})`);
  await sleep(300);
  await shot(page, "05-monitor-done");

  // ------------------------------------------------------------------ second run: e-stop
  // The first run's page keeps its UI; the other pages are checked there at the end.
  killServer(first.proc);
  // Its model folder holds one broken model, for the models page.
  const models = fs.mkdtempSync(path.join(os.tmpdir(), "suture-e2e-models-"));
  cleanups.push(() => fs.rmSync(models, { recursive: true, force: true }));
  fs.mkdirSync(path.join(models, "insert", "primary"), { recursive: true });
  fs.writeFileSync(path.join(models, "insert", "primary", "model.json"), '{"format": 99}');
  const second = await startServer(ESTOP_SPEED, "server-run2", ["--models", models]);
  apiBase = second.api;
  await page.goto(`${second.ui}/?token=${TOKEN}#/plan`);
  await page.getByTestId("plan-view").waitFor();
  await page.waitForFunction(() => document.querySelectorAll("[data-testid=insertion-point]").length === 10);
  await page.waitForFunction(() => !document.querySelector("[data-testid=go-button]")?.disabled);
  await page.getByTestId("go-button").click();
  await page.waitForURL(/#\/monitor/);
  // Press the e-stop button the moment the phase reads `insert` (from inside the page: at a high
  // sim speed an insert lasts a fraction of a second).
  await page.evaluate(
    (timeout) =>
      new Promise((resolve, reject) => {
        const el = document.querySelector("[data-testid=phase]");
        const timer = setTimeout(() => reject(new Error("no insert phase seen")), timeout);
        const check = () => {
          if (el.textContent === "insert") {
            obs.disconnect();
            clearTimeout(timer);
            document.querySelector("[data-testid=estop-button]").click();
            resolve();
          }
        };
        const obs = new MutationObserver(check);
        obs.observe(el, { childList: true, characterData: true, subtree: true });
        check();
      }),
    90_000,
  );
  await page.waitForFunction(() => document.querySelector("[data-testid=meta-state]")?.textContent === "fault", null, { timeout: 5000 });
  await page.getByTestId("fault-banner").waitFor({ state: "visible" });
  const banner = await page.getByTestId("fault-banner").textContent();
  assert(banner.includes("E-STOP"), `the fault banner names the e-stop: ${banner}`);
  const phaseAtStop = await page.getByTestId("phase").textContent();
  const task = (await fetchJson(`${apiBase}/api/v1/task`, { headers: auth })).body;
  assert(task.meta_state === "fault" && task.estop_latched, `the server is in fault with the e-stop latched (${task.meta_state})`);
  assert(phaseAtStop === "insert", `the e-stop came during the insert (phase ${phaseAtStop})`);
  const r1 = (await fetchJson(`${apiBase}/api/v1/robot`, { headers: auth })).body;
  await sleep(500);
  const r2 = (await fetchJson(`${apiBase}/api/v1/robot`, { headers: auth })).body;
  const moved = Math.max(...r1.arms.primary.q.map((q, i) => Math.abs(q - r2.arms.primary.q[i])));
  assert(r2.braked === true, "the brakes are on");
  assert(moved < 1e-3, `no motion after the e-stop (max |dq| ${moved})`);
  log(`e-stop in phase ${phaseAtStop}: fault, braked, max joint change ${moved.toExponential(2)} rad in 0.5 s`);
  await sleep(300);
  await shot(page, "06-estop-fault");

  // Release and reset from the banner, then Esc is the e-stop too.
  await page.getByTestId("estop-release").click();
  await page.getByTestId("reset-button").click();
  await page.waitForFunction(() => document.querySelector("[data-testid=meta-state]")?.textContent === "enabled");
  await page.keyboard.press("Escape");
  await page.waitForFunction(() => document.querySelector("[data-testid=meta-state]")?.textContent === "fault", null, { timeout: 5000 });
  log("Esc engaged the e-stop");
  await page.getByTestId("estop-release").click();
  await page.getByTestId("reset-button").click();
  await page.waitForFunction(() => document.querySelector("[data-testid=meta-state]")?.textContent === "enabled");

  // ------------------------------------------------------------------ teleop demonstration
  await page.getByTestId("nav-teleop").click();
  await page.waitForFunction(() => document.querySelector("[data-testid=teleop-connection]")?.classList.contains("open"), null, { timeout: 10_000 });
  await page.getByTestId("demo-name").fill("e2e-demo");
  await page.getByTestId("record-button").click();
  await page.waitForFunction(() => document.querySelector("[data-testid=record-button]")?.textContent?.includes("Stop"));
  await page.getByTestId("teleop-engage").click();
  await page.evaluate(() => document.activeElement?.blur());
  await page.keyboard.press("Digit3"); // insert: start marker
  const tipOf = async () => (await fetchJson(`${apiBase}/api/v1/robot`, { headers: auth })).body.arms.primary.tip.position_m;
  const tip0 = await tipOf();
  await page.keyboard.down("KeyW");
  // The worker reports its send rate every second: wait for a full second of streaming.
  const rateOk = await page
    .waitForFunction(() => Number(/(\d+) inputs\/s/.exec(document.querySelector("[data-testid=teleop-connection]")?.textContent ?? "")?.[1] ?? 0) >= 150, null, { timeout: 6000, polling: 100 })
    .then(() => true, () => false);
  await sleep(300);
  await page.keyboard.up("KeyW");
  await sleep(300);
  const tip1 = await tipOf();
  const dy = tip1[1] - tip0[1];
  const drift = Math.hypot(tip1[0] - tip0[0], tip1[2] - tip0[2]);
  log(`teleop: W moved the primary tip ${(dy * 1000).toFixed(1)} mm along world +y (${(drift * 1000).toFixed(1)} mm off-axis)`);
  assert(dy > 0.005 && drift < dy / 2, "holding W moves the tip along +y");
  const rateText = await page.getByTestId("teleop-connection").textContent();
  log(`teleop: ${rateText}`);
  assert(rateOk, `the device streams at >= 150 inputs/s (${rateText})`);
  await page.keyboard.press("Digit3"); // insert: end marker
  await page.waitForFunction(() => document.querySelector("[data-testid=force-cue]")?.textContent?.includes("F = ["), null, { timeout: 5000 });
  const cue = await page.locator("[data-testid=force-cue] .mono").textContent();
  const tErr = await page.getByTestId("teleop-error").textContent();
  log(`teleop: force cue "${cue.trim()}" ${tErr ? `(last message: ${tErr})` : ""}`);
  await shot(page, "07-teleop");
  await page.getByTestId("record-button").click();
  await page.waitForFunction(() => document.querySelector("[data-testid=record-button]")?.textContent?.includes("Record"));
  await page.getByTestId("teleop-engage").click();

  // ------------------------------------------------------------------ models, recordings, export
  await page.getByTestId("nav-models").click();
  await page.getByTestId("models-table").waitFor();
  assert((await page.locator("[data-testid=models-table] tbody tr.invalid").count()) === 1, "the broken model is listed with its error");
  fs.mkdirSync(path.join(models, "knot", "secondary"), { recursive: true });
  fs.writeFileSync(path.join(models, "knot", "secondary", "model.json"), "not json");
  await page.getByTestId("models-reload").click();
  await page.waitForFunction(() => document.querySelectorAll("[data-testid=models-table] tbody tr").length === 2, null, { timeout: 10_000 });
  log(`models: ${(await page.locator("[data-testid=models-table] tbody tr td.bad").allTextContents()).map((t) => t.slice(0, 60)).join(" | ")}`);
  await shot(page, "08-models");
  await page.getByTestId("nav-recordings").click();
  await page.locator("[data-testid=recordings-table] tr", { hasText: "e2e-demo" }).first().click();
  await page.getByTestId("recording-topics").waitFor();
  const [download] = await Promise.all([page.waitForEvent("download"), page.getByTestId("download-recording").click()]);
  const mcapPath = path.join(ART, "demo.mcap");
  await download.saveAs(mcapPath);
  const magic = fs.readFileSync(mcapPath).subarray(0, 5);
  assert(magic.equals(Buffer.from([0x89, 0x4d, 0x43, 0x41, 0x50])), `the download is an MCAP file (${magic.toString("hex")})`);
  log(`download: ${download.suggestedFilename()} (${fs.statSync(mcapPath).size} bytes, MCAP magic ok)`);
  fs.rmSync(mcapPath);
  await page.getByTestId("export-format").selectOption("csv");
  await page.getByTestId("export-recording").click();
  await page.waitForFunction(() => {
    const t = document.querySelector("[data-testid=export-progress]")?.textContent ?? "";
    return t.startsWith("done") || t.startsWith("export failed");
  }, null, { timeout: 60_000 });
  const exported = await page.getByTestId("export-progress").textContent();
  log(`export: ${exported}`);
  assert(exported.startsWith("done"), `the demonstration exports: ${exported}`);
  await shot(page, "09-recordings-export");
  // ------------------------------------------------------------------ optimise, undo, photo
  await page.getByTestId("nav-plan").click();
  await page.waitForFunction(() => document.querySelectorAll("[data-testid=insertion-point]").length === 10);
  const xs = async () => page.getByTestId("insertion-point").evaluateAll((els) => els.map((e) => `${e.dataset.x},${e.dataset.y}`).join(" "));
  const beforeOpt = await xs();
  await page.getByTestId("optimize-button").click();
  await page.getByTestId("toast").filter({ hasText: "Optimised" }).first().waitFor({ timeout: 60_000 });
  const afterOpt = await xs();
  assert(afterOpt !== beforeOpt, "Optimise moved the stitches");
  log(`optimise: ${await page.getByTestId("toast").filter({ hasText: "Optimised" }).first().textContent()}`);
  await page.waitForFunction(() => document.querySelector("[data-testid=validation-summary]")?.textContent?.includes("Valid plan"), null, { timeout: 30_000 });
  await shot(page, "10-plan-optimised");
  await page.evaluate(() => document.activeElement?.blur());
  await page.keyboard.press("Control+z");
  assert((await xs()) === beforeOpt, "Ctrl+Z undoes the optimisation");

  // A photo (drawn on a canvas: a pad with an incision and a ruler) with a two-point scale.
  const photo = path.join(ART, "photo-input.png");
  const dataUrl = await page.evaluate(() => {
    const c = document.createElement("canvas");
    c.width = 1200;
    c.height = 800;
    const g = c.getContext("2d");
    g.fillStyle = "#5b6470";
    g.fillRect(0, 0, 1200, 800);
    const grad = g.createRadialGradient(600, 380, 50, 600, 400, 600);
    grad.addColorStop(0, "#f2b8a8");
    grad.addColorStop(1, "#c9826f");
    g.fillStyle = grad;
    g.fillRect(60, 60, 1080, 680);
    g.strokeStyle = "#5a1410";
    g.lineWidth = 7;
    g.beginPath();
    g.moveTo(280, 410);
    g.bezierCurveTo(500, 380, 700, 430, 920, 400);
    g.stroke();
    g.fillStyle = "#f8fafc";
    g.fillRect(100, 90, 600, 18);
    g.fillStyle = "#111";
    for (let i = 0; i <= 30; i++) g.fillRect(100 + i * 20, 90, 2, i % 10 === 0 ? 18 : 9);
    return c.toDataURL("image/png");
  });
  fs.writeFileSync(photo, Buffer.from(dataUrl.split(",")[1], "base64"));
  await page.getByTestId("photo-input").setInputFiles(photo);
  await page.getByTestId("calib-distance").waitFor();
  // The ruler's 0 and 30 marks: 600 px of the 1200 px photo, i.e. 6 cm of the 12 cm pad so far.
  const [ax, ay] = await cmToScreen(page, [1, 1]);
  const [bx, by] = await cmToScreen(page, [7, 1]);
  await page.mouse.click(ax, ay);
  await page.mouse.click(bx, by);
  await page.getByTestId("calib-distance").fill("3");
  await page.getByRole("button", { name: "Apply scale" }).click();
  // 6 cm of the pad (width 12 cm = 1200 px, so 600 px) are 3 cm: 200 px/cm, a 6 x 4 cm pad.
  const size = await page.evaluate(() => {
    const d = document.querySelector("[data-testid=plan-view]").dataset;
    return [Number(d.widthCm), Number(d.heightCm)];
  });
  assert(Math.abs(size[0] - 6) < 0.01 && Math.abs(size[1] - 4) < 0.01, `the calibrated pad is 6 x 4 cm (${size})`);
  assert((await page.getByTestId("insertion-point").count()) === 10, "the stitches are laid out on the calibrated pad");
  await page.waitForFunction(() => document.querySelector("[data-testid=validation-summary]")?.textContent?.match(/Valid plan|finding/) && !document.querySelector("[data-testid=validation-summary]")?.textContent?.includes("checking"), null, { timeout: 30_000 });
  await shot(page, "11-plan-photo-calibrated");

  assert((await page.getByTestId("estop-button").count()) === 1, "the e-stop is on every page");

  assert(errors.length === 0, `no page errors:\n${errors.join("\n")}`);
  log("all checks passed");
}

const watchdog = setTimeout(() => {
  console.error(`[e2e] timed out after ${TOTAL_TIMEOUT_MS / 1000} s`);
  killServers();
  process.exit(124);
}, TOTAL_TIMEOUT_MS);

try {
  await main();
} catch (e) {
  failed = true;
  console.error(`[e2e] FAILED: ${e?.stack ?? e}`);
  if (currentPage) await shot(currentPage, "99-failure").catch(() => {});
} finally {
  for (const c of cleanups) {
    try {
      await c();
    } catch {}
  }
  killServers();
  clearTimeout(watchdog);
}
process.exit(failed ? 1 : 0);
