import type { ServerEvent } from "./types";

/** `primary model · secondary geometric` (and the slow-down, when a learned path needed one). */
export function describeSources(e: ServerEvent | null): string {
  if (!e || !Array.isArray(e.sources)) return "–";
  const arms = ["primary", "secondary"];
  const text = (e.sources as string[]).map((s, i) => `${arms[i] ?? `arm ${i}`} ${s}`).join(" · ");
  const scale = typeof e.time_scale === "number" && e.time_scale > 1 ? ` (slowed ${e.time_scale.toFixed(2)}x)` : "";
  return text + scale;
}
