// Models: the learned trajectory models the server loaded (per primitive and arm), the files it
// could not load and why, and a reload.

import { ApiError, describe, get, post } from "../lib/api";
import { clear, h, type Page, toast } from "../lib/dom";

interface ModelEntry {
  [k: string]: unknown;
}

function asList(v: unknown, key: string): ModelEntry[] {
  if (Array.isArray(v)) return v as ModelEntry[];
  if (v && typeof v === "object" && Array.isArray((v as Record<string, unknown>)[key])) return (v as Record<string, ModelEntry[]>)[key]!;
  return [];
}

export function cellText(v: unknown): string {
  if (v === null || v === undefined) return "–";
  if (typeof v === "number") return Number.isInteger(v) ? String(v) : v.toPrecision(4);
  if (typeof v === "object") return JSON.stringify(v);
  return String(v);
}

export class ModelsPage implements Page {
  private body!: HTMLElement;
  private reloadBtn!: HTMLButtonElement;

  mount(root: HTMLElement): void {
    this.body = h("div", { "data-testid": "models" });
    this.reloadBtn = h("button", { class: "btn", "data-testid": "models-reload", onclick: () => void this.reload() }, "Reload models");
    root.appendChild(
      h("div", { class: "list-page" },
        h("section", { class: "panel" },
          h("div", { class: "panel-head" }, h("h2", {}, "Models"), h("div", { class: "tools" }, h("button", { class: "btn small", onclick: () => void this.load() }, "Refresh"), this.reloadBtn)),
          h("p", { class: "muted" }, "One trajectory model per primitive and arm (TorchScript, ProMP, DMP). A primitive without a model runs the planner's geometric motion."),
          this.body)));
    void this.load();
  }

  unmount(): void {}

  private async load(): Promise<void> {
    clear(this.body);
    this.body.appendChild(h("div", { class: "muted" }, "loading…"));
    try {
      this.render(await get<unknown>("/models"));
    } catch (e) {
      clear(this.body);
      this.body.appendChild(h("div", { class: e instanceof ApiError && e.missing ? "notice" : "bad" },
        e instanceof ApiError && e.missing ? "The model registry is not available on this server yet (GET /api/v1/models: 404)." : `Loading failed: ${describe(e)}`));
    }
  }

  private render(data: unknown): void {
    clear(this.body);
    const models = asList(data, "models");
    const errors = asList(data, "errors");
    const obj = data && typeof data === "object" && !Array.isArray(data) ? (data as Record<string, unknown>) : {};
    const root = obj.root ?? obj.dir;
    if (root) this.body.appendChild(h("p", {}, "Model folder: ", h("code", {}, String(root)), h("span", { class: "muted" }, " (one folder per primitive and arm: models/<primitive>/<arm>/)")));
    if (!models.length) {
      this.body.appendChild(h("p", { class: "muted" }, "No models: every primitive runs the planner's geometric motion."));
    } else {
      const ok = models.filter((m) => m.available !== false && !m.error).length;
      this.body.appendChild(h("p", {}, `${ok} of ${models.length} model(s) loaded`, models.length - ok ? h("span", { class: "bad" }, `, ${models.length - ok} with errors`) : ""));
      this.body.appendChild(
        h("table", { class: "list", "data-testid": "models-table" },
          h("thead", {}, h("tr", {}, ...["primitive", "arm", "backend", "state", "dof", "duration", "condition", "folder"].map((c) => h("th", {}, c)))),
          h("tbody", {}, ...models.map((m) => {
            const man = (m.manifest ?? {}) as Record<string, unknown>;
            // Each field with the range it was trained on: a primitive outside it runs on the plan.
            const range = (man.training_range ?? null) as { condition_min?: number[]; condition_max?: number[] } | null;
            const span = (i: number) => {
              const lo = range?.condition_min?.[i];
              const hi = range?.condition_max?.[i];
              return typeof lo === "number" && typeof hi === "number" ? ` ${+lo.toPrecision(4)}…${+hi.toPrecision(4)}` : "";
            };
            const cond = Array.isArray(man.condition) ? (man.condition as { name?: string; unit?: string }[]).map((c, i) => `${c.name ?? "?"}${c.unit ? ` [${c.unit}]` : ""}${span(i)}`).join(", ") : "–";
            const bad = m.available === false || !!m.error;
            return h("tr", { class: bad ? "invalid" : "" },
              h("td", {}, cellText(m.primitive)), h("td", {}, cellText(m.arm)), h("td", {}, cellText(m.backend)),
              h("td", { class: bad ? "bad" : "good" }, bad ? cellText(m.error ?? "not available") : "loaded"),
              h("td", {}, cellText(man.dof)), h("td", {}, typeof man.duration_s === "number" ? `${man.duration_s} s` : "–"),
              h("td", { class: "small" }, cond), h("td", {}, h("code", {}, cellText(m.dir ?? m.path))));
          })),
        ),
      );
    }
    if (errors.length) {
      this.body.appendChild(h("h3", { class: "bad" }, `${errors.length} file(s) not loaded`));
      this.body.appendChild(h("ul", { class: "diag-list" }, ...errors.map((e) => h("li", {}, h("code", {}, cellText(e.path ?? e.file ?? e.model ?? "")), " ", cellText(e.message ?? e.error ?? e)))));
    }
    const rel = obj.reload as Record<string, unknown> | undefined;
    if (rel) {
      // Each list holds [primitive, arm, ...] entries (or is a count).
      const part = (v: unknown, what: string) => {
        if (!Array.isArray(v)) return `${cellText(v)} ${what}`;
        const names = v.map((e) => (Array.isArray(e) ? `${e[0]}/${e[1]}` : cellText(e)));
        return `${v.length} ${what}${names.length ? ` (${names.join(", ")})` : ""}`;
      };
      this.body.appendChild(h("p", { class: "muted", "data-testid": "models-reload-result" }, `Last reload: ${part(rel.loaded, "loaded")}, ${part(rel.failed, "failed")}, ${part(rel.removed, "removed")}`));
    }
  }

  private async reload(): Promise<void> {
    this.reloadBtn.disabled = true;
    try {
      const r = await post<unknown>("/models/reload");
      toast("Models reloaded", "ok");
      if (r && (Array.isArray(r) || (typeof r === "object" && "models" in (r as object)))) this.render(r);
      else await this.load();
    } catch (e) {
      toast(e instanceof ApiError && e.missing ? "Reloading is not available on this server yet (POST /api/v1/models/reload: 404)" : `Reload failed: ${describe(e)}`, "error", 8000);
    } finally {
      this.reloadBtn.disabled = false;
    }
  }
}
