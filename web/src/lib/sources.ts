import type { ServerEvent } from "./types";

/**
 * `primary model (w 0.54) · secondary geometric` (the model's mean blend weight w, and the
 * slow-down when a learned path needed one).
 */
export function describeSources(e: ServerEvent | null): string {
  if (!e || !Array.isArray(e.sources)) return "–";
  const arms = ["primary", "secondary"];
  const meanW = Array.isArray(e.mean_w) ? (e.mean_w as unknown[]) : [];
  const text = (e.sources as string[])
    .map((s, i) => {
      const w = meanW[i];
      return `${arms[i] ?? `arm ${i}`} ${s}${typeof w === "number" ? ` (w ${w.toFixed(2)})` : ""}`;
    })
    .join(" · ");
  const scale = typeof e.time_scale === "number" && e.time_scale > 1 ? ` (slowed ${e.time_scale.toFixed(2)}x)` : "";
  return text + scale;
}
