import { describe, expect, it } from "vitest";
import { describeSources } from "./sources";

describe("describeSources", () => {
  it("names each arm's source and the slow-down of a learned motion", () => {
    const e = { kind: "executing", sources: ["model", "geometric"], time_scale: 1.2345, refused_models: [] };
    expect(describeSources(e)).toBe("primary model · secondary geometric (slowed 1.23x)");
  });
  it("says nothing about time on the planned clock", () => {
    expect(describeSources({ kind: "executing", sources: ["geometric", "geometric"], time_scale: 1 })).toBe("primary geometric · secondary geometric");
  });
  it("shows a dash before any motion or for a malformed event", () => {
    expect(describeSources(null)).toBe("–");
    expect(describeSources({ kind: "executing", sources: "model" })).toBe("–");
    expect(describeSources({ kind: "executing", sources: ["model", "geometric"], mean_w: [0.5371, null], time_scale: 1 })).toBe(
      "primary model (w 0.54) · secondary geometric",
    );
  });
});
