// The REST client: JSON in and out, the bearer token on every call, and one error type that
// carries the server's `{"error": {"code", "message", "details"}}`.

import { getToken } from "./token";

export const API = "/api/v1";

export class ApiError extends Error {
  constructor(
    readonly status: number,
    readonly code: string,
    message: string,
    readonly details: unknown = null,
    readonly path = "",
  ) {
    super(message);
    this.name = "ApiError";
  }

  /** The route does not exist on this server (yet): the UI says so instead of failing. */
  get missing(): boolean {
    return this.status === 404 || this.status === 405;
  }
}

type Listener = () => void;
const unauthorizedListeners = new Set<Listener>();

/** Called on every 401 (missing or wrong token). */
export function onUnauthorized(fn: Listener): () => void {
  unauthorizedListeners.add(fn);
  return () => unauthorizedListeners.delete(fn);
}

export function authHeaders(): Record<string, string> {
  const t = getToken();
  return t ? { Authorization: `Bearer ${t}` } : {};
}

export async function request<T>(
  method: string,
  path: string,
  body?: unknown,
  opts: { signal?: AbortSignal; raw?: boolean } = {},
): Promise<T> {
  const headers: Record<string, string> = { Accept: "application/json", ...authHeaders() };
  let payload: BodyInit | undefined;
  if (body !== undefined) {
    headers["Content-Type"] = "application/json";
    payload = JSON.stringify(body);
  }
  let res: Response;
  try {
    res = await fetch(API + path, { method, headers, body: payload, signal: opts.signal ?? null });
  } catch (e) {
    if ((e as Error).name === "AbortError") throw e;
    throw new ApiError(0, "network", `the server cannot be reached (${(e as Error).message})`, null, path);
  }
  const text = await res.text();
  let json: unknown = null;
  if (text) {
    try {
      json = JSON.parse(text);
    } catch {
      json = null;
    }
  }
  if (!res.ok) {
    const err = (json as { error?: { code?: string; message?: string; details?: unknown } } | null)?.error;
    if (res.status === 401) unauthorizedListeners.forEach((fn) => fn());
    const message =
      err?.message ??
      (res.status === 404 ? `${method} ${API}${path} is not available on this server` : `HTTP ${res.status}`);
    throw new ApiError(res.status, err?.code ?? `http_${res.status}`, message, err?.details ?? null, path);
  }
  return (opts.raw ? text : json) as T;
}

export const get = <T>(path: string, signal?: AbortSignal) => request<T>("GET", path, undefined, { signal });
export const post = <T>(path: string, body?: unknown) => request<T>("POST", path, body);
export const put = <T>(path: string, body?: unknown) => request<T>("PUT", path, body);

/** A readable one-liner for an error of any kind. */
export function describe(e: unknown): string {
  if (e instanceof ApiError) {
    if (e.missing) return `not available on this server yet (${e.path ? API + e.path : "404"})`;
    return e.status ? `${e.message} (${e.status} ${e.code})` : e.message;
  }
  return e instanceof Error ? e.message : String(e);
}

/** Whether a route exists: 404 means no; anything else (even 400/426 for a WS route) yes. */
export async function routeExists(path: string): Promise<boolean> {
  try {
    const res = await fetch(API + path, { headers: authHeaders() });
    return res.status !== 404;
  } catch {
    return false;
  }
}
