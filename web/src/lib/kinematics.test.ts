import { describe, expect, it } from "vitest";

import { axisAngle, fromXyzRpy, mul, quatOf } from "./kinematics";

const closeV = (a: readonly number[], b: readonly number[], eps = 1e-9) =>
  a.forEach((v, i) => expect(Math.abs(v - b[i]!)).toBeLessThan(eps));

describe("transform math", () => {
  it("builds rotations consistently", () => {
    closeV(fromXyzRpy([0, 0, 0], [0, 0, 0.3]), axisAngle([0, 0, 1], 0.3));
    const r = mul(axisAngle([0, 0, 1], 0.5), axisAngle([1, 0, 0], 0.2));
    closeV(fromXyzRpy([0, 0, 0], [0.2, 0, 0.5]), r);
    const q = quatOf(axisAngle([0, 1, 0], 1));
    closeV(q, [0, Math.sin(0.5), 0, Math.cos(0.5)]);
  });
});
