// The UI's shared live state: the task, the latest telemetry frame, the stream's connection.
// One tiny typed emitter, no framework.

import type { ServerEvent, TaskView, Telemetry } from "./types";

type Events = {
  task: TaskView;
  telemetry: Telemetry;
  event: ServerEvent;
  connection: boolean;
  unauthorized: void;
};

type Handler<T> = (v: T) => void;

class Emitter {
  private handlers = new Map<keyof Events, Set<Handler<never>>>();
  on<K extends keyof Events>(k: K, fn: Handler<Events[K]>): () => void {
    let set = this.handlers.get(k);
    if (!set) this.handlers.set(k, (set = new Set()));
    set.add(fn as Handler<never>);
    return () => set.delete(fn as Handler<never>);
  }
  emit<K extends keyof Events>(k: K, v: Events[K]): void {
    this.handlers.get(k)?.forEach((fn) => {
      try {
        (fn as Handler<Events[K]>)(v);
      } catch (e) {
        console.error(e);
      }
    });
  }
}

export const bus = new Emitter();

export const live: {
  task: TaskView | null;
  telemetry: Telemetry | null;
  connected: boolean;
} = { task: null, telemetry: null, connected: false };

export function setTask(t: TaskView): void {
  live.task = t;
  bus.emit("task", t);
}

export function setTelemetry(t: Telemetry): void {
  live.telemetry = t;
  bus.emit("telemetry", t);
}

export function setConnected(c: boolean): void {
  if (live.connected === c) return;
  live.connected = c;
  bus.emit("connection", c);
}
