// Applications overview: each application, its agent, the served world model (its
// training curve and, when the model carries one, its reliability diagram), the
// latest competency model and V&V run.

import { get, getOrNull, describe } from "../api.js";
import { h, fill, num, short, dl, section, table } from "../dom.js";
import { lineChart, reliabilityDiagram } from "../chart.js";

function lossChart(training) {
  const series = [];
  const add = (key, label, cls, dash, marker) => {
    const v = training && training[key];
    if (Array.isArray(v) && v.length) series.push({ label, cls, dash, marker, points: v.map((y, i) => [i + 1, y]) });
  };
  add("vae_loss", "VAE loss", "s1", null, "circle");
  add("ensemble_loss", "ensemble loss", "s2", "6 3", "square");
  add("baseline_loss", "baseline loss", "s3", "2 3", "triangle");
  if (!series.length) return h("p", { class: "muted" }, "No training curve recorded.");
  return lineChart({ title: "World-model training loss per epoch", desc: "Training loss of each model family per epoch.",
    width: 480, height: 200, x: { label: "epoch" }, y: { label: "loss" }, series });
}

function reliabilityOf(meta) {
  const r = meta && (meta.reliability || (meta.evaluation && meta.evaluation.reliability) || (meta.fidelity && meta.fidelity.reliability));
  const bins = r && (Array.isArray(r) ? r : r.bins);
  return Array.isArray(bins) && bins.length ? bins : null;
}

// The reliability diagrams `alpaca pwm calibrate` stores with the model: per
// calibration map (model kind × simulator variant), 10 bins of P(success) measured
// on held-out real episodes, raw and after the isotonic map.
function calibrationDiagrams(meta) {
  const maps = (meta && Array.isArray(meta.calibration) ? meta.calibration : []).filter((c) => Array.isArray(c.reliability_raw) && c.reliability_raw.length);
  return maps.map((c) => h("figure", { class: "reliability" },
    reliabilityDiagram(c.reliability_raw, {
      title: `Reliability of P(success), ${c.kind} on the ${c.stochastic ? "stochastic" : "deterministic"} simulator`,
      label: "raw forecast", more: Array.isArray(c.reliability_calibrated) ? [{ label: "calibrated (isotonic)", bins: c.reliability_calibrated }] : [],
    }),
    h("figcaption", {}, `${c.check_scenarios} held-out scenarios (seed ${c.check_seed}); Brier ${num(c.check_brier_raw, 3)} raw → ${num(c.check_brier_calibrated, 3)} calibrated; `,
      `fitted on ${c.fit_scenarios} scenarios × ${c.fit_rollouts} real rollouts for `, h("code", {}, c.model_version),
      c.model_version !== meta.version ? h("strong", {}, " (another model version: not applied)") : ""),
    h("details", {}, h("summary", {}, "Bins"), table([
      { label: "bin", cell: (b) => `${num(b.lo, 1)}–${num(b.hi, 1)}` },
      { label: "forecasts", cell: (b) => String(b.count) },
      { label: "mean forecast", cell: (b) => (b.mean_forecast === null ? "–" : num(b.mean_forecast, 3)) },
      { label: "observed rate", cell: (b) => (b.mean_observed === null ? "–" : num(b.mean_observed, 3)) },
    ], c.reliability_raw, { caption: "Raw forecasts per bin" }))));
}

async function worldModel(app) {
  const wm = await get(`/api/v1/apps/${app}/world-models`);
  const out = [];
  for (const variant of ["stochastic", "deterministic"]) {
    const meta = wm[variant];
    if (!meta) continue;
    const t = meta.training || {};
    const bins = reliabilityOf(meta);
    const diagrams = calibrationDiagrams(meta);
    out.push(h("div", { class: "wm" },
      h("h3", {}, `World model (${variant})`),
      dl([
        ["version", h("code", { class: "wm-version" }, meta.version || "–")],
        ["trained on", `${t.trajectories ?? "–"} trajectories, ${t.transitions ?? "–"} transitions, ${t.epochs ?? "–"} epochs`],
        ["training time", t.wall_s ? num(t.wall_s, 0) + " s" : "–"],
      ]),
      lossChart(t),
      bins ? reliabilityDiagram(bins, { title: `Reliability of ${meta.version}` }) : null,
      diagrams.length ? diagrams : bins ? null
        : h("p", { class: "muted no-reliability" }, "No reliability diagram is stored with this model (alpaca pwm calibrate stores one with each calibration map)."),
    ));
  }
  return out.length ? out : [h("p", { class: "muted" }, "No world model is served for this application (alpaca pwm train).")];
}

async function competency(app) {
  const list = await getOrNull(`/api/v1/apps/${app}/competency-models`);
  if (list === null) return h("p", { class: "muted no-competency" }, "No competency model yet (this server has no competency-model route, or none was built).");
  const items = Array.isArray(list) ? list : list.items || [];
  if (!items.length) return h("p", { class: "muted no-competency" }, "No competency model yet.");
  const m = items[0];
  return h("p", { class: "latest-competency" }, "Latest competency model ", h("a", { href: `#/competency/${app}/${encodeURIComponent(m.id)}` }, short(m.id)),
    m.statements !== undefined ? ` — ${Array.isArray(m.statements) ? m.statements.length : m.statements} statements` : "",
    m.created_at ? ` (${m.created_at})` : "");
}

async function latestRun(app) {
  const list = await getOrNull(`/api/v1/runs?app=${encodeURIComponent(app)}&limit=1`);
  if (list === null) return h("p", { class: "muted no-runs" }, "No V&V run yet (this server has no runs route).");
  const items = (Array.isArray(list) ? list : list.items || []).filter((r) => !r.app || r.app === app);
  if (!items.length) return h("p", { class: "muted no-runs" }, "No V&V run yet.");
  const r = items[0];
  return h("p", {}, "Latest run ", h("a", { href: `#/runs/${encodeURIComponent(r.id)}` }, short(r.id)), ` — ${r.mode || ""} ${r.status || ""}`);
}

async function card(a) {
  const spec = a.spec;
  const body = h("div", {}, h("p", { class: "loading" }, "Loading…"));
  const el = h("article", { class: "card app-card", "aria-labelledby": "app-" + a.id, dataset: { app: a.id } },
    h("h2", { id: "app-" + a.id }, a.id),
    dl([
      ["agent", h("span", {}, h("code", {}, "agent"), " (the trained default policy)")],
      ["state", `${spec.state.length} dimensions (${spec.state.slice(0, 6).map((d) => d.name).join(", ")}${spec.state.length > 6 ? ", …" : ""})`],
      ["action", `${spec.action.length} dimensions (${spec.action.map((d) => d.name).join(", ")})`],
      ["episode", `${spec.horizon} steps × ${spec.dt} s = ${num(spec.horizon * spec.dt, 0)} s`],
      ["conditions", a.conditions.map((c) => c.name).join(", ") || "–"],
      ["outcomes", a.outcome_metrics.map((m) => m.name).join(", ")],
    ]),
    h("p", { class: "buttons" },
      h("a", { href: `#/trajectories?app=${a.id}` }, "Trajectories"), " · ",
      h("a", { href: `#/live?app=${a.id}` }, "Start a live session"), " · ",
      h("a", { href: `#/assess/${a.id}` }, "Assess a scenario"), " · ",
      h("a", { href: `#/competency/${a.id}` }, "Competency")),
    body);
  const parts = await Promise.allSettled([worldModel(a.id), competency(a.id), latestRun(a.id)]);
  fill(body, parts.map((p) => (p.status === "fulfilled" ? p.value : h("p", { class: "error" }, describe(p.reason)))));
  return el;
}

export async function render(root) {
  const apps = await get("/api/v1/apps");
  fill(root, h("h1", {}, "Applications"),
    table([
      { label: "application", cell: (a) => a.id },
      { label: "state dims", cell: (a) => a.spec.state.length },
      { label: "action dims", cell: (a) => a.spec.action.length },
      { label: "horizon", cell: (a) => `${a.spec.horizon} × ${a.spec.dt} s` },
      { label: "outcome metrics", cell: (a) => a.outcome_metrics.length },
    ], apps, { caption: "Registered applications" }));
  const grid = h("div", { class: "grid2 apps" });
  root.append(grid);
  for (const c of await Promise.all(apps.map(card))) grid.append(c);
}
