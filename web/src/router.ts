// Hash routes: #/plan, #/monitor, #/teleop, #/models, #/recordings.

export const ROUTES = ["plan", "monitor", "teleop", "models", "recordings"] as const;
export type Route = (typeof ROUTES)[number];

export function currentRoute(): Route {
  const r = window.location.hash.replace(/^#\/?/, "").split(/[/?]/)[0] as Route;
  return ROUTES.includes(r) ? r : "plan";
}

export function navigate(r: Route): void {
  if (currentRoute() === r && window.location.hash) return;
  window.location.hash = `#/${r}`;
}
