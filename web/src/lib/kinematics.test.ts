import { describe, expect, it } from "vitest";

import { axisAngle, dof, forwardKinematics, fromXyzRpy, identity, mul, quatOf, translation } from "./kinematics";

const closeV = (a: readonly number[], b: readonly number[], eps = 1e-9) =>
  a.forEach((v, i) => expect(Math.abs(v - b[i]!)).toBeLessThan(eps));

describe("forward kinematics", () => {
  it("puts the Panda flange at (0.088, 0, 0.926) with R = diag(1, -1, -1) at q = 0 (SPEC 3)", () => {
    const frames = forwardKinematics("panda", identity(), new Array(7).fill(0));
    const f = frames[frames.length - 1]!;
    closeV(translation(f), [0.088, 0, 0.926]);
    closeV([f[0]!, f[5]!, f[10]!], [1, -1, -1]);
  });
  it("adds the instrument: the tip is 0.4355 m further along the flange z at q = 0", () => {
    expect(dof("panda-wrist")).toBe(10);
    const frames = forwardKinematics("panda-wrist", identity(), new Array(10).fill(0));
    closeV(translation(frames[frames.length - 1]!), [0.088, 0, 0.926 - 0.4355]);
  });
  it("applies the base pose", () => {
    const base = fromXyzRpy([0, -0.3, 0], [0, 0, Math.PI / 2]);
    const frames = forwardKinematics("panda", base, new Array(7).fill(0));
    closeV(translation(frames[frames.length - 1]!), [0, -0.3 + 0.088, 0.926]);
  });
  it("builds rotations consistently", () => {
    closeV(fromXyzRpy([0, 0, 0], [0, 0, 0.3]), axisAngle([0, 0, 1], 0.3));
    const r = mul(axisAngle([0, 0, 1], 0.5), axisAngle([1, 0, 0], 0.2));
    closeV(fromXyzRpy([0, 0, 0], [0.2, 0, 0.5]), r);
    const q = quatOf(axisAngle([0, 1, 0], 1));
    closeV(q, [0, Math.sin(0.5), 0, Math.cos(0.5)]);
  });
});
