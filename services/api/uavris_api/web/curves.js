// Learning curves from GET /runs/{id}/metrics: one small uPlot chart per quantity, one
// point per finished episode. Charts are rebuilt only from new rows (setData), never
// per telemetry event.

/* global uPlot */

export const CURVES = [
  { key: "reward", alt: "episode_reward", label: "return (reward per episode)" },
  { key: "energy_j", label: "energy per episode (J)" },
  { key: "satisfied_fraction", label: "satisfied fraction" },
  { key: "loss", label: "loss" },
  { key: "lr", label: "learning rate" },
  { key: "epsilon", label: "ε (exploration)" },
];

export class Curves {
  constructor(container) {
    this.container = container;
    this.charts = new Map();
    this.rows = 0;
  }

  _chart(curve) {
    let entry = this.charts.get(curve.key);
    if (entry) return entry;
    const box = document.createElement("div");
    box.className = "curve";
    box.id = `curve-${curve.key}`;
    box.dataset.testid = `curve-${curve.key}`;
    box.dataset.points = "0";
    this.container.appendChild(box);
    const width = Math.max(220, Math.floor(this.container.clientWidth / 2) - 12);
    const plot = new uPlot({
      title: curve.label, width, height: 150, legend: { show: false },
      scales: { x: { time: false } },
      // 4 significant digits: uPlot's default shows a slowly decaying rate as "0.1, 0.1"
      axes: [{ label: "episode", size: 30, labelSize: 14 },
        { size: 56, values: (_u, splits) => splits.map((v) => String(+v.toPrecision(4))) }],
      series: [{}, { stroke: "#2f63e6", width: 1.5, points: { size: 4 } }],
    }, [[], []], box);
    entry = { box, plot };
    this.charts.set(curve.key, entry);
    return entry;
  }

  /** rows: [{episode, metrics}] of the whole run, oldest first. */
  update(rows) {
    this.rows = rows.length;
    for (const curve of CURVES) {
      const xs = [], ys = [];
      for (const row of rows) {
        const v = row.metrics[curve.key] ?? (curve.alt ? row.metrics[curve.alt] : undefined);
        if (typeof v === "number" && Number.isFinite(v)) {
          xs.push(row.episode);
          ys.push(v);
        }
      }
      if (!xs.length && !this.charts.has(curve.key)) continue; // e.g. no loss for "random"
      const { box, plot } = this._chart(curve);
      plot.setData([xs, ys]);
      box.dataset.points = String(xs.length);
    }
  }

  destroy() {
    for (const { plot } of this.charts.values()) plot.destroy();
    this.charts.clear();
  }
}

const PALETTE = ["#2f63e6", "#e6552f", "#2fa84f", "#9b3fd1", "#d19b1f", "#1fb3c9", "#c91f6d",
  "#6d6d6d"];

/** The same quantities for several runs, one line per run (x: the union of their
 * episodes; a run without an episode leaves a gap). */
export class CompareCurves {
  constructor(container) {
    this.container = container;
    this.plots = [];
  }

  /** runs: [{id, rows: [{episode, metrics}]}], each oldest first. */
  draw(runs) {
    this.destroy();
    const width = Math.max(260, Math.floor(this.container.clientWidth / 2) - 12);
    for (const curve of CURVES) {
      const per = runs.map((r) => {
        const m = new Map();
        for (const row of r.rows) {
          const v = row.metrics[curve.key] ?? (curve.alt ? row.metrics[curve.alt] : undefined);
          if (typeof v === "number" && Number.isFinite(v)) m.set(row.episode, v);
        }
        return m;
      });
      if (per.every((m) => m.size === 0)) continue;
      const xs = [...new Set(per.flatMap((m) => [...m.keys()]))].sort((a, b) => a - b);
      const data = [xs, ...per.map((m) => xs.map((x) => (m.has(x) ? m.get(x) : null)))];
      const box = document.createElement("div");
      box.className = "curve";
      box.id = `compare-${curve.key}`;
      box.dataset.series = String(runs.length);
      box.dataset.points = per.map((m) => m.size).join(",");
      this.container.appendChild(box);
      this.plots.push(new uPlot({
        title: curve.label, width, height: 170, legend: { show: false },
        scales: { x: { time: false } },
        axes: [{ label: "episode", size: 30, labelSize: 14 },
          { size: 56, values: (_u, splits) => splits.map((v) => String(+v.toPrecision(4))) }],
        series: [{}, ...runs.map((r, i) => ({ label: r.id, stroke: PALETTE[i % PALETTE.length],
          width: 1.5, points: { size: 3 }, spanGaps: false }))],
      }, data, box));
    }
  }

  destroy() {
    for (const plot of this.plots) plot.destroy();
    this.plots = [];
    this.container.replaceChildren();
  }
}

export const compareColor = (i) => PALETTE[i % PALETTE.length];
