// The API token: taken from the page URL (`?token=...`, as `suture serve` prints it), kept in
// sessionStorage for this tab, and removed from the address bar so it does not end up in
// bookmarks or screenshots. API calls send `Authorization: Bearer <token>`; the WebSocket,
// which cannot set headers, sends `?token=` (server/src/app.rs `presented_token`).

const KEY = "suture.token";

export function takeTokenFromUrl(loc: Location = window.location): string | null {
  const params = new URLSearchParams(loc.search);
  const t = params.get("token");
  if (t === null) return null;
  params.delete("token");
  const rest = params.toString();
  const url = loc.pathname + (rest ? `?${rest}` : "") + loc.hash;
  window.history.replaceState(null, "", url);
  return t.trim();
}

export function initToken(): string | null {
  const fromUrl = takeTokenFromUrl();
  if (fromUrl) setToken(fromUrl);
  return getToken();
}

export function getToken(): string | null {
  try {
    return window.sessionStorage.getItem(KEY);
  } catch {
    return memory;
  }
}

let memory: string | null = null;

export function setToken(t: string | null): void {
  memory = t;
  try {
    if (t) window.sessionStorage.setItem(KEY, t);
    else window.sessionStorage.removeItem(KEY);
  } catch {
    /* storage disabled: the in-memory copy serves this page */
  }
}

/**
 * The token as a query value. The server compares the raw query text (it does not
 * percent-decode), so URL-safe tokens (the generated ones are hex) go as they are.
 */
export function tokenQuery(t: string): string {
  return /^[A-Za-z0-9._~-]+$/.test(t) ? t : encodeURIComponent(t);
}
