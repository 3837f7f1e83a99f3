// Live time-series plots (uPlot) over a fixed-size ring buffer; redrawn at most `fps` times a
// second however fast samples arrive.

import uPlot from "uplot";
import "uplot/dist/uPlot.min.css";

const PALETTE = [
  "#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd",
  "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf",
];

export interface PlotOptions {
  title: string;
  series: string[];
  yLabel?: string;
  capacity?: number;
  height?: number;
  colors?: string[];
  dashed?: boolean[];
}

export class LivePlot {
  private plot: uPlot;
  private xs: Float64Array;
  private ys: Float64Array[];
  private n = 0;
  private head = 0;
  private pending = false;
  private ro: ResizeObserver;

  constructor(
    private el: HTMLElement,
    opts: PlotOptions,
  ) {
    const cap = opts.capacity ?? 1000;
    this.xs = new Float64Array(cap);
    this.ys = opts.series.map(() => new Float64Array(cap));
    const width = Math.max(200, el.clientWidth || 400);
    this.plot = new uPlot(
      {
        title: opts.title,
        width,
        height: opts.height ?? 180,
        legend: { live: false },
        cursor: { drag: { x: false, y: false } },
        scales: { x: { time: false } },
        axes: [
          { label: "sim time (s)", size: 36, labelSize: 14 },
          { label: opts.yLabel ?? "", size: 52, labelSize: 16 },
        ],
        series: [
          {},
          ...opts.series.map((name, i) => ({
            label: name,
            stroke: (opts.colors ?? PALETTE)[i % (opts.colors ?? PALETTE).length],
            width: 1.25,
            dash: opts.dashed?.[i] ? [4, 3] : undefined,
            points: { show: false },
          })),
        ],
      },
      [[], ...opts.series.map(() => [])] as uPlot.AlignedData,
      el,
    );
    this.ro = new ResizeObserver(() => {
      const w = Math.max(200, this.el.clientWidth);
      if (Math.abs(w - this.plot.width) > 2) this.plot.setSize({ width: w, height: this.plot.height });
    });
    this.ro.observe(el);
  }

  /** Adds a sample; times that go backwards (a restarted server) clear the buffer. */
  push(x: number, values: readonly number[]): void {
    const cap = this.xs.length;
    if (this.n > 0) {
      const last = this.xs[(this.head - 1 + cap) % cap]!;
      if (x < last) this.clear();
      else if (x === last) return;
    }
    this.xs[this.head] = x;
    this.ys.forEach((y, i) => (y[this.head] = values[i] ?? Number.NaN));
    this.head = (this.head + 1) % cap;
    this.n = Math.min(cap, this.n + 1);
    this.schedule();
  }

  clear(): void {
    this.n = 0;
    this.head = 0;
  }

  private schedule(): void {
    if (this.pending) return;
    this.pending = true;
    window.setTimeout(() => {
      this.pending = false;
      this.redraw();
    }, 100);
  }

  private ordered(a: Float64Array): number[] {
    const cap = a.length;
    const start = (this.head - this.n + cap) % cap;
    const out = new Array<number>(this.n);
    for (let i = 0; i < this.n; i++) out[i] = a[(start + i) % cap]!;
    return out;
  }

  redraw(): void {
    const data = [this.ordered(this.xs), ...this.ys.map((y) => this.ordered(y))] as uPlot.AlignedData;
    this.plot.setData(data);
  }

  destroy(): void {
    this.ro.disconnect();
    this.plot.destroy();
  }
}
