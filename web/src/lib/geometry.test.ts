import { describe, expect, it } from "vitest";

import {
  addStitch,
  addStitchInGap,
  clampToPad,
  cmToPx,
  dragPoint,
  dragStitch,
  fitPlanToPhoto,
  gridLines,
  imageToWorld,
  layoutCount,
  layoutSpacing,
  meanBite,
  meanSpacing,
  movePoint,
  project,
  pxToCm,
  screenToView,
  side,
  snap,
  snapAll,
  twoPointScale,
  viewToScreen,
  withBite,
  worldToImage,
} from "./geometry";
import { defaultPlan } from "./defaultPlan";
import type { Vec2 } from "./types";

const close = (a: number, b: number, eps = 1e-9) => expect(Math.abs(a - b)).toBeLessThan(eps);
const closeV = (a: readonly number[], b: readonly number[], eps = 1e-9) => {
  expect(a.length).toBe(b.length);
  a.forEach((v, i) => close(v, b[i]!, eps));
};

describe("calibration", () => {
  const plan = defaultPlan();
  const cal = plan.calibration;

  it("converts pixels and centimetres both ways", () => {
    closeV(pxToCm(cal, [100, 25]), [2, 0.5]);
    closeV(cmToPx(cal, [2, 0.5]), [100, 25]);
    closeV(pxToCm(cal, cmToPx(cal, [3.3, 7.1])), [3.3, 7.1]);
  });

  it("maps the default pad centre to the world origin, with image y pointing to world -y", () => {
    closeV(imageToWorld(cal, [6, 4]), [0, 0, 0.12]);
    closeV(imageToWorld(cal, [0, 0]), [-0.06, 0.04, 0.12]);
    // 1 cm down in the image = 1 cm towards world -y (the primary's side).
    closeV(imageToWorld(cal, [6, 5]), [0, -0.01, 0.12]);
  });

  it("round-trips image -> world -> image under a yaw", () => {
    const yawed = { ...cal, yaw_rad: 0.7, origin_m: [0.1, -0.2, 0.3] as [number, number, number] };
    const p: Vec2 = [4.25, 1.5];
    closeV(worldToImage(yawed, imageToWorld(yawed, p)), p);
    // Rz(yaw) rotates image x onto (cos, sin).
    const w = imageToWorld(yawed, [100, 0]);
    closeV([w[0] - 0.1, w[1] + 0.2], [Math.cos(0.7), Math.sin(0.7)]);
  });

  it("derives the scale from two clicked points and a known distance", () => {
    close(twoPointScale([10, 10], [310, 410], 10), 50); // 500 px over 10 cm
    expect(() => twoPointScale([0, 0], [0, 0], 5)).toThrow();
    expect(() => twoPointScale([0, 0], [100, 0], 0)).toThrow();
    expect(() => twoPointScale([0, 0], [100, 0], Number.NaN)).toThrow();
  });

  it("fits the pad to a photo keeping every point's world position", () => {
    const fitted = fitPlanToPhoto(plan, 1600, 1200, 100); // 16 x 12 cm
    close(fitted.tissue.width_cm, 16);
    close(fitted.tissue.height_cm, 12);
    close(fitted.calibration.px_per_cm, 100);
    const before = plan.stitches.map((s) => imageToWorld(plan.calibration, s.insertion_cm));
    const after = fitted.stitches.map((s) => imageToWorld(fitted.calibration, s.insertion_cm));
    before.forEach((b, i) => closeV(after[i]!, b));
    closeV(
      imageToWorld(fitted.calibration, fitted.incision.start_cm),
      imageToWorld(plan.calibration, plan.incision.start_cm),
    );
    // Same under a yaw.
    const yawed = { ...plan, calibration: { ...plan.calibration, yaw_rad: 0.4 } };
    const f2 = fitPlanToPhoto(yawed, 800, 500, 40);
    closeV(
      imageToWorld(f2.calibration, f2.stitches[3]!.exit_cm),
      imageToWorld(yawed.calibration, yawed.stitches[3]!.exit_cm),
    );
    expect(() => fitPlanToPhoto(plan, 0, 10, 10)).toThrow();
  });

  it("moves a layout that would fall off a smaller pad onto it, when asked", () => {
    // 6 x 4 cm: the 10 cm incision does not fit around the same centre.
    const kept = fitPlanToPhoto(plan, 600, 400, 100);
    expect(kept.stitches.some((s) => s.insertion_cm[0] < 0)).toBe(true);
    const moved = fitPlanToPhoto(plan, 600, 400, 100, { keepOnPad: true });
    closeV(moved.incision.start_cm, [0.5, 2]);
    closeV(moved.incision.end_cm, [5.5, 2]);
    expect(moved.stitches).toHaveLength(10);
    for (const s of moved.stitches) {
      expect(s.insertion_cm[0]).toBeGreaterThan(0.5);
      expect(s.insertion_cm[0]).toBeLessThan(5.5);
      close(s.insertion_cm[1], 2.5);
      close(s.exit_cm[1], 1.5);
    }
    // A layout that fits stays where it is (world positions kept).
    const big = fitPlanToPhoto(plan, 1600, 1200, 100, { keepOnPad: true });
    closeV(big.stitches[0]!.insertion_cm, [plan.stitches[0]!.insertion_cm[0] + 2, plan.stitches[0]!.insertion_cm[1] + 2]);
  });
});

describe("screen <-> view", () => {
  // A 12 x 8 cm view in a 600 x 600 px box at (100, 50): letterboxed, 50 px/cm, 100 px bands.
  const rect = { left: 100, top: 50, width: 600, height: 600 };
  const vb = { x: 0, y: 0, w: 12, h: 8 };
  it("maps corners and centre like preserveAspectRatio meet", () => {
    closeV(screenToView([100, 150], rect, vb), [0, 0]);
    closeV(screenToView([700, 550], rect, vb), [12, 8]);
    closeV(screenToView([400, 350], rect, vb), [6, 4]);
  });
  it("is the inverse of viewToScreen, also with a viewBox offset", () => {
    const vb2 = { x: -1, y: -0.5, w: 14, h: 9 };
    const p: Vec2 = [3.7, 6.2];
    closeV(screenToView(viewToScreen(p, rect, vb2), rect, vb2), p);
  });
});

describe("grid snapping", () => {
  it("rounds to the nearest 0.5 cm without float noise", () => {
    expect(snap(1.24, 0.5)).toBe(1);
    expect(snap(1.26, 0.5)).toBe(1.5);
    expect(snap(0.1 + 0.2 + 4.2, 0.5)).toBe(4.5);
    expect(snap(-0.3, 0.5)).toBe(-0.5);
    expect(snap(1.3, 0)).toBe(1.3);
  });
  it("snaps a whole plan to its grid", () => {
    const p = movePoint(defaultPlan(), 2, "exit", [3.6, 3.2]);
    const s = snapAll(p);
    expect(s.stitches[2]!.exit_cm).toEqual([3.5, 3]);
  });
  it("lists grid lines over the pad", () => {
    expect(gridLines(2, 0.5)).toEqual([0, 0.5, 1, 1.5, 2]);
    expect(gridLines(1.2, 0.5)).toEqual([0, 0.5, 1]);
    expect(gridLines(12, 0.5)).toHaveLength(25);
  });
});

describe("dragging", () => {
  const tissue = { width_cm: 12, height_cm: 8, thickness_mm: 10 };
  it("moves a point by the pointer's motion, not to the pointer", () => {
    // Grabbed 0.2 cm right of the point's centre: the offset is kept.
    const p = dragPoint([3, 4.5], [3.2, 4.5], [4.2, 5.0], tissue, { grid: null });
    closeV(p, [4, 5]);
  });
  it("snaps to the grid while dragging", () => {
    expect(dragPoint([3, 4.5], [3, 4.5], [3.8, 5.1], tissue, { grid: 0.5 })).toEqual([4, 5]);
    expect(dragPoint([3, 4.5], [3, 4.5], [3.7, 5.3], tissue, { grid: 0.5 })).toEqual([3.5, 5.5]);
  });
  it("keeps the point on the pad, also when the pad edge is off the grid", () => {
    expect(dragPoint([3, 4.5], [3, 4.5], [-5, 20], tissue, { grid: 0.5 })).toEqual([0, 8]);
    const odd = { width_cm: 11.8, height_cm: 7.9, thickness_mm: 10 };
    expect(dragPoint([3, 4.5], [3, 4.5], [11.79, 7.89], odd, { grid: 0.5 })).toEqual([11.5, 7.5]);
    expect(clampToPad([13, -1], tissue)).toEqual([12, 0]);
  });
  it("moves a whole stitch rigidly and stops both points at the pad edge", () => {
    const s = { insertion_cm: [3, 4.5] as Vec2, exit_cm: [3, 3.5] as Vec2 };
    const moved = dragStitch(s, [3, 4], [4.1, 4.6], tissue, { grid: 0.5 });
    expect(moved).toEqual({ insertion_cm: [4, 5], exit_cm: [4, 4] });
    const up = dragStitch(s, [3, 4], [3, -10], tissue, { grid: null });
    expect(up).toEqual({ insertion_cm: [3, 1], exit_cm: [3, 0] });
  });
});

describe("stitch layout", () => {
  it("reproduces the planner's default plan", () => {
    const p = defaultPlan();
    const s = layoutCount(p, 10);
    s.forEach((st, i) => {
      closeV(st.insertion_cm, [1.5 + i, 4.5]);
      closeV(st.exit_cm, [1.5 + i, 3.5]);
    });
    expect(s).toEqual(p.stitches);
  });
  it("redistributes 8 stitches equidistantly with mirrored exits", () => {
    const p = defaultPlan();
    const s = layoutCount(p, 8);
    expect(s).toHaveLength(8);
    s.forEach((st, i) => {
      close(st.insertion_cm[0], 1 + (10 * (i + 0.5)) / 8);
      close(st.insertion_cm[1], 4.5);
      close(st.exit_cm[1], 3.5);
      // Insertions on the left of start -> end (the primary's side), exits opposite.
      expect(side(p, st.insertion_cm)).toBeGreaterThan(0);
      expect(side(p, st.exit_cm)).toBeLessThan(0);
    });
    close(meanSpacing({ ...p, stitches: s })!, 1.25);
    expect(layoutCount(p, 0)).toEqual([]);
  });
  it("lays out by spacing like Plan::set_spacing", () => {
    const p = defaultPlan();
    const s = layoutSpacing(p, 1.5); // floor(10 / 1.5) = 6, centred: 6 - 3.75 ... 6 + 3.75
    expect(s).toHaveLength(6);
    close(s[0]!.insertion_cm[0], 2.25);
    close(s[5]!.insertion_cm[0], 9.75);
    expect(layoutSpacing(p, 20)).toHaveLength(1);
    expect(() => layoutSpacing(p, 0)).toThrow();
  });
  it("follows a diagonal incision and the insert side flag", () => {
    const p = { ...defaultPlan(), incision: { start_cm: [2, 2] as Vec2, end_cm: [10, 6] as Vec2 } };
    const s = layoutCount(p, 4);
    for (const st of s) {
      expect(side(p, st.insertion_cm)).toBeGreaterThan(0);
      close(Math.hypot(st.insertion_cm[0] - st.exit_cm[0], st.insertion_cm[1] - st.exit_cm[1]), 1);
    }
    const right = layoutCount({ ...p, insert_on_left: false }, 4);
    for (const st of right) expect(side(p, st.insertion_cm)).toBeLessThan(0);
  });
  it("changes the bite keeping centres and directions of edited stitches", () => {
    const p = movePoint(defaultPlan(), 0, "exit", [2.5, 3.5]); // a slanted stitch
    const b = withBite(p, 1);
    close(meanBite({ ...p, stitches: b })!, 1);
    const c0 = [(b[0]!.insertion_cm[0] + b[0]!.exit_cm[0]) / 2, (b[0]!.insertion_cm[1] + b[0]!.exit_cm[1]) / 2];
    closeV(c0, [2, 4]);
    close(b[1]!.insertion_cm[1], 5);
    close(b[1]!.exit_cm[1], 3);
  });
  it("adds stitches in order along the incision", () => {
    const p = defaultPlan();
    const { plan, index } = addStitch(p, { insertion_cm: [3, 4.5], exit_cm: [3, 3.5] });
    expect(index).toBe(2);
    expect(plan.stitches).toHaveLength(11);
    const few = { ...p, stitches: layoutCount(p, 2) }; // at 3.5 and 8.5: widest gap between
    const g = addStitchInGap(few);
    expect(g.index).toBe(1);
    close(g.plan.stitches[1]!.insertion_cm[0], 6);
    close(project(p, [6, 0]), 0.5);
  });
});
