// `WS /api/v1/stream`: telemetry (100 Hz) and server events. Reconnects with backoff; while the
// socket is down (and, slowly, while it is up) `GET /api/v1/task` keeps the task view fresh.

import { API, ApiError, get } from "./api";
import { bus, live, setConnected, setTask, setTelemetry } from "./store";
import { getToken, tokenQuery } from "./token";
import type { StreamMessage, TaskView, Telemetry } from "./types";

let ws: WebSocket | null = null;
let retry = 0;
let stopped = false;
let refreshTimer: number | null = null;
let pollTimer: number | null = null;

export function wsUrl(path: string): string {
  const proto = window.location.protocol === "https:" ? "wss:" : "ws:";
  const t = getToken() ?? "";
  return `${proto}//${window.location.host}${API}${path}?token=${tokenQuery(t)}`;
}

/** Fetches the task view now (coalesced: at most one request in flight per 50 ms). */
export function refreshTask(): void {
  if (refreshTimer !== null) return;
  refreshTimer = window.setTimeout(async () => {
    refreshTimer = null;
    try {
      setTask(await get<TaskView>("/task"));
    } catch (e) {
      if (e instanceof ApiError && e.status === 401) bus.emit("unauthorized", undefined);
    }
  }, 50);
}

function onMessage(msg: StreamMessage): void {
  switch (msg.type) {
    case "hello":
      setTask(msg.task);
      break;
    case "telemetry":
      setTelemetry(msg as Telemetry);
      break;
    case "event": {
      const ev = msg.event;
      // A transition tells the new phase at once; the full view follows.
      if (ev.kind === "transition" && live.task) {
        const tr = ev.transition as { to_phase?: TaskView["phase"]; to_meta?: TaskView["meta_state"] };
        if (tr?.to_phase && tr.to_meta) setTask({ ...live.task, phase: tr.to_phase, meta_state: tr.to_meta });
      }
      bus.emit("event", ev);
      refreshTask();
      break;
    }
    case "lagged":
      refreshTask();
      break;
  }
}

function connect(): void {
  if (stopped) return;
  const sock = new WebSocket(wsUrl("/stream"));
  ws = sock;
  sock.onopen = () => {
    retry = 0;
    setConnected(true);
  };
  sock.onmessage = (m) => {
    try {
      onMessage(JSON.parse(m.data as string) as StreamMessage);
    } catch (e) {
      console.warn("bad stream message", e);
    }
  };
  sock.onclose = () => {
    if (ws === sock) ws = null;
    setConnected(false);
    if (stopped) return;
    // A refused upgrade looks like any close: ask the REST API whether the token is the cause.
    refreshTask();
    const delay = Math.min(5000, 250 * 2 ** retry++);
    window.setTimeout(connect, delay);
  };
}

export function startStream(): void {
  stopped = false;
  if (!ws) connect();
  if (pollTimer === null) {
    let n = 0;
    pollTimer = window.setInterval(() => {
      n++;
      // Every 0.5 s without the socket, every 2 s with it.
      if (!live.connected || n % 4 === 0) refreshTask();
    }, 500);
  }
}

export function stopStream(): void {
  stopped = true;
  ws?.close();
  ws = null;
  if (pollTimer !== null) window.clearInterval(pollTimer);
  pollTimer = null;
}
