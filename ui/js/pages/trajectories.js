// Stored trajectories: a filtered, paged list (GET /api/v1/trajectories) and the
// viewer of one (its SVG picture, scenario, outcome, events, a time slider that
// replays the state, links to assess or forecast its scenario).

import { get, post, describe } from "../api.js";
import { h, fill, num, short, dl, section, table, verdict } from "../dom.js";
import { lineChart } from "../chart.js";

async function list(root, query) {
  const apps = await get("/api/v1/apps");
  const app = query.get("app") || "";
  const success = query.get("success") || "";
  const policy = query.get("policy") || "";
  const appSel = h("select", { id: "tf-app", name: "app" }, h("option", { value: "" }, "all"), apps.map((a) => h("option", { value: a.id, selected: a.id === app }, a.id)));
  const succSel = h("select", { id: "tf-success", name: "success" },
    h("option", { value: "" }, "all"), h("option", { value: "true", selected: success === "true" }, "succeeded"), h("option", { value: "false", selected: success === "false" }, "failed"));
  const pol = h("input", { id: "tf-policy", name: "policy", type: "text", value: policy, placeholder: "agent, external:…" });
  const form = h("form", { class: "fields", id: "traj-filter" },
    h("div", {}, h("label", { for: "tf-app" }, "Application"), appSel),
    h("div", {}, h("label", { for: "tf-success" }, "Outcome"), succSel),
    h("div", {}, h("label", { for: "tf-policy" }, "Policy"), pol),
    h("div", { class: "buttons" }, h("button", { type: "submit" }, "Filter")));
  form.addEventListener("submit", (e) => {
    e.preventDefault();
    const q = new URLSearchParams();
    if (appSel.value) q.set("app", appSel.value);
    if (succSel.value) q.set("success", succSel.value);
    if (pol.value.trim()) q.set("policy", pol.value.trim());
    location.hash = "#/trajectories" + (q.toString() ? "?" + q : "");
  });
  const body = h("div", { id: "traj-list" });
  const more = h("button", { type: "button", class: "secondary", id: "traj-more", hidden: true }, "More");
  fill(root, h("h1", {}, "Trajectories"), section("Filter", form), body, h("p", {}, more));
  const rows = [];
  let cursor = null;
  const load = async () => {
    const q = new URLSearchParams({ limit: "25" });
    if (app) q.set("app", app);
    if (success) q.set("success", success);
    if (policy) q.set("policy", policy);
    if (cursor) q.set("cursor", cursor);
    const page = await get("/api/v1/trajectories?" + q);
    rows.push(...page.items);
    cursor = page.next_cursor;
    more.hidden = !cursor;
    fill(body, table([
      { label: "trajectory", cell: (t) => h("a", { href: `#/trajectories/${t.id}`, class: "traj-link" }, short(t.id)) },
      { label: "app", cell: (t) => t.app },
      { label: "policy", cell: (t) => t.policy },
      { label: "success", cell: (t) => verdict(t.outcome.success, "success", "failed") },
      { label: "end", cell: (t) => `${t.outcome.reason} after ${t.outcome.steps} steps` },
      { label: "run", cell: (t) => (t.run_id ? h("a", { href: `#/runs/${t.run_id}` }, short(t.run_id)) : "–") },
      { label: "stored", cell: (t) => t.created_at.replace("T", " ").replace(/\..*/, "") },
    ], rows, { caption: `Stored trajectories, newest first (${rows.length}${cursor ? "+" : ""})`, empty: "No stored trajectory matches (simulate some with POST /api/v1/apps/{app}/episodes or alpaca simulate)." }));
  };
  more.addEventListener("click", () => load().catch((e) => fill(body, h("p", { class: "error" }, describe(e)))));
  await load();
}

/** The state replay: a slider over t moves the agent in the picture (the server
 * draws the trajectory as it stood at step t: `…/steps/{t}/image.svg`), plots the
 * chosen state dimensions with a cursor at t, and lists the values at t. */
function replay(t, spec, img) {
  const T = t.states.length - 1;
  const dims = spec.state.map((d, i) => ({ ...d, i }));
  const pick = dims.slice(0, Math.min(4, dims.length)).map((d) => d.i);
  const chartBox = h("div", {});
  const valueBox = h("div", {});
  const slider = h("input", { type: "range", id: "replay-t", min: 0, max: T, step: 1, value: T, "aria-label": "time step" });
  const tLabel = h("output", { for: "replay-t", id: "replay-t-value" });
  const dimSel = h("select", { id: "replay-dims", multiple: true, size: Math.min(6, dims.length), "aria-label": "state dimensions to plot" },
    dims.map((d) => h("option", { value: d.i, selected: pick.includes(d.i) }, `${d.name} (${d.unit || "-"})`)));
  const styles = [["s1", null, "circle"], ["s2", "6 3", "square"], ["s3", "2 3", "triangle"], ["s4", "10 3 2 3", "diamond"]];
  let pending = null;
  const picture = (k) => {
    // Debounced: one request per resting position of the slider.
    clearTimeout(pending);
    pending = setTimeout(() => {
      if (!img) return;
      img.src = `/api/v1/trajectories/${encodeURIComponent(t.id)}/steps/${k}/image.svg`;
      img.alt = `Trajectory ${short(t.id)} at step ${k} of ${T}, drawn by the ${t.app} application`;
      img.dataset.step = String(k);
    }, 60);
  };
  const draw = () => {
    const k = Number(slider.value);
    picture(k);
    const chosen = [...dimSel.selectedOptions].map((o) => Number(o.value)).slice(0, 4);
    fill(tLabel, `t = ${k} (${num(k * spec.dt, 2)} s) of ${T}`);
    // Each dimension scaled to its nominal range so they share one axis.
    fill(chartBox, lineChart({
      title: "State replay", desc: "Chosen state dimensions over the episode, each scaled to its nominal range [low, high] → [0, 1]; the cursor marks the replayed step.",
      height: 220, x: { label: "step t", domain: [0, Math.max(1, T)] }, y: { label: "scaled to nominal range", domain: [0, 1] },
      series: chosen.map((i, j) => {
        const d = spec.state[i];
        const span = d.high - d.low || 1;
        return { label: d.name, cls: styles[j][0], dash: styles[j][1], points: t.states.map((row, s) => [s, Math.min(1, Math.max(0, (row[i] - d.low) / span))]) };
      }),
      vlines: [{ x: k, label: `replayed step ${k}` }], vlineLegend: "replayed step",
      marks: chosen.map((i, j) => {
        const d = spec.state[i];
        return { x: k, y: Math.min(1, Math.max(0, (t.states[k][i] - d.low) / (d.high - d.low || 1))), shape: styles[j][2], cls: styles[j][0], label: `${d.name} = ${num(t.states[k][i], 3)}`, legend: "value at the replayed step" };
      }),
    }));
    const evs = (t.events || []).filter((e) => e.step <= k);
    fill(valueBox, table([
      { label: "dimension", cell: (d) => d.name },
      { label: `value at t=${k}`, cell: (d) => num(t.states[k][d.i], 4) },
      { label: "unit", cell: (d) => d.unit || "" },
    ], dims, { caption: "State at the replayed step" }),
    h("p", {}, `Action at t=${k}: `, k < t.actions.length ? t.actions[k].map((a, i) => `${spec.action[i].name} ${num(a, 3)}`).join(", ") : "– (final state)"),
    h("p", {}, `Events so far: ${evs.length}`, evs.length ? ` — last: ${evs[evs.length - 1].kind} ${evs[evs.length - 1].subject}/${evs[evs.length - 1].object} (${evs[evs.length - 1].phase}) at ${evs[evs.length - 1].step}` : ""));
  };
  slider.addEventListener("input", draw);
  dimSel.addEventListener("change", draw);
  draw();
  clearTimeout(pending); // the full picture is already shown at t = T
  return section("Replay the state",
    h("div", { class: "fields" }, h("div", {}, h("label", { for: "replay-t" }, "Time step"), slider, tLabel), h("div", {}, h("label", { for: "replay-dims" }, "Plot (up to 4)"), dimSel)),
    chartBox, valueBox);
}

async function viewer(root, id, ctx) {
  const t = await get(`/api/v1/trajectories/${encodeURIComponent(id)}`);
  const app = await get(`/api/v1/apps/${t.app}`);
  const fan = h("div", { id: "fan-box" });
  const fanBtn = h("button", { type: "button", id: "fan-button" }, "Forecast fan chart of this scenario");
  fanBtn.addEventListener("click", async () => {
    fanBtn.disabled = true;
    fill(fan, "Forecasting…");
    try {
      const f = await post(`/api/v1/apps/${t.app}/forecasts`, { scenario: t.scenario, samples: 50, seed: 0 });
      const src = `/api/v1/apps/${t.app}/forecasts/${f.id}/image.svg`;
      fill(fan, h("img", { class: "fan", src, alt: `Forecast fan chart of trajectory ${short(t.id)}'s scenario (mean, 50 and 90% bands)` }), h("p", {}, h("a", { href: src }, "open the fan chart")));
    } catch (e) {
      fill(fan, h("p", { class: "error" }, describe(e)));
    } finally {
      fanBtn.disabled = false;
    }
  });
  const params = Object.entries(t.scenario.params).sort(([a], [b]) => a.localeCompare(b));
  const img = h("img", { src: `/api/v1/trajectories/${t.id}/image.svg`, alt: `Picture of trajectory ${short(t.id)} drawn by the ${t.app} application`, id: "traj-image", dataset: { step: String(t.states.length - 1) } });
  fill(root,
    h("h1", {}, `Trajectory `, h("code", {}, short(t.id)), ` — ${t.app}`),
    h("p", { class: "buttons" },
      h("a", { href: `#/trajectories?app=${t.app}` }, "← all trajectories"), " · ",
      h("a", { href: `#/assess/${t.app}?from=${t.id}`, id: "assess-link" }, "Assess this scenario"), " · ",
      h("a", { href: `#/live?app=${t.app}&from=${t.id}` }, "Fly it live with ET-GOA")),
    h("div", { class: "grid2" },
      section("Picture", h("div", { class: "traj-svg" }, img), h("p", { class: "muted" }, "The time slider below replays the episode in this picture.")),
      section("Outcome",
        dl([
          ["id", h("code", {}, t.id)],
          ["policy", t.policy],
          ["success", verdict(t.outcome.success, "success", "failed")],
          ["end", `${t.outcome.reason} after ${t.outcome.steps} steps (${num(t.outcome.steps * app.spec.dt, 2)} s)`],
          ...Object.entries(t.outcome.metrics || {}).sort().map(([k, v]) => [k, num(v, 3)]),
        ]),
        h("h3", {}, "Scenario"),
        table([{ label: "parameter", cell: ([k]) => k }, { label: "value", cell: ([, v]) => num(v, 4) }], params),
        h("p", { class: "muted" }, `seed ${t.scenario.seed}, ${t.scenario.stochastic ? "stochastic" : "deterministic"}${(t.scenario.hidden || []).length ? ", hidden: " + t.scenario.hidden.join(", ") : ""}`))),
    replay(t, app.spec, img),
    section("Forecast", h("p", { class: "muted" }, "What the world model forecasts for this scenario (needs the bearer token)."), fanBtn, fan),
    section(`Events (${(t.events || []).length})`, table([
      { label: "step", cell: (e) => String(e.step) },
      { label: "kind", cell: (e) => e.kind },
      { label: "subject", cell: (e) => e.subject },
      { label: "object", cell: (e) => e.object },
      { label: "phase", cell: (e) => e.phase },
    ], (t.events || []).slice(0, 200), { empty: "No events." })));
}

export async function render(root, args, query, ctx) {
  if (args.length) return viewer(root, args[0], ctx);
  return list(root, query);
}
