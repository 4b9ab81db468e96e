// V&V runs (issue 18): the list (GET /api/v1/runs), a run's progress while it runs
// (stream topic runs/{id}), and its report (GET /api/v1/runs/{id}/report):
// correctness per strategy category with the confusion matrix, fidelity with the
// reliability diagram, reliability with and without expectations, coverage of the
// statements with verdicts. A 404 means this server has no runs (or no such route).

import { get, getOrNull, describe } from "../api.js";
import { h, fill, num, pct, short, dl, section, table, verdict } from "../dom.js";
import { barChart, reliabilityDiagram } from "../chart.js";
import { Stream } from "../stream.js";

const items = (l) => (Array.isArray(l) ? l : (l && (l.items || l.runs)) || []);
const prop = (p) => (p && typeof p === "object" ? `${pct(p.rate, 1)} (${pct(p.lo)}–${pct(p.hi)}, ${p.k}/${p.n})` : p === null || p === undefined ? "–" : pct(p, 1));

function noRuns(root, why) {
  fill(root, h("h1", {}, "V&V runs"), h("div", { class: "card", id: "no-runs" },
    h("p", {}, h("strong", {}, "No V&V run yet. "), why),
    h("p", {}, "Start one with ", h("code", {}, "POST /api/v1/runs"), " (or ", h("code", {}, "alpaca vv run"), ").")));
}

async function list(root) {
  const l = await getOrNull("/api/v1/runs?limit=100");
  if (l === null) return noRuns(root, "This server answers 404 for /api/v1/runs.");
  const runs = items(l);
  if (!runs.length) return noRuns(root, "None has been started on this server.");
  fill(root, h("h1", {}, "V&V runs"), table([
    { label: "run", cell: (r) => h("a", { href: `#/runs/${encodeURIComponent(r.id)}`, class: "run-link" }, short(r.id)) },
    { label: "app", cell: (r) => r.app || "–" },
    { label: "mode", cell: (r) => r.mode || (r.request && r.request.mode) || "–" },
    { label: "status", cell: (r) => h("span", { class: "badge" }, r.status || "–") },
    { label: "trajectories", cell: (r) => (r.done !== undefined ? `${r.done} of ${r.total ?? "?"}` : "–") },
    { label: "created", cell: (r) => r.created_at || "–" },
  ], runs, { caption: "Runs, newest first" }));
}

function correctness(rep) {
  const rows = rep.correctness || [];
  if (!rows.length) return h("p", { class: "muted" }, "No strategy categories in this run.");
  return [
    barChart(rows.map((c) => ({ label: c.category, value: c.overall.rate, lo: c.overall.lo, hi: c.overall.hi })), { title: "Correctness per strategy category (with 95% interval)" }),
    table([{ label: "category", cell: (c) => c.category }, { label: "overall", cell: (c) => prop(c.overall) },
      { label: "by condition", cell: (c) => Object.entries(c.by_condition || {}).map(([k, v]) => `${k}: ${prop(v)}`).join("; ") || "–" }], rows),
    rows.map((c) => c.confusion && c.labels ? h("div", { class: "table-wrap confusion" }, h("table", {},
      h("caption", {}, `Confusion matrix — ${c.category} (rows: predicted most likely, columns: actual)`),
      h("thead", {}, h("tr", {}, h("th", { scope: "col" }, "predicted \\ actual"), c.labels.map((l) => h("th", { scope: "col" }, l)))),
      h("tbody", {}, c.confusion.map((row, i) => h("tr", {}, h("th", { scope: "row" }, c.labels[i]), row.map((v, j) => h("td", {}, i === j ? h("strong", {}, `${v} ✓`) : String(v)))))))) : null),
  ];
}

function fidelity(rep) {
  const f = rep.fidelity;
  if (!f) return h("p", { class: "muted" }, "No fidelity in this report.");
  return h("div", { class: "grid2" },
    h("div", {}, dl([
      ["fidelity (1 − Brier)", pct(f.overall.fidelity, 1)],
      ["Brier score", num(f.overall.brier, 4)],
      ["mean predicted P(success)", pct(f.overall.mean_p, 1)],
      ["observed success", prop(f.overall.observed)],
      ["calibration / resolution / uncertainty", `${num(f.calibration, 4)} / ${num(f.resolution, 4)} / ${num(f.uncertainty, 4)}`],
      ["refinement", num(f.refinement, 4)],
    ]), table([{ label: "condition", cell: ([k]) => k }, { label: "fidelity", cell: ([, g]) => pct(g.fidelity, 1) }, { label: "n", cell: ([, g]) => String(g.n) }],
      Object.entries(f.by_condition || {}), { empty: "" })),
    reliabilityDiagram(f.reliability_diagram || [], { title: "Reliability diagram of the predicted success" }));
}

function reliability(rep) {
  return table([
    { label: "expectation", cell: (r) => r.expectation },
    { label: "met with", cell: (r) => prop(r.with) },
    { label: "met without", cell: (r) => prop(r.without) },
    { label: "success with", cell: (r) => prop(r.success_with) },
    { label: "success without", cell: (r) => prop(r.success_without) },
    { label: "performance hit", cell: (r) => (r.performance_hit === null || r.performance_hit === undefined ? "–" : pct(r.performance_hit, 1)) },
  ], rep.reliability || [], { empty: "No expectations in this run." });
}

function coverage(rep) {
  const word = { confirmed: ["✓ confirmed", "ok"], refuted: ["✗ refuted", "bad"], not_enough_data: ["? not enough data", "warn"] };
  return table([
    { label: "statement", cell: (c) => c.text },
    { label: "claimed", cell: (c) => (Array.isArray(c.claimed) ? `${num(c.claimed[0], 3)} (${num(c.claimed[1], 3)}–${num(c.claimed[2], 3)})` : "–") },
    { label: "n in region", cell: (c) => String(c.n) },
    { label: "observed", cell: (c) => `${num(c.observed, 3)} (${num(c.observed_lo, 3)}–${num(c.observed_hi, 3)})` },
    { label: "verdict", cell: (c) => { const [t, k] = word[c.verdict] || [c.verdict, ""]; return h("span", { class: "badge " + k }, t); } },
    { label: "n needed", cell: (c) => String(c.n_needed ?? "–") },
  ], rep.coverage || [], { empty: "No statement was checked.", caption: "Coverage of the competency model's statements" });
}

async function runTrajectories(id) {
  const r = await getOrNull(`/api/v1/runs/${encodeURIComponent(id)}/trajectories?limit=50`);
  if (r === null) return h("p", { class: "muted" }, "No trajectories listed.");
  return table([
    { label: "#", cell: (it) => String(it.idx ?? "–") },
    { label: "trajectory", cell: (it) => { const t = it.trajectory_id || (it.actual && it.actual.trajectory_id) || it.id; return t ? h("a", { href: `#/trajectories/${t}` }, short(t)) : "–"; } },
    { label: "condition", cell: (it) => it.condition || "–" },
    { label: "predicted P(success)", cell: (it) => (it.prediction ? pct(it.prediction.p_success) : "–") },
    { label: "actual", cell: (it) => (it.actual ? verdict(it.actual.success, "success", "failed") : "–") },
    { label: "strategies (actual)", cell: (it) => (it.actual && it.actual.strategies ? Object.entries(it.actual.strategies).map(([k, v]) => `${k}: ${v}`).join(", ") : "–") },
  ], items(r), { caption: "Trajectories of the run (first 50)", empty: "No trajectory finished yet." });
}

async function run(root, id, ctx) {
  const r = await getOrNull(`/api/v1/runs/${encodeURIComponent(id)}`);
  if (r === null) return noRuns(root, `Run ${short(id)} was not found (or this server has no runs route).`);
  const progress = h("div", { id: "run-progress" });
  const reportBox = h("div", { id: "run-report" });
  const trajBox = h("div", { id: "run-trajectories" });
  let done = 0;
  const showProgress = (st) => fill(progress, dl([
    ["status", h("span", { class: "badge", id: "run-status" }, st.status || "–")],
    ["trajectories", st.total ? h("span", {}, h("progress", { class: "progress", max: st.total, value: st.done || 0, "aria-label": "trajectories finished" }), ` ${st.done || 0} of ${st.total} finished`) : `${st.done ?? "–"} finished`],
    ["predicted before simulating", String(st.predicted ?? "–")],
    done ? ["finished while watching", String(done)] : null,
  ]));
  fill(root, h("h1", {}, "V&V run ", h("code", {}, short(id))),
    h("p", {}, h("a", { href: "#/runs" }, "← all runs"), " · ", h("a", { href: `/api/v1/runs/${encodeURIComponent(id)}/report.html` }, "report as a page")),
    section("Run", dl([["id", h("code", {}, r.id || id)], ["app", r.app || "–"], ["mode", r.mode || "–"], ["created", r.created_at || "–"],
      r.params && r.params.competency_model ? ["competency model", h("a", { href: `#/competency/${r.app}/${encodeURIComponent(r.params.competency_model)}` }, short(r.params.competency_model))] : null,
      r.params && r.params.strategy_source ? ["strategy model", String(r.params.strategy_source)] : null]), progress),
    section("Report", reportBox), section("Trajectories", trajBox));
  showProgress(r);
  const loadReport = async () => {
    const rep0 = await getOrNull(`/api/v1/runs/${encodeURIComponent(id)}/report`);
    if (!rep0) return fill(reportBox, h("p", { class: "muted" }, "No report yet."));
    const rep = rep0.metrics || rep0.report || rep0;
    fill(reportBox,
      dl([["trajectories", String(rep.n ?? "–")], ["success", prop(rep.success)]]),
      (rep0.notes || []).length ? h("ul", { class: "muted" }, rep0.notes.map((n) => h("li", {}, n))) : null,
      h("h3", {}, "Correctness"), correctness(rep),
      h("h3", {}, "Fidelity"), fidelity(rep),
      h("h3", {}, "Reliability (expectations on / off)"), reliability(rep),
      h("h3", {}, "Coverage"), coverage(rep));
  };
  await Promise.all([loadReport().catch((e) => fill(reportBox, h("p", { class: "error" }, describe(e)))), runTrajectories(id).then((x) => fill(trajBox, x))]);
  if (["running", "queued", "pending"].includes(r.status)) {
    const stream = new Stream();
    let timer = null;
    await stream.subscribe(`runs/${id}`, (m) => {
      if (m.kind === "trajectory") done++;
      if (m.kind === "metrics" && m.data) { r.done = m.data.done ?? r.done; r.total = m.data.total ?? r.total; }
      if (m.kind === "status" && m.data && m.data.status) r.status = m.data.status;
      showProgress(r);
      const refresh = async () => {
        const doc = await getOrNull(`/api/v1/runs/${encodeURIComponent(id)}`);
        if (doc) Object.assign(r, doc);
        showProgress(r);
        await Promise.all([loadReport(), runTrajectories(id).then((x) => fill(trajBox, x))]);
      };
      clearTimeout(timer);
      // The final status: refresh at once; otherwise at most every 1.5 s.
      timer = setTimeout(() => refresh().catch((e) => ctx.notice(describe(e), "error")), m.kind === "status" && !["queued", "running"].includes(r.status) ? 0 : 1500);
    });
    return () => { clearTimeout(timer); stream.close(); };
  }
  return null;
}

export async function render(root, args, query, ctx) {
  if (args.length) return run(root, args[0], ctx);
  return list(root);
}
