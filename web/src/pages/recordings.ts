// Recordings: runs and demonstrations recorded to MCAP (server/src/api/records.rs): the list, a
// summary of each (topics, primitive segments), download, and export to training data.
// The export request runs to completion on the server (no progress events): the bar shows that
// it is running and for how long, then the result (episodes, files).

import { API, ApiError, authHeaders, describe, get, post } from "../lib/api";
import { clear, fmt, h, type Page, toast } from "../lib/dom";
import { bus } from "../lib/store";
import { cellText } from "./models";

type Entry = Record<string, unknown>;

const FORMATS = ["parquet", "npz", "csv", "lerobot"];

function list(v: unknown, key: string): Entry[] {
  if (Array.isArray(v)) return v as Entry[];
  if (v && typeof v === "object" && Array.isArray((v as Record<string, unknown>)[key])) return (v as Record<string, Entry[]>)[key]!;
  return [];
}

export function bytes(n: unknown): string {
  if (typeof n !== "number") return "–";
  const u = ["B", "KiB", "MiB", "GiB"];
  let v = n, i = 0;
  while (v >= 1024 && i < u.length - 1) { v /= 1024; i++; }
  return `${fmt(v, i ? 1 : 0)} ${u[i]}`;
}

const time = (ms: unknown) => (typeof ms === "number" ? new Date(ms).toLocaleString() : "–");
const span = (a: unknown, b: unknown) => (typeof a === "number" && typeof b === "number" ? `${fmt((b - a) / 1000, 1)} s` : "–");

export class RecordingsPage implements Page {
  private runs!: HTMLElement;
  private recs!: HTMLElement;
  private detail!: HTMLElement;
  private selected: string | null = null;
  private offs: (() => void)[] = [];
  private timers = new Set<number>();

  mount(root: HTMLElement): void {
    this.runs = h("div", { "data-testid": "runs" });
    this.recs = h("div", { "data-testid": "recordings" });
    this.detail = h("div", { class: "detail", "data-testid": "recording-detail" }, h("p", { class: "muted" }, "Select a recording."));
    root.appendChild(
      h("div", { class: "rec-page" },
        h("section", { class: "panel" },
          h("div", { class: "panel-head" }, h("h2", {}, "Recordings"), h("div", { class: "tools" }, h("button", { class: "btn small", onclick: () => this.load() }, "Refresh"))),
          this.recs,
          h("h3", {}, "Runs"),
          this.runs),
        h("section", { class: "panel" }, h("h2", {}, "Summary"), this.detail)));
    this.offs.push(bus.on("event", (e) => {
      if (e.kind === "run_finished" || e.kind === "recording_finished") this.load();
    }));
    this.load();
  }

  unmount(): void {
    this.offs.forEach((f) => f());
    this.timers.forEach((t) => window.clearInterval(t));
  }

  private load(): void {
    void this.loadRecordings();
    void this.loadRuns();
  }

  private failed(el: HTMLElement, what: string, e: unknown): void {
    clear(el);
    el.appendChild(h("div", { class: e instanceof ApiError && e.missing ? "notice" : "bad" },
      e instanceof ApiError && e.missing ? `${what} not available on this server yet (404).` : `Loading failed: ${describe(e)}`));
  }

  private async loadRecordings(): Promise<void> {
    try {
      const recs = list(await get<unknown>("/recordings"), "recordings");
      clear(this.recs);
      if (!recs.length) {
        this.recs.appendChild(h("p", { class: "muted" }, "No recordings yet: every Go run and every demonstration is recorded."));
        return;
      }
      this.recs.appendChild(
        h("table", { class: "list clickable", "data-testid": "recordings-table" },
          h("thead", {}, h("tr", {}, ...["id", "kind", "name", "status", "started", "length", "size", "frames", "segments", "run", ""].map((c) => h("th", {}, c)))),
          h("tbody", {}, ...recs.map((r) => {
            const id = String(r.id);
            const done = r.status === "complete" || r.status === "recovered";
            return h("tr", { class: `${id === this.selected ? "selected" : ""}${r.status === "failed" ? " invalid" : ""}`, "data-recording": id, onclick: () => void this.select(id) },
              h("td", {}, id), h("td", {}, cellText(r.kind)), h("td", {}, cellText(r.name)), h("td", {}, cellText(r.status)),
              h("td", {}, time(r.started_ms)), h("td", {}, span(r.started_ms, r.finished_ms)), h("td", {}, bytes(r.bytes)),
              h("td", {}, cellText(r.frames)), h("td", {}, cellText(r.segments)), h("td", {}, cellText(r.run_id)),
              h("td", {}, done ? h("a", { href: this.fileUrl(id), onclick: (e: Event) => { e.preventDefault(); e.stopPropagation(); void this.download(id, cellText(r.file), e.target as HTMLElement); } }, "download") : ""));
          })),
        ),
      );
    } catch (e) {
      this.failed(this.recs, "Recordings are", e);
    }
  }

  private async loadRuns(): Promise<void> {
    try {
      const runs = list(await get<unknown>("/runs"), "runs");
      clear(this.runs);
      if (!runs.length) {
        this.runs.appendChild(h("p", { class: "muted" }, "No runs yet."));
        return;
      }
      this.runs.appendChild(h("table", { class: "list", "data-testid": "runs-table" },
        h("thead", {}, h("tr", {}, ...["run", "started", "length", "outcome", "stitches", "recording", "error"].map((k) => h("th", {}, k)))),
        h("tbody", {}, ...runs.map((r) => h("tr", { class: r.outcome === "failed" || r.outcome === "interrupted" ? "invalid" : "" },
          h("td", {}, cellText(r.id)), h("td", {}, time(r.started_ms)), h("td", {}, span(r.started_ms, r.finished_ms)),
          h("td", {}, cellText(r.outcome ?? "running")), h("td", {}, `${cellText(r.completed_stitches ?? 0)} / ${cellText(r.total_stitches)}`),
          h("td", {}, r.recording_id !== null && r.recording_id !== undefined
            ? h("a", { href: "#/recordings", onclick: (e: Event) => { e.preventDefault(); void this.select(String(r.recording_id)); } }, String(r.recording_id))
            : "–"),
          h("td", { class: r.error ? "bad" : "" }, cellText(r.error)))))));
    } catch (e) {
      this.failed(this.runs, "Runs are", e);
    }
  }

  private fileUrl(id: string): string {
    return `${API}/recordings/${encodeURIComponent(id)}/file`;
  }

  /**
   * Downloads with the bearer header (a link with ?token= would put the token into the server's
   * request log), showing the bytes received on the link while it runs.
   */
  private async download(id: string, name: string, el: HTMLElement): Promise<void> {
    const label = el.textContent;
    try {
      const res = await fetch(this.fileUrl(id), { headers: authHeaders() });
      if (!res.ok || !res.body) {
        const body = (await res.json().catch(() => null)) as { error?: { message?: string } } | null;
        throw new Error(body?.error?.message ?? `HTTP ${res.status}`);
      }
      const total = Number(res.headers.get("content-length") ?? 0);
      const reader = res.body.getReader();
      const chunks: Uint8Array[] = [];
      let got = 0;
      for (;;) {
        const { done, value } = await reader.read();
        if (done) break;
        chunks.push(value);
        got += value.length;
        el.textContent = total ? `${Math.round((100 * got) / total)} %` : bytes(got);
      }
      const url = URL.createObjectURL(new Blob(chunks as BlobPart[], { type: "application/octet-stream" }));
      const a = h("a", { href: url, download: name || `recording-${id}.mcap` });
      document.body.appendChild(a);
      a.click();
      a.remove();
      window.setTimeout(() => URL.revokeObjectURL(url), 10_000);
    } catch (e) {
      toast(`Download of recording ${id} failed: ${describe(e)}`, "error", 8000);
    } finally {
      el.textContent = label;
    }
  }

  private async select(id: string): Promise<void> {
    this.selected = id;
    this.recs.querySelectorAll("tr[data-recording]").forEach((tr) => tr.classList.toggle("selected", (tr as HTMLElement).dataset.recording === id));
    clear(this.detail);
    this.detail.appendChild(h("p", { class: "muted" }, "loading…"));
    let r: Entry;
    try {
      r = await get<Entry>(`/recordings/${encodeURIComponent(id)}`);
    } catch (e) {
      this.failed(this.detail, "Recording summaries are", e);
      return;
    }
    if (this.selected !== id) return;
    clear(this.detail);
    const dl = h("dl", { class: "info" });
    const rows: [string, string][] = [
      ["recording", `${cellText(r.id)} · ${cellText(r.kind)} · ${cellText(r.name)}`],
      ["file", cellText(r.file)],
      ["status", cellText(r.status)],
      ["started", time(r.started_ms)],
      ["finished", time(r.finished_ms)],
      ["duration", r.duration_s === undefined ? "–" : `${fmt(r.duration_s as number, 2)} s (recorded time)`],
      ["size", bytes(r.bytes)],
      ["frames per arm", cellText(r.frames)],
      ["primitive segments", cellText(r.segments)],
      ["run", cellText(r.run_id)],
    ];
    for (const [k, v] of rows) dl.append(h("dt", {}, k), h("dd", {}, v));
    if (r.inspect_error) dl.append(h("dt", { class: "bad" }, "inspect"), h("dd", { class: "bad" }, cellText(r.inspect_error)));
    this.detail.appendChild(dl);
    const topics = list(r.topics ?? [], "topics");
    if (topics.length) {
      this.detail.appendChild(h("h3", {}, `${topics.length} topics`));
      this.detail.appendChild(h("table", { class: "list", "data-testid": "recording-topics" },
        h("thead", {}, h("tr", {}, ...["topic", "type", "messages", "rate"].map((c) => h("th", {}, c)))),
        h("tbody", {}, ...topics.map((t) => h("tr", {},
          h("td", {}, h("code", {}, cellText(t.topic))), h("td", {}, cellText(t.type)),
          h("td", {}, cellText(t.count)), h("td", {}, typeof t.rate_hz === "number" ? `${fmt(t.rate_hz, 1)} Hz` : "–"))))));
    }
    const segs = list(r.segments_detail ?? [], "segments");
    if (segs.length) {
      this.detail.appendChild(h("h3", {}, `${segs.length} primitive segments`));
      this.detail.appendChild(h("table", { class: "list" },
        h("thead", {}, h("tr", {}, ...["primitive", "arm", "stitch", "from", "to"].map((c) => h("th", {}, c)))),
        h("tbody", {}, ...segs.map((s) => h("tr", {},
          h("td", {}, cellText(s.primitive)), h("td", {}, cellText(s.arm)), h("td", {}, typeof s.stitch === "number" && s.stitch >= 0 ? String(s.stitch + 1) : "–"),
          h("td", {}, `${fmt(s.start_s as number, 2)} s`), h("td", {}, `${fmt(s.end_s as number, 2)} s`))))));
    }
    const done = r.status === "complete" || r.status === "recovered";
    if (!done) {
      this.detail.appendChild(h("p", { class: "muted" }, "Download and export once the recording is finished."));
      return;
    }
    const fmtSel = h("select", { "data-testid": "export-format", title: "training-data format" }, ...FORMATS.map((f) => h("option", { value: f }, f)));
    const rate = h("input", { type: "number", min: 1, step: 1, placeholder: "as recorded", class: "small-num", title: "resample every episode at this rate (Hz); empty: as recorded" });
    const bar = h("div", { class: "export-progress hidden", "data-testid": "export-progress" }, h("span", { class: "fill" }), h("em", {}));
    const result = h("div", { class: "export-result" });
    const exportBtn = h("button", { class: "btn", "data-testid": "export-recording" }, "Export training data");
    exportBtn.addEventListener("click", () => void this.export(id, fmtSel.value, rate.value ? Number(rate.value) : null, bar, result, exportBtn));
    this.detail.appendChild(
      h("div", { class: "actions" },
        h("a", { class: "btn", href: this.fileUrl(id), "data-testid": "download-recording", onclick: (e: Event) => { e.preventDefault(); void this.download(id, cellText(r.file), e.target as HTMLElement); } }, "Download MCAP"),
        fmtSel,
        h("label", { class: "chk" }, "rate ", rate, " Hz"),
        exportBtn),
    );
    this.detail.append(bar, result);
  }

  private async export(id: string, format: string, rateHz: number | null, bar: HTMLElement, result: HTMLElement, btn: HTMLButtonElement): Promise<void> {
    const t0 = performance.now();
    const fill = bar.firstChild as HTMLElement;
    const label = bar.lastChild as HTMLElement;
    bar.classList.remove("hidden");
    bar.classList.add("indeterminate");
    btn.disabled = true;
    clear(result);
    const tick = window.setInterval(() => (label.textContent = `exporting ${format}… ${fmt((performance.now() - t0) / 1000, 1)} s`), 100);
    this.timers.add(tick);
    try {
      const body: Entry = { format };
      if (rateHz && rateHz > 0) body.rate_hz = rateHz;
      const r = await post<Entry>(`/recordings/${encodeURIComponent(id)}/export`, body);
      bar.classList.remove("indeterminate");
      fill.style.width = "100%";
      const episodes = list(r.episodes ?? [], "episodes");
      label.textContent = `done in ${fmt((performance.now() - t0) / 1000, 1)} s: ${episodes.length} episode(s), ${cellText(r.frames)} frames`;
      const outputs = Array.isArray(r.outputs) ? (r.outputs as unknown[]) : [];
      result.append(
        h("p", {}, "Written on the server to ", h("code", {}, cellText(r.out_dir)), Number(r.dropped_aborted) ? ` (${cellText(r.dropped_aborted)} aborted segment(s) left out)` : ""),
        outputs.length ? h("ul", { class: "mono" }, ...outputs.map((o) => h("li", {}, cellText(o)))) : "",
        episodes.length
          ? h("table", { class: "list" },
              h("thead", {}, h("tr", {}, ...["#", "primitive", "arm", "stitch", "frames"].map((c) => h("th", {}, c)))),
              h("tbody", {}, ...episodes.map((e) => h("tr", {}, h("td", {}, cellText(e.episode_index)), h("td", {}, cellText(e.primitive)), h("td", {}, cellText(e.arm)), h("td", {}, cellText(e.stitch_index)), h("td", {}, cellText(e.frames))))))
          : h("p", { class: "muted" }, "No primitive segments to export."),
      );
      toast(`Exported recording ${id} as ${format}`, "ok");
    } catch (e) {
      bar.classList.remove("indeterminate");
      fill.style.width = "0";
      label.textContent = `export failed: ${describe(e)}`;
      toast(`Export: ${describe(e)}`, "error", 8000);
    } finally {
      window.clearInterval(tick);
      this.timers.delete(tick);
      btn.disabled = false;
    }
  }
}
