// The teleop socket lives in a worker, so that rendering on the page (the 3D view, plots) never
// delays the device stream: the page posts the latest input whenever it changes, the worker sends
// it every 4 ms (the browser's timer floor, 250 Hz) and forwards the server's replies, `state`
// ones at most every 50 ms (the latest wins), everything else at once.

/// <reference lib="webworker" />

type FromPage =
  | { cmd: "connect"; url: string }
  | { cmd: "input"; input: Record<string, unknown> | null }
  | { cmd: "marker"; marker: Record<string, unknown> }
  | { cmd: "send"; msg: unknown }
  | { cmd: "close" };

const ctx = self as unknown as DedicatedWorkerGlobalScope;
let ws: WebSocket | null = null;
let input: Record<string, unknown> | null = null;
let marker: Record<string, unknown> | null = null;
let sent = 0;
let lastState: string | null = null;

function open(): boolean {
  return !!ws && ws.readyState === WebSocket.OPEN;
}

ctx.onmessage = (e: MessageEvent<FromPage>) => {
  const m = e.data;
  switch (m.cmd) {
    case "connect": {
      ws?.close();
      const sock = new WebSocket(m.url);
      ws = sock;
      sock.onopen = () => ctx.postMessage({ kind: "open" });
      sock.onclose = () => {
        if (ws === sock) ws = null;
        ctx.postMessage({ kind: "close" });
      };
      sock.onmessage = (ev) => {
        const text = String(ev.data);
        if (text.startsWith('{"type":"state"') || text.includes('"type":"state"')) lastState = text;
        else ctx.postMessage({ kind: "msg", data: text });
      };
      break;
    }
    case "input":
      input = m.input;
      break;
    case "marker":
      marker = m.marker;
      break;
    case "send":
      if (open()) ws!.send(JSON.stringify(m.msg));
      break;
    case "close":
      input = null;
      ws?.close();
      ws = null;
      break;
  }
};

setInterval(() => {
  if (!input || !open()) return;
  const msg = marker ? { ...input, marker } : input;
  marker = null;
  ws!.send(JSON.stringify(msg));
  sent++;
}, 4);

setInterval(() => {
  if (lastState) {
    ctx.postMessage({ kind: "msg", data: lastState });
    lastState = null;
  }
}, 50);

setInterval(() => {
  ctx.postMessage({ kind: "rate", sent });
  sent = 0;
}, 1000);
