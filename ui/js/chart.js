// Hand-written SVG charts (no library): a line/step chart with bands, reference
// lines and markers, a reliability diagram, a bar chart. Every series differs by
// dash pattern and marker shape as well as colour, every chart has a <title> and a
// <desc>, and a legend in words — readable without colour.

import { h, s, num } from "./dom.js";

let uid = 0;

function ticks(lo, hi, n = 5) {
  if (!(hi > lo)) return [lo];
  const raw = (hi - lo) / n;
  const mag = Math.pow(10, Math.floor(Math.log10(raw)));
  const step = [1, 2, 2.5, 5, 10].map((m) => m * mag).find((st) => st >= raw) || raw;
  const out = [];
  for (let v = Math.ceil(lo / step) * step; v <= hi + 1e-9; v += step) out.push(+v.toFixed(10));
  return out;
}

function marker(shape, x, y, cls, title) {
  const t = title ? s("title", {}, title) : null;
  switch (shape) {
    case "square":
      return s("rect", { x: x - 4, y: y - 4, width: 8, height: 8, class: cls }, t);
    case "triangle":
      return s("path", { d: `M${x},${y - 5}L${x + 5},${y + 4}L${x - 5},${y + 4}Z`, class: cls }, t);
    case "star": {
      let d = "";
      for (let i = 0; i < 10; i++) {
        const r = i % 2 ? 3.5 : 8;
        const a = -Math.PI / 2 + (i * Math.PI) / 5;
        d += (i ? "L" : "M") + (x + r * Math.cos(a)).toFixed(1) + "," + (y + r * Math.sin(a)).toFixed(1);
      }
      return s("path", { d: d + "Z", class: cls }, t);
    }
    case "diamond":
      return s("path", { d: `M${x},${y - 6}L${x + 6},${y}L${x},${y + 6}L${x - 6},${y}Z`, class: cls }, t);
    case "none":
      return null;
    default:
      return s("circle", { cx: x, cy: y, r: 3.5, class: cls }, t);
  }
}

function pathOf(points, sx, sy, step) {
  let d = "";
  points.forEach(([x, y], i) => {
    const X = sx(x).toFixed(1);
    const Y = sy(y).toFixed(1);
    if (i === 0) d += `M${X},${Y}`;
    else if (step) d += `H${X}V${Y}`;
    else d += `L${X},${Y}`;
  });
  return d;
}

/**
 * A line chart. opts: {title, desc, width, height, x: {label, domain}, y: {label,
 * domain}, series: [{label, points: [[x,y]], cls, dash, marker, step, end}],
 * bands: [{label, points: [[x,lo,hi]], cls, step, end}], hlines: [{y, label, cls}],
 * vlines: [{x, label, cls}], marks: [{x, y, label, shape, cls}]}.
 * Returns a <figure> with the SVG and a legend.
 */
export function lineChart(opts) {
  const W = opts.width || 720;
  const H = opts.height || 260;
  const m = { l: 52, r: 20, t: 14, b: 40 };
  const all = [];
  for (const se of opts.series || []) for (const p of se.points) all.push(p);
  const [x0, x1] = opts.x.domain || [Math.min(0, ...all.map((p) => p[0])), Math.max(1, ...all.map((p) => p[0]))];
  const [y0, y1] = opts.y.domain || [Math.min(...all.map((p) => p[1])), Math.max(...all.map((p) => p[1]))];
  const sx = (x) => m.l + ((x - x0) / (x1 - x0 || 1)) * (W - m.l - m.r);
  const sy = (y) => H - m.b - ((y - y0) / (y1 - y0 || 1)) * (H - m.t - m.b);
  const id = "chart" + ++uid;
  const svg = s("svg", {
    viewBox: `0 0 ${W} ${H}`, role: "img", class: "chart", "aria-labelledby": id + "-t " + id + "-d",
    preserveAspectRatio: "xMidYMid meet",
  },
  s("title", { id: id + "-t" }, opts.title || "chart"),
  s("desc", { id: id + "-d" }, opts.desc || ""));
  svg.append(s("defs", {}, s("clipPath", { id: id + "-clip" }, s("rect", { x: m.l - 8, y: m.t - 8, width: W - m.l - m.r + 16, height: H - m.t - m.b + 16 }))));
  // axes and grid
  const axes = s("g", { class: "axes" });
  for (const v of ticks(y0, y1, 4)) {
    axes.append(s("line", { x1: m.l, x2: W - m.r, y1: sy(v), y2: sy(v), class: "grid" }));
    axes.append(s("text", { x: m.l - 6, y: sy(v) + 4, "text-anchor": "end" }, num(v, Math.abs(y1 - y0) < 2 ? 2 : 1)));
  }
  for (const v of ticks(x0, x1, 8)) {
    axes.append(s("line", { x1: sx(v), x2: sx(v), y1: H - m.b, y2: H - m.b + 4, class: "tick" }));
    axes.append(s("text", { x: sx(v), y: H - m.b + 16, "text-anchor": "middle" }, num(v, x1 - x0 < 5 ? 1 : 0)));
  }
  axes.append(s("line", { x1: m.l, x2: W - m.r, y1: H - m.b, y2: H - m.b, class: "axis" }));
  axes.append(s("line", { x1: m.l, x2: m.l, y1: m.t, y2: H - m.b, class: "axis" }));
  axes.append(s("text", { x: (m.l + W - m.r) / 2, y: H - 6, "text-anchor": "middle", class: "label" }, opts.x.label || ""));
  axes.append(s("text", { x: 12, y: (m.t + H - m.b) / 2, "text-anchor": "middle", class: "label", transform: `rotate(-90 12 ${(m.t + H - m.b) / 2})` }, opts.y.label || ""));
  svg.append(axes);
  const plot = s("g", { "clip-path": `url(#${id}-clip)` });
  for (const b of opts.bands || []) {
    if (!b.points.length) continue;
    const pts = b.points.slice();
    if (b.end !== undefined) pts.push([b.end, pts[pts.length - 1][1], pts[pts.length - 1][2]]);
    const ex = [];
    pts.forEach((p, i) => {
      if (b.step && i > 0) ex.push([p[0], pts[i - 1][1], pts[i - 1][2]]);
      ex.push(p);
    });
    const ring = ex.map((p) => [p[0], p[2]]).concat(ex.slice().reverse().map((p) => [p[0], p[1]]));
    const d = pathOf(ring, sx, sy, false);
    plot.append(s("path", { d: d + "Z", class: "band " + (b.cls || "s1") }, s("title", {}, b.label)));
  }
  for (const l of opts.hlines || []) {
    plot.append(s("line", { x1: m.l, x2: W - m.r, y1: sy(l.y), y2: sy(l.y), class: "ref " + (l.cls || "") }, s("title", {}, l.label)));
    plot.append(s("text", { x: W - m.r - 4, y: sy(l.y) - 4, "text-anchor": "end", class: "reflabel" }, l.label));
  }
  let lastLabel = -Infinity;
  for (const l of opts.vlines || []) {
    plot.append(s("line", { x1: sx(l.x), x2: sx(l.x), y1: m.t, y2: H - m.b, class: "vref " + (l.cls || "") }, s("title", {}, l.label)));
    // Short labels only where they do not overlap the previous one (every line keeps its <title>).
    if (l.short && sx(l.x) - lastLabel > 7 * l.short.length + 6) {
      plot.append(s("text", { x: sx(l.x) + 3, y: m.t + 8, class: "reflabel" }, l.short));
      lastLabel = sx(l.x);
    }
  }
  for (const se of opts.series || []) {
    if (!se.points.length) continue;
    const pts = se.points.slice();
    if (se.end !== undefined) pts.push([se.end, pts[pts.length - 1][1]]);
    plot.append(s("path", { d: pathOf(pts, sx, sy, se.step), class: "line " + (se.cls || "s1"), "stroke-dasharray": se.dash || null }, s("title", {}, se.label)));
    if (se.marker && se.marker !== "none" && se.points.length <= 60) {
      for (const [x, y] of se.points) plot.append(marker(se.marker, sx(x), sy(y), "mk " + (se.cls || "s1"), `${se.label}: ${num(y)} at ${num(x)}`));
    }
  }
  for (const mk of opts.marks || []) plot.append(marker(mk.shape || "star", sx(mk.x), sy(mk.y), "mk " + (mk.cls || "s4"), mk.label));
  svg.append(plot);
  return h("figure", { class: "chart-figure" }, svg, legend(opts));
}

function legendSample(kind, item) {
  const svg = s("svg", { viewBox: "0 0 36 14", width: 36, height: 14, "aria-hidden": "true" });
  if (kind === "band") svg.append(s("rect", { x: 1, y: 2, width: 34, height: 10, class: "band " + (item.cls || "s1") }));
  else if (kind === "mark") svg.append(marker(item.shape || "star", 18, 7, "mk " + (item.cls || "s4")));
  else {
    svg.append(s("line", { x1: 1, x2: 35, y1: 7, y2: 7, class: (kind === "ref" ? "ref " : "line ") + (item.cls || "s1"), "stroke-dasharray": item.dash || null }));
    if (item.marker) svg.append(marker(item.marker, 18, 7, "mk " + (item.cls || "s1")));
  }
  return svg;
}

function legend(opts) {
  const items = [];
  for (const se of opts.series || []) items.push(["line", se]);
  for (const b of opts.bands || []) items.push(["band", b]);
  for (const l of opts.hlines || []) items.push(["ref", l]);
  if ((opts.vlines || []).length) items.push(["ref", { label: opts.vlineLegend || "event", cls: "vref " + (opts.vlines[0].cls || "") }]);
  const seen = new Set();
  for (const mk of opts.marks || []) if (!seen.has(mk.legend || mk.label)) { seen.add(mk.legend || mk.label); items.push(["mark", { ...mk, label: mk.legend || mk.label }]); }
  return h("figcaption", {}, h("ul", { class: "legend" }, items.map(([k, it]) => h("li", {}, legendSample(k, it), " ", it.label))));
}

const rate = (o) => (o && typeof o === "object" ? o.rate : o);

/** A reliability diagram from bins [{lo, hi, n, mean_predicted, observed}] (or [p, o, n] triples). */
export function reliabilityDiagram(bins, { title = "Reliability diagram", label = "observed (per bin)", more = [] } = {}) {
  const norm = (bs) => bs
    .map((b) => (Array.isArray(b) ? { p: b[0], o: b[1], n: b[2] } : { p: b.mean_forecast ?? b.mean_p ?? b.mean_predicted ?? b.predicted ?? b.p, o: rate(b.mean_observed ?? b.observed ?? b.frequency ?? b.o), n: b.n ?? b.count }))
    .filter((b) => b.p !== undefined && b.p !== null && b.o !== undefined && b.o !== null && (b.n === undefined || b.n > 0));
  const styles = [["s1", "square", null], ["s2", "circle", "6 3"], ["s4", "triangle", "2 3"]];
  const sets = [{ label, bins }, ...more];
  const n = (bs) => norm(bs).reduce((a, b) => a + (b.n || 0), 0);
  return lineChart({
    title, desc: "Observed frequency against predicted probability per bin; the diagonal is perfect calibration. " +
      sets.map((x) => `${x.label}: ${norm(x.bins).length} non-empty bins, ${n(x.bins)} forecasts.`).join(" "),
    width: 360, height: 300, x: { label: "predicted probability", domain: [0, 1] }, y: { label: "observed frequency", domain: [0, 1] },
    series: [
      { label: "perfect calibration", points: [[0, 0], [1, 1]], cls: "s3", dash: "4 4" },
      ...sets.map((x, i) => ({ label: x.label, points: norm(x.bins).map((b) => [b.p, b.o]), cls: styles[i % 3][0], marker: styles[i % 3][1], dash: styles[i % 3][2] })),
    ],
  });
}

/** A horizontal bar chart of values in [0, 1] with optional intervals: [{label, value, lo, hi}]. */
export function barChart(rows, { title = "bars", max = 1, fmt = (v) => (100 * v).toFixed(0) + "%" } = {}) {
  const W = 560, rowH = 26, L = 170;
  const H = rows.length * rowH + 24;
  const sx = (v) => L + (v / max) * (W - L - 60);
  const svg = s("svg", { viewBox: `0 0 ${W} ${H}`, class: "chart bars", role: "img", "aria-label": title }, s("title", {}, title));
  rows.forEach((r, i) => {
    const y = 8 + i * rowH;
    svg.append(s("text", { x: L - 6, y: y + 14, "text-anchor": "end" }, r.label));
    svg.append(s("rect", { x: L, y, width: Math.max(0, sx(r.value) - L), height: rowH - 8, class: "bar s1" }, s("title", {}, `${r.label}: ${fmt(r.value)}`)));
    if (r.lo !== undefined && r.hi !== undefined) svg.append(s("line", { x1: sx(r.lo), x2: sx(r.hi), y1: y + 9, y2: y + 9, class: "whisker" }));
    svg.append(s("text", { x: sx(Math.max(r.value, r.hi ?? 0)) + 6, y: y + 14 }, fmt(r.value)));
  });
  return svg;
}
