// "Assess this scenario": a pre-mission GOA (POST /api/v1/apps/{app}/assessments)
// of a stored trajectory's scenario or a sampled one, with its parameters editable;
// shows the GOA per outcome, the sentences and the forecast fan chart.

import { get, post, describe } from "../api.js";
import { h, fill, num, pct, short, section, table, goaBadge } from "../dom.js";

function result(r) {
  const a = r.assessment;
  return h("div", { id: "assess-result" },
    table([
      { label: "outcome", cell: (o) => o.metric },
      { label: "GOA", cell: (o) => h("span", { class: "goa-score" }, num(o.goa.score)) },
      { label: "90% CI", cell: (o) => (o.goa_ci ? `${num(o.goa_ci[0])} to ${num(o.goa_ci[1])}` : "–") },
      { label: "label", cell: (o) => goaBadge(o.label) },
      { label: "P(acceptable)", cell: (o) => `${pct(o.p_acceptable)}${o.p_acceptable_ci ? ` (${pct(o.p_acceptable_ci[0])}–${pct(o.p_acceptable_ci[1])})` : ""}` },
      { label: "threshold", cell: (o) => (o.threshold === null || o.threshold === undefined ? (o.binary ? "success" : "–") : `${o.higher_is_better ? "≥" : "≤"} ${o.threshold} ${o.unit || ""}`) },
      { label: "n", cell: (o) => String(o.n) },
    ], a.outcomes, { caption: `Generalized outcome assessment (${a.n_samples} samples, confidence ${a.confidence})` }),
    h("h3", {}, "Statements"),
    h("ul", { class: "statements", id: "assess-statements" }, a.statements.map((s) => h("li", {}, s))),
    r.fan_chart ? [h("h3", {}, "Forecast fan chart"), h("img", { class: "fan", src: r.fan_chart, alt: "Forecast fan chart of the assessed scenario" }),
      h("p", {}, h("a", { href: r.fan_chart, id: "fan-link" }, "open the fan chart"), r.id ? ` · assessment ${short(r.id)}` : "")] : null);
}

export async function render(root, args, query, ctx) {
  const apps = await get("/api/v1/apps");
  const appId = args[0] || query.get("app") || apps[0].id;
  const app = apps.find((a) => a.id === appId);
  if (!app) throw new Error(`no application ${appId}`);
  const from = query.get("from");
  let scenario = null;
  const paramsBox = h("div", { class: "fields", id: "assess-params" });
  const srcInfo = h("p", { class: "muted", id: "assess-source" });
  const showScenario = (sc, where) => {
    scenario = sc;
    fill(srcInfo, where);
    fill(paramsBox, Object.entries(sc.params).sort(([a], [b]) => a.localeCompare(b)).map(([k, v]) => {
      const r = app.default_range.params[k];
      return h("div", {}, h("label", { for: "p-" + k }, k, r ? h("small", {}, ` [${num(r.min, 3)}, ${num(r.max, 3)}]`) : null),
        h("input", { id: "p-" + k, name: k, type: "number", step: "any", value: v, min: r ? r.min : null, max: r ? r.max : null }));
    }));
  };
  const trajIn = h("input", { id: "assess-traj", type: "text", value: from || "", placeholder: "trajectory id" });
  const loadBtn = h("button", { type: "button", class: "secondary", id: "assess-load" }, "Use its scenario");
  const seedIn = h("input", { id: "assess-seed", type: "number", min: 0, step: 1, value: 1 });
  const sampleBtn = h("button", { type: "button", class: "secondary", id: "assess-sample" }, "Sample a scenario");
  const loadTraj = async (id) => {
    const t = await get(`/api/v1/trajectories/${encodeURIComponent(id)}`);
    if (t.app !== app.id) throw new Error(`trajectory ${short(id)} is of ${t.app}`);
    showScenario(t.scenario, h("span", {}, "Scenario of trajectory ", h("a", { href: `#/trajectories/${t.id}` }, short(t.id)),
      ` (it actually ${t.outcome.success ? "succeeded" : "failed"}: ${t.outcome.reason}) — the assessment does not read that outcome.`));
  };
  loadBtn.addEventListener("click", () => loadTraj(trajIn.value.trim()).catch((e) => ctx.notice(describe(e), "error")));
  sampleBtn.addEventListener("click", async () => {
    try {
      const r = await post(`/api/v1/apps/${app.id}/episodes`, { episodes: 1, seed: Number(seedIn.value), store: false });
      showScenario(r.trajectories[0].scenario, `A scenario sampled from the default range (seed ${seedIn.value}).`);
    } catch (e) {
      ctx.notice(describe(e), "error");
    }
  });
  const outcomes = h("fieldset", { id: "assess-outcomes" }, h("legend", {}, "Outcomes and competency thresholds"),
    app.outcome_metrics.map((m, i) => h("div", {},
      h("label", {}, h("input", { type: "checkbox", name: "metric", value: m.name, checked: i < 2 }), " ", m.name, m.unit ? h("small", {}, ` (${m.unit})`) : null, " ", h("small", {}, m.description)),
      m.binary ? null : h("input", { type: "number", step: "any", name: "threshold-" + m.name, "aria-label": `threshold for ${m.name} (${m.higher_is_better ? "at least" : "at most"})`, placeholder: `threshold (${m.higher_is_better ? "at least" : "at most"})` }))));
  const samples = h("input", { id: "assess-samples", type: "number", min: 2, max: 5000, value: 100 });
  const forecaster = h("select", { id: "assess-forecaster" }, h("option", { value: "pwm" }, "world model (pwm)"), h("option", { value: "simulator" }, "simulator (episodes)"));
  const out = h("div", { id: "assess-out", "aria-live": "polite" });
  const submit = h("button", { type: "submit", id: "assess-submit" }, "Assess");
  const form = h("form", { class: "stack", id: "assess-form" },
    h("div", { class: "fields" },
      h("div", {}, h("label", { for: "assess-samples" }, "Samples"), samples),
      h("div", {}, h("label", { for: "assess-forecaster" }, "Samples from"), forecaster)),
    outcomes, h("div", { class: "buttons" }, submit));
  form.addEventListener("submit", async (e) => {
    e.preventDefault();
    if (!scenario) {
      fill(out, h("p", { class: "error" }, "Choose a scenario first (a stored trajectory's, or a sampled one)."));
      return;
    }
    const params = {};
    for (const inp of paramsBox.querySelectorAll("input")) params[inp.name] = Number(inp.value);
    const chosen = [...outcomes.querySelectorAll("input[name=metric]:checked")].map((c) => {
      const th = outcomes.querySelector(`input[name="threshold-${c.value}"]`);
      return th && th.value !== "" ? { metric: c.value, threshold: Number(th.value) } : { metric: c.value };
    });
    submit.disabled = true;
    fill(out, h("p", {}, "Assessing…"));
    try {
      const r = await post(`/api/v1/apps/${app.id}/assessments`, {
        scenario: { ...scenario, params }, outcomes: chosen, samples: Number(samples.value), forecaster: forecaster.value,
      });
      fill(out, result(r));
    } catch (err) {
      fill(out, h("p", { class: "error", role: "alert" }, describe(err)));
    } finally {
      submit.disabled = false;
    }
  });
  const appNav = h("p", {}, "Application: ", apps.map((a, i) => [i ? " · " : "", a.id === app.id ? h("strong", {}, a.id) : h("a", { href: `#/assess/${a.id}` }, a.id)]));
  fill(root, h("h1", {}, `Assess a scenario — ${app.id}`), appNav,
    section("Scenario",
      h("div", { class: "buttons" }, h("label", { for: "assess-traj" }, "Stored trajectory"), trajIn, loadBtn,
        h("label", { for: "assess-seed" }, "or seed"), seedIn, sampleBtn),
      srcInfo, paramsBox),
    section("Assessment", form, out));
  if (from) await loadTraj(from);
  else fill(srcInfo, "No scenario yet: pick a stored trajectory (from the trajectories page) or sample one.");
}
