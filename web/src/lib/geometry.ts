// Plan geometry in the browser: the same frames and edits as planner/src/plan.rs, so that edits
// show at once (the server stays the judge: it validates every plan before it runs).
//
// Frames. Image centimetres: x right, y down, origin at the pad's top-left corner; the image shows
// exactly the `width_cm x height_cm` pad. World metres: z up; `world = origin + Rz(yaw) *
// (x / 100, -y / 100, 0)`. Image pixels: `px = cm * px_per_cm`.

import type { Calibration, Plan, PointKind, Stitch, Vec2, Vec3 } from "./types";

const EPS = 1e-9;

export const add = (a: Vec2, b: Vec2): Vec2 => [a[0] + b[0], a[1] + b[1]];
export const sub = (a: Vec2, b: Vec2): Vec2 => [a[0] - b[0], a[1] - b[1]];
export const scale = (a: Vec2, k: number): Vec2 => [a[0] * k, a[1] * k];
export const dot = (a: Vec2, b: Vec2): number => a[0] * b[0] + a[1] * b[1];
export const norm = (a: Vec2): number => Math.hypot(a[0], a[1]);
export const dist = (a: Vec2, b: Vec2): number => norm(sub(a, b));

/** Rounds away floating-point noise (1e-9 cm) so that table values read cleanly. */
export const tidy = (v: number): number => Math.round(v * 1e9) / 1e9;
const tidy2 = (p: Vec2): Vec2 => [tidy(p[0]), tidy(p[1])];

// ---------------------------------------------------------------------------------------------
// Calibration: pixels <-> centimetres <-> world

export function pxToCm(cal: Calibration, p: Vec2): Vec2 {
  return [p[0] / cal.px_per_cm, p[1] / cal.px_per_cm];
}

export function cmToPx(cal: Calibration, p: Vec2): Vec2 {
  return [p[0] * cal.px_per_cm, p[1] * cal.px_per_cm];
}

/** Image cm -> world point on the tissue surface (m). */
export function imageToWorld(cal: Calibration, p: Vec2): Vec3 {
  const s = Math.sin(cal.yaw_rad);
  const c = Math.cos(cal.yaw_rad);
  const x = p[0] / 100;
  const y = -p[1] / 100;
  const [ox, oy, oz] = cal.origin_m;
  return [ox + c * x - s * y, oy + s * x + c * y, oz];
}

/** World point -> image cm (projected onto the pad). */
export function worldToImage(cal: Calibration, p: Vec3): Vec2 {
  const s = Math.sin(cal.yaw_rad);
  const c = Math.cos(cal.yaw_rad);
  const dx = p[0] - cal.origin_m[0];
  const dy = p[1] - cal.origin_m[1];
  const x = c * dx + s * dy;
  const y = -s * dx + c * dy;
  return [x * 100, -y * 100];
}

/**
 * Two-point scale calibration: the user clicks two points of a photo (in image pixels) and says
 * how far apart they are on the tissue. Returns pixels per centimetre.
 */
export function twoPointScale(a_px: Vec2, b_px: Vec2, distance_cm: number): number {
  if (!(Number.isFinite(distance_cm) && distance_cm > 0)) {
    throw new Error("the distance must be a positive number of centimetres");
  }
  const d = dist(a_px, b_px);
  if (!(d > 1)) {
    throw new Error("pick two distinct points (at least 1 px apart)");
  }
  return d / distance_cm;
}

/**
 * Fits a plan to a photo of `width_px x height_px` at `px_per_cm`: the pad becomes the photo's
 * size in centimetres, its centre stays at the same world point, and every incision and stitch
 * point keeps its world position (its image coordinates shift by the change of the half size).
 * With `keepOnPad`, a layout that would fall off the new pad is moved onto it instead: the
 * incision keeps its position relative to the pad and the stitches are laid out along it again.
 */
export function fitPlanToPhoto(
  plan: Plan,
  width_px: number,
  height_px: number,
  px_per_cm: number,
  opts: { keepOnPad?: boolean } = {},
): Plan {
  if (!(width_px > 0 && height_px > 0 && px_per_cm > 0)) {
    throw new Error("photo size and scale must be positive");
  }
  const w = width_px / px_per_cm;
  const h = height_px / px_per_cm;
  const shift: Vec2 = [(w - plan.tissue.width_cm) / 2, (h - plan.tissue.height_cm) / 2];
  const centre: Vec2 = [plan.tissue.width_cm / 2, plan.tissue.height_cm / 2];
  const centreWorld = imageToWorld(plan.calibration, centre);
  const cal0: Calibration = { ...plan.calibration, origin_m: [0, 0, 0] };
  // origin = centre_world - Rz(yaw) * (w/200, -h/200, 0)
  const half = imageToWorld(cal0, [w / 2, h / 2]);
  const origin: Vec3 = [
    centreWorld[0] - half[0],
    centreWorld[1] - half[1],
    plan.calibration.origin_m[2],
  ];
  const mv = (p: Vec2): Vec2 => tidy2(add(p, shift));
  const fitted: Plan = {
    ...plan,
    tissue: { ...plan.tissue, width_cm: tidy(w), height_cm: tidy(h) },
    calibration: { ...plan.calibration, px_per_cm, origin_m: origin },
    incision: { start_cm: mv(plan.incision.start_cm), end_cm: mv(plan.incision.end_cm) },
    stitches: plan.stitches.map((s) => ({
      insertion_cm: mv(s.insertion_cm),
      exit_cm: mv(s.exit_cm),
    })),
  };
  if (!opts.keepOnPad) return fitted;
  const pts = [fitted.incision.start_cm, fitted.incision.end_cm, ...fitted.stitches.flatMap((s) => [s.insertion_cm, s.exit_cm])];
  if (pts.every((p) => onPad(p, fitted.tissue))) return fitted;
  // Off the new pad: the incision keeps its place relative to the pad, the stitches are laid
  // out again along it (same count and bite).
  const rel = (p: Vec2): Vec2 => tidy2([(p[0] / plan.tissue.width_cm) * w, (p[1] / plan.tissue.height_cm) * h]);
  const moved: Plan = { ...fitted, incision: { start_cm: rel(plan.incision.start_cm), end_cm: rel(plan.incision.end_cm) } };
  return { ...moved, stitches: incisionDir(moved) ? layoutCount(moved, plan.stitches.length) : moved.stitches };
}

// ---------------------------------------------------------------------------------------------
// Screen <-> view (an SVG viewBox drawn with preserveAspectRatio="xMidYMid meet")

export interface Rect {
  left: number;
  top: number;
  width: number;
  height: number;
}

export interface ViewBox {
  x: number;
  y: number;
  w: number;
  h: number;
}

function fit(rect: Rect, vb: ViewBox): { k: number; ox: number; oy: number } {
  const k = Math.min(rect.width / vb.w, rect.height / vb.h);
  const ox = rect.left + (rect.width - vb.w * k) / 2;
  const oy = rect.top + (rect.height - vb.h * k) / 2;
  return { k, ox, oy };
}

/** A client (screen) point -> view units (here: image cm). */
export function screenToView(client: Vec2, rect: Rect, vb: ViewBox): Vec2 {
  const { k, ox, oy } = fit(rect, vb);
  return [(client[0] - ox) / k + vb.x, (client[1] - oy) / k + vb.y];
}

/** View units -> a client (screen) point. */
export function viewToScreen(p: Vec2, rect: Rect, vb: ViewBox): Vec2 {
  const { k, ox, oy } = fit(rect, vb);
  return [(p[0] - vb.x) * k + ox, (p[1] - vb.y) * k + oy];
}

// ---------------------------------------------------------------------------------------------
// Grid and pad

/** Rounds to the nearest multiple of `grid` (no-op for a grid that is not positive). */
export function snap(v: number, grid: number): number {
  if (!(grid > 0) || !Number.isFinite(grid)) return v;
  return tidy(Math.round(v / grid) * grid);
}

export function snapPoint(p: Vec2, grid: number): Vec2 {
  return [snap(p[0], grid), snap(p[1], grid)];
}

export function onPad(p: Vec2, tissue: Plan["tissue"]): boolean {
  return p[0] >= -EPS && p[0] <= tissue.width_cm + EPS && p[1] >= -EPS && p[1] <= tissue.height_cm + EPS;
}

export function clampToPad(p: Vec2, tissue: Plan["tissue"]): Vec2 {
  const c = (v: number, hi: number) => Math.min(Math.max(v, 0), hi);
  return [c(p[0], tissue.width_cm), c(p[1], tissue.height_cm)];
}

/** Snaps to the grid, staying on the pad (the last grid line inside when the edge is off-grid). */
function snapOnPad(p: Vec2, grid: number, tissue: Plan["tissue"]): Vec2 {
  const inside = (v: number, hi: number) => {
    let s = snap(v, grid);
    if (s > hi + EPS) s = tidy(Math.floor(hi / grid + EPS) * grid);
    if (s < -EPS) s = 0;
    return s;
  };
  return [inside(p[0], tissue.width_cm), inside(p[1], tissue.height_cm)];
}

export interface DragOptions {
  /** Grid pitch to snap to (cm), or null for free placement. */
  grid: number | null;
}

/**
 * Where a dragged point goes: the pointer's motion since the grab is added to the point's
 * position at the grab (so a point grabbed off-centre does not jump), then kept on the pad and
 * snapped to the grid.
 */
export function dragPoint(
  pointAtGrab: Vec2,
  pointerAtGrab: Vec2,
  pointerNow: Vec2,
  tissue: Plan["tissue"],
  opts: DragOptions,
): Vec2 {
  const raw = add(pointAtGrab, sub(pointerNow, pointerAtGrab));
  const onpad = clampToPad(raw, tissue);
  return opts.grid ? snapOnPad(onpad, opts.grid, tissue) : tidy2(onpad);
}

/**
 * Moving a whole stitch: both points move by the same (snapped) delta, limited so that both
 * stay on the pad.
 */
export function dragStitch(
  stitchAtGrab: Stitch,
  pointerAtGrab: Vec2,
  pointerNow: Vec2,
  tissue: Plan["tissue"],
  opts: DragOptions,
): Stitch {
  let d = sub(pointerNow, pointerAtGrab);
  if (opts.grid) d = snapPoint(d, opts.grid);
  const pts = [stitchAtGrab.insertion_cm, stitchAtGrab.exit_cm];
  const lim = (axis: 0 | 1, hi: number) => {
    const lo = Math.max(...pts.map((p) => -p[axis]));
    const up = Math.min(...pts.map((p) => hi - p[axis]));
    return Math.min(Math.max(d[axis], lo), up);
  };
  d = [lim(0, tissue.width_cm), lim(1, tissue.height_cm)];
  return {
    insertion_cm: tidy2(add(stitchAtGrab.insertion_cm, d)),
    exit_cm: tidy2(add(stitchAtGrab.exit_cm, d)),
  };
}

// ---------------------------------------------------------------------------------------------
// Incision and stitch layout (mirrors Plan::set_count / set_spacing of the planner)

export function incisionLength(plan: Plan): number {
  return dist(plan.incision.start_cm, plan.incision.end_cm);
}

export function incisionDir(plan: Plan): Vec2 | null {
  const d = sub(plan.incision.end_cm, plan.incision.start_cm);
  const n = norm(d);
  return n > 1e-12 ? scale(d, 1 / n) : null;
}

/** Fraction along the incision of a point's projection (0 at start, 1 at end). */
export function project(plan: Plan, p: Vec2): number {
  const d = sub(plan.incision.end_cm, plan.incision.start_cm);
  const l2 = dot(d, d);
  return l2 === 0 ? 0 : dot(sub(p, plan.incision.start_cm), d) / l2;
}

/** Signed side: > 0 left of start -> end as drawn in the image, < 0 right, 0 on the line. */
export function side(plan: Plan, p: Vec2): number {
  const d = sub(plan.incision.end_cm, plan.incision.start_cm);
  const r = sub(p, plan.incision.start_cm);
  return d[0] * r[1] - d[1] * r[0];
}

export const centre = (s: Stitch): Vec2 => scale(add(s.insertion_cm, s.exit_cm), 0.5);

/** A stitch at fraction `t` along the incision, perpendicular to it, `bite` each side. */
export function stitchAt(plan: Plan, t: number, bite = plan.bite_cm): Stitch {
  const dir = incisionDir(plan);
  if (!dir) throw new Error("the incision has zero length");
  const c = add(plan.incision.start_cm, scale(sub(plan.incision.end_cm, plan.incision.start_cm), t));
  const n: Vec2 = [-dir[1], dir[0]];
  const sign = plan.insert_on_left ? 1 : -1;
  return {
    insertion_cm: tidy2(add(c, scale(n, sign * bite))),
    exit_cm: tidy2(sub(c, scale(n, sign * bite))),
  };
}

/** `count` stitches equidistant along the incision (at `(i + 0.5) / count`). */
export function layoutCount(plan: Plan, count: number): Stitch[] {
  const n = Math.max(0, Math.floor(count));
  return Array.from({ length: n }, (_, i) => stitchAt(plan, (i + 0.5) / n));
}

/** As many stitches as fit `spacing` apart (at least one), centred on the incision. */
export function layoutSpacing(plan: Plan, spacing: number): Stitch[] {
  if (!(Number.isFinite(spacing) && spacing > 0)) throw new Error("the spacing must be positive");
  const len = incisionLength(plan);
  if (len <= 1e-12) throw new Error("the incision has zero length");
  const count = Math.max(1, Math.floor(len / spacing + 1e-9));
  const dt = spacing / len;
  const first = 0.5 - (dt * (count - 1)) / 2;
  return Array.from({ length: count }, (_, i) => stitchAt(plan, first + dt * i));
}

/**
 * Changes the bite of every stitch to `bite` each side of its centre, keeping the centre and the
 * stitch's direction (manual edits survive); a zero-length stitch takes the incision's normal.
 */
export function withBite(plan: Plan, bite: number): Stitch[] {
  if (!(Number.isFinite(bite) && bite > 0)) throw new Error("the bite must be positive");
  const dir = incisionDir(plan);
  const sign = plan.insert_on_left ? 1 : -1;
  const fallback: Vec2 = dir ? [-dir[1] * sign, dir[0] * sign] : [0, 1];
  return plan.stitches.map((s) => {
    const c = centre(s);
    const d = sub(s.insertion_cm, s.exit_cm);
    const n = norm(d);
    const u = n > 1e-12 ? scale(d, 1 / n) : fallback;
    return { insertion_cm: tidy2(add(c, scale(u, bite))), exit_cm: tidy2(sub(c, scale(u, bite))) };
  });
}

/** Mean distance between consecutive stitch centres along the incision (cm), null for < 2. */
export function meanSpacing(plan: Plan): number | null {
  if (plan.stitches.length < 2) return null;
  const len = incisionLength(plan);
  const ts = plan.stitches.map((s) => project(plan, centre(s))).sort((a, b) => a - b);
  return (Math.abs(ts[ts.length - 1]! - ts[0]!) * len) / (ts.length - 1);
}

/** Mean bite (half the insertion-exit distance), null without stitches. */
export function meanBite(plan: Plan): number | null {
  if (plan.stitches.length === 0) return null;
  const sum = plan.stitches.reduce((a, s) => a + dist(s.insertion_cm, s.exit_cm) / 2, 0);
  return sum / plan.stitches.length;
}

// ---------------------------------------------------------------------------------------------
// Immutable edits

export function movePoint(plan: Plan, i: number, kind: PointKind, to: Vec2): Plan {
  const stitches = plan.stitches.map((s, j) =>
    j !== i ? s : kind === "insertion" ? { ...s, insertion_cm: to } : { ...s, exit_cm: to },
  );
  return { ...plan, stitches };
}

/** Adds a stitch keeping the order along the incision; returns the plan and the new index. */
export function addStitch(plan: Plan, s: Stitch): { plan: Plan; index: number } {
  const t = project(plan, centre(s));
  let at = plan.stitches.findIndex((x) => project(plan, centre(x)) > t);
  if (at < 0) at = plan.stitches.length;
  const stitches = [...plan.stitches.slice(0, at), s, ...plan.stitches.slice(at)];
  return { plan: { ...plan, stitches }, index: at };
}

/** A new stitch in the widest gap along the incision (or its middle for an empty plan). */
export function addStitchInGap(plan: Plan): { plan: Plan; index: number } {
  const ts = [0, ...plan.stitches.map((s) => project(plan, centre(s))).sort((a, b) => a - b), 1];
  let best = 0.5;
  let widest = -1;
  for (let i = 0; i + 1 < ts.length; i++) {
    const gap = ts[i + 1]! - ts[i]!;
    if (gap > widest) {
      widest = gap;
      best = (ts[i]! + ts[i + 1]!) / 2;
    }
  }
  return addStitch(plan, stitchAt(plan, Math.min(1, Math.max(0, best))));
}

export function removeStitch(plan: Plan, i: number): Plan {
  return { ...plan, stitches: plan.stitches.filter((_, j) => j !== i) };
}

export function snapAll(plan: Plan): Plan {
  const g = plan.grid_cm;
  return {
    ...plan,
    stitches: plan.stitches.map((s) => ({
      insertion_cm: snapPoint(s.insertion_cm, g),
      exit_cm: snapPoint(s.exit_cm, g),
    })),
  };
}

/** Grid line positions from 0 to `extent` (inclusive where it lands on the grid). */
export function gridLines(extent: number, grid: number): number[] {
  if (!(grid > 0) || !(extent > 0)) return [];
  const n = Math.floor(extent / grid + 1e-9);
  return Array.from({ length: n + 1 }, (_, i) => tidy(i * grid));
}
