// Live ET-GOA (report §4.7.2, Figure 14): start a simulated session, or open one
// from the list of stored sessions, and watch it: per step the pre-mission GOA, the
// re-assessments at triggers (with their intervals), the Surprise Index against δ
// with the triggering dimension, and the actual outcome. Sessions are durable: the
// page subscribes to `live/{id}` first, then reads the stored history
// (`GET …/live/{id}/events`, paged) and then applies the streamed events whose
// `seq` is past the history's last — a page joining mid-session (or after the end,
// or after a restart) draws the whole episode.

import { get, post, describe } from "../api.js";
import { h, fill, num, pct, short, dl, section, table, goaBadge, verdict } from "../dom.js";
import { lineChart } from "../chart.js";
import { Stream } from "../stream.js";

const REQ_KEY = (id) => "alpaca.live." + id;

async function scenarioFor(app, source, seed, trajId) {
  if (source === "trajectory") {
    if (!trajId) throw new Error("Give the id of a stored trajectory (field: trajectory).");
    const t = await get(`/api/v1/trajectories/${encodeURIComponent(trajId)}`);
    if (t.app !== app) throw new Error(`Trajectory ${short(trajId)} is of ${t.app}, not ${app}.`);
    return t.scenario;
  }
  // A scenario sampled by the server from the application's default range (one
  // episode with store=false: nothing is kept).
  const r = await post(`/api/v1/apps/${app}/episodes`, { episodes: 1, seed, store: false });
  return r.trajectories[0].scenario;
}

function startForm(root, apps, query, ctx) {
  const appSel = h("select", { id: "live-app", name: "app" }, apps.map((a) => h("option", { value: a.id, selected: a.id === (query.get("app") || "pusher") }, a.id)));
  const source = h("select", { id: "live-source", name: "source" },
    h("option", { value: "sample" }, "a scenario sampled from the default range"),
    h("option", { value: "trajectory", selected: !!query.get("from") }, "the scenario of a stored trajectory"));
  const traj = h("input", { id: "live-traj", name: "trajectory", type: "text", value: query.get("from") || "", placeholder: "trajectory id" });
  const seed = h("input", { id: "live-seed", name: "seed", type: "number", min: 0, step: 1, value: Math.floor(Math.random() * 100000) });
  const speed = h("input", { id: "live-speed", name: "speed", type: "number", min: 0, step: "any", value: query.get("speed") || 4 });
  const delta = h("input", { id: "live-delta", name: "delta", type: "number", min: 0.0001, max: 0.9999, step: "any", value: 0.05 });
  const samples = h("input", { id: "live-samples", name: "samples", type: "number", min: 2, max: 1000, step: 1, value: query.get("samples") || 30 });
  const outcomes = h("fieldset", { id: "live-outcomes" }, h("legend", {}, "Outcomes to assess"));
  const fillOutcomes = () => {
    const a = apps.find((x) => x.id === appSel.value);
    fill(outcomes, h("legend", {}, "Outcomes to assess"), a.outcome_metrics.map((m, i) =>
      h("div", { class: "outcome" },
        h("label", {}, h("input", { type: "checkbox", name: "metric", value: m.name, checked: i === 0 }), " ", m.name,
          m.unit ? h("small", {}, ` (${m.unit})`) : null, " ", h("small", {}, m.description)),
        m.binary ? null : h("label", {}, h("small", {}, `threshold (${m.higher_is_better ? "at least" : "at most"})`),
          h("input", { type: "number", step: "any", name: "threshold-" + m.name, "aria-label": `threshold for ${m.name}` })))));
  };
  appSel.addEventListener("change", fillOutcomes);
  fillOutcomes();
  const out = h("p", { id: "live-start-result", role: "status" });
  const button = h("button", { type: "submit", id: "live-start" }, "Start simulated session");
  const form = h("form", { class: "stack", id: "live-form" },
    h("div", { class: "fields" },
      h("div", {}, h("label", { for: "live-app" }, "Application"), appSel),
      h("div", {}, h("label", { for: "live-source" }, "Scenario"), source),
      h("div", {}, h("label", { for: "live-traj" }, "Trajectory id ", h("small", {}, "(for a stored scenario)")), traj),
      h("div", {}, h("label", { for: "live-seed" }, "Sampling seed"), seed),
      h("div", {}, h("label", { for: "live-speed" }, "Speed ", h("small", {}, "× real time, 0 = unpaced")), speed),
      h("div", {}, h("label", { for: "live-delta" }, "δ ", h("small", {}, "(trigger when SI ≤ δ)")), delta),
      h("div", {}, h("label", { for: "live-samples" }, "Forecast samples"), samples)),
    outcomes, h("div", { class: "buttons" }, button), out);
  form.addEventListener("submit", async (e) => {
    e.preventDefault();
    button.disabled = true;
    fill(out, "Starting…");
    try {
      const app = appSel.value;
      const chosen = [...outcomes.querySelectorAll("input[name=metric]:checked")].map((c) => {
        const th = outcomes.querySelector(`input[name="threshold-${c.value}"]`);
        return th && th.value !== "" ? { metric: c.value, threshold: Number(th.value) } : { metric: c.value };
      });
      if (!chosen.length) throw new Error("Choose at least one outcome (field: outcomes).");
      const scenario = await scenarioFor(app, source.value, Number(seed.value), traj.value.trim());
      const d = Number(delta.value);
      const body = {
        scenario, outcomes: chosen, speed: Number(speed.value), wait_for_subscriber_secs: 15,
        monitor: { samples: Number(samples.value), trigger: { kind: "surprise", delta: d } },
      };
      const r = await post(`/api/v1/apps/${app}/live`, body);
      sessionStorage.setItem(REQ_KEY(r.id), JSON.stringify({ delta: d, outcomes: chosen, pre: r.assessment }));
      location.hash = `#/live/${app}/${r.id}`;
    } catch (err) {
      fill(out, h("span", { class: "error" }, describe(err)));
      button.disabled = false;
    }
  });
  const openId = h("input", { id: "live-open-id", type: "text", placeholder: "session id" });
  const openForm = h("form", { class: "buttons", id: "live-open" },
    h("label", { for: "live-open-id" }, "Session id"), openId, h("button", { type: "submit", class: "secondary" }, "Watch"));
  openForm.addEventListener("submit", (e) => {
    e.preventDefault();
    if (openId.value.trim()) location.hash = `#/live/${appSel.value}/${encodeURIComponent(openId.value.trim())}`;
  });
  const list = h("div", { id: "live-sessions" }, h("p", { class: "muted" }, "Loading sessions…"));
  const showList = () => sessionList(list, appSel.value).catch((e) => fill(list, h("p", { class: "error" }, describe(e))));
  appSel.addEventListener("change", showList);
  showList();
  fill(root, h("h1", {}, "Live ET-GOA"),
    section("Start a simulated session", h("p", { class: "muted" },
      "Our simulator and agent fly the scenario; the server makes the pre-mission assessment, then re-assesses with ET-GOA whenever the Surprise Index falls to δ or below. Needs the bearer token."), form),
    section("Sessions", list),
    section("Watch a session by id", openForm));
}

/** The application's stored live sessions (newest first, paged by the server). */
async function sessionList(el, app, cursor) {
  const page = await get(`/api/v1/apps/${app}/live?limit=20${cursor ? "&cursor=" + encodeURIComponent(cursor) : ""}`);
  const more = page.next_cursor ? h("button", { type: "button", class: "secondary", id: "live-sessions-more" }, "Older sessions") : null;
  if (more) more.addEventListener("click", () => sessionList(el, app, page.next_cursor).catch((e) => fill(el, h("p", { class: "error" }, describe(e)))));
  fill(el, table([
    { label: "session", cell: (x) => h("a", { href: `#/live/${app}/${encodeURIComponent(x.id)}`, class: "live-session-link" }, short(x.id)) },
    { label: "started", cell: (x) => x.created_at.replace("T", " ").slice(0, 19) },
    { label: "mode", cell: (x) => x.mode },
    { label: "status", cell: (x) => h("span", { class: "badge " + statusClass(x.status) }, x.status) },
    { label: "steps", cell: (x) => String(x.t) },
    { label: "triggers", cell: (x) => String(x.triggers) },
    { label: "ended because", cell: (x) => x.end_reason || "–" },
    { label: "trajectory", cell: (x) => (x.trajectory_id ? h("a", { href: `#/trajectories/${x.trajectory_id}` }, short(x.trajectory_id)) : "–") },
  ], page.items, { caption: `Live sessions of ${app}, newest first`, empty: `No live session of ${app} yet.` }),
  cursor ? h("p", {}, h("button", { type: "button", class: "secondary", id: "live-sessions-first" }, "Newest sessions")) : null, more);
  const first = el.querySelector("#live-sessions-first");
  if (first) first.addEventListener("click", () => sessionList(el, app).catch(() => {}));
}

function statusClass(s) {
  return s === "ended" ? "ok" : s === "failed" ? "bad" : s === "interrupted" ? "bad" : "warn";
}

/** The state of one watched session, filled by its events. */
class Watch {
  constructor(app, id, spec, status, stored) {
    this.app = app;
    this.id = id;
    this.spec = spec;
    this.status = status;
    const trig = status.monitor && status.monitor.trigger;
    this.delta = trig && typeof trig.delta === "number" ? trig.delta : stored && stored.delta !== undefined ? stored.delta : null;
    this.periodic = trig && trig.kind === "periodic" ? trig.every : null;
    this.assessments = []; // {t, reason, outcomes}
    this.si = []; // {t, si, dim_name}
    this.triggers = []; // {t, si, dim_name, reason}
    this.errors = [];
    this.log = [];
    this.lastT = 0;
    this.end = null;
    this.lagged = 0;
    this.lastSeq = 0; // the last event applied (history, then stream)
    this.fromHistory = 0;
    this.streamed = 0;
    this.stored = stored;
  }

  /** Before any event arrived (a server without the history route): what the status tells. */
  seedFromStatus() {
    const status = this.status;
    const pre = (this.stored && this.stored.pre) || (status.assessments <= 1 ? status.assessment : null);
    if (pre) this.addAssessment({ t: 0, reason: "pre-mission", outcomes: outcomesOf(pre) });
    else if (status.assessment) this.addAssessment({ t: status.t || 0, reason: "current (joined)", outcomes: outcomesOf(status.assessment) });
    this.lastT = status.t || 0;
    this.end = status.end || null;
  }

  /** Applies an event once: stored and streamed copies share `data.seq`. */
  apply(m, source) {
    const seq = m.data && typeof m.data.seq === "number" ? m.data.seq : null;
    if (seq !== null) {
      if (seq <= this.lastSeq) return false;
      this.lastSeq = seq;
    }
    if (source === "history") this.fromHistory++;
    else this.streamed++;
    this.onEvent(m);
    return true;
  }

  addAssessment(a) {
    if (a.t === 0 && this.assessments.length && this.assessments[0].t === 0) this.assessments[0] = a;
    else this.assessments.push(a);
  }

  onEvent(m) {
    if (m.op === "lagged") {
      this.lagged += m.missed;
      this.log.push(`lagged: ${m.missed} events skipped`);
      return;
    }
    const d = m.data || {};
    switch (m.kind) {
      case "assessment":
        this.addAssessment({ t: d.t, reason: d.reason, outcomes: d.outcomes });
        this.log.push(`t=${d.t} assessment (${d.reason}): ` + d.outcomes.map((o) => `${o.metric} GOA ${num(o.goa)} ${o.label}`).join("; "));
        break;
      case "observation":
        this.lastT = Math.max(this.lastT, d.t);
        this.status.status = "running";
        break;
      case "si":
        this.si.push({ t: d.t, si: d.si, dim_name: d.dim_name });
        this.lastT = Math.max(this.lastT, d.t);
        break;
      case "trigger": {
        this.triggers.push(d);
        const md = /δ\s*([0-9.eE+-]+)/.exec(d.reason || "");
        if (this.delta === null && md) this.delta = Number(md[1]);
        this.log.push(`t=${d.t} trigger: ${d.reason || ""}`);
        break;
      }
      case "error":
        this.errors.push(d);
        this.log.push(`t=${d.t ?? "–"} error: ${d.message}`);
        if (d.fatal) this.status.status = "failed";
        break;
      case "end":
        this.end = d;
        this.status.status = d.reason === "shutdown" ? "interrupted" : "ended";
        this.lastT = Math.max(this.lastT, d.t || 0);
        this.log.push(`t=${d.t} end (${d.reason})`);
        break;
      default:
        break;
    }
  }
}

function outcomesOf(assessment) {
  return (assessment.outcomes || []).map((o) => ({
    metric: o.metric, goa: o.goa && typeof o.goa === "object" ? o.goa.score : o.goa, goa_ci: o.goa_ci, label: o.label,
    p_acceptable: o.p_acceptable, p_acceptable_ci: o.p_acceptable_ci, statements: o.statements,
  }));
}

function goaChart(w, metric, xmax) {
  const pts = w.assessments.map((a) => ({ t: a.t, o: a.outcomes.find((o) => o.metric === metric) })).filter((p) => p.o);
  const pre = pts.find((p) => p.t === 0 && /pre-mission/.test(w.assessments.find((a) => a.t === p.t).reason));
  const series = [];
  const bands = [];
  const marks = [];
  if (pre) series.push({ label: "pre-mission GOA", points: [[0, pre.o.goa]], end: xmax, cls: "s2", dash: "8 4" });
  series.push({ label: "ET-GOA (current assessment)", points: pts.map((p) => [p.t, p.o.goa]), end: w.lastT, step: true, cls: "s3", marker: "diamond" });
  bands.push({ label: "ET-GOA 90% interval", points: pts.filter((p) => p.o.goa_ci).map((p) => [p.t, p.o.goa_ci[0], p.o.goa_ci[1]]), end: w.lastT, step: true, cls: "s3" });
  const actual = w.end && (w.end.actual || []).find((a) => a.metric === metric);
  if (actual && actual.acceptable !== null && actual.acceptable !== undefined) {
    marks.push({ x: w.end.t, y: actual.acceptable ? 1 : -1, shape: "star", cls: actual.acceptable ? "ok" : "bad",
      label: `actual outcome: ${actual.acceptable ? "acceptable (+1)" : "not acceptable (−1)"}${actual.value !== null && actual.value !== undefined ? `, ${metric} = ${num(actual.value)}` : ""}`,
      legend: "actual outcome (+1 acceptable, −1 not)" });
  }
  return lineChart({
    title: `GOA for ${metric} over the episode`,
    desc: `Pre-mission GOA ${pre ? num(pre.o.goa) : "unknown"}; ${pts.length - (pre ? 1 : 0)} re-assessments; ${actual ? "actual outcome " + (actual.acceptable ? "acceptable" : "not acceptable") : "outcome not known yet"}.`,
    width: 1100, height: 230, x: { label: "step t", domain: [0, xmax] }, y: { label: "GOA", domain: [-1, 1] },
    series, bands, marks,
    vlines: w.triggers.map((tr) => ({ x: tr.t, label: `re-assessed at t=${tr.t} (${tr.dim_name || "?"})` })), vlineLegend: "re-assessment (trigger)",
  });
}

function siChart(w, xmax) {
  const hl = w.delta !== null ? [{ y: w.delta, label: `δ = ${w.delta}` }] : [];
  return lineChart({
    title: "Surprise Index per step", desc: `${w.si.length} steps observed, ${w.triggers.length} triggers (SI ≤ δ).`,
    width: 1100, height: 230, x: { label: "step t", domain: [0, xmax] }, y: { label: "Surprise Index", domain: [0, 1] },
    series: [{ label: "Surprise Index", points: w.si.map((p) => [p.t, p.si]), cls: "s1" }],
    hlines: hl,
    marks: w.triggers.map((tr) => ({ x: tr.t, y: tr.si, shape: "triangle", cls: "s4", label: `trigger at t=${tr.t}: SI ${num(tr.si, 3)}, dimension ${tr.dim_name || "?"}`, legend: "trigger (SI ≤ δ), labelled by dimension" })),
    vlines: w.triggers.map((tr) => ({ x: tr.t, label: `trigger at t=${tr.t}, dimension ${tr.dim_name}`, short: tr.dim_name })), vlineLegend: "trigger: the most surprising dimension",
  });
}

function renderWatch(el, w) {
  // While it runs the axis spans the horizon; once ended, the episode's length.
  const xmax = w.end ? Math.max(10, w.end.t || w.lastT) : Math.max(10, w.spec.horizon, w.lastT);
  const metrics = [...new Set(w.assessments.flatMap((a) => a.outcomes.map((o) => o.metric)))];
  const current = w.assessments[w.assessments.length - 1];
  const statusWord = w.status.status;
  fill(el,
    h("div", { class: "card" },
      dl([
        ["session", h("code", { id: "live-id" }, w.id)],
        ["application", w.app],
        ["status", h("span", { id: "live-status", class: "badge " + statusClass(statusWord) }, statusWord)],
        ["step", h("span", { id: "live-t" }, `${w.lastT} of ${w.spec.horizon}`)],
        ["observations received", h("span", { id: "live-count" }, String(w.si.length))],
        ["triggers", h("span", { id: "live-triggers" }, String(w.triggers.length))],
        ["trigger", w.periodic ? `periodic, every ${w.periodic} steps` : w.delta !== null ? `SI ≤ δ = ${w.delta}` : "unknown until the first trigger"],
        ["events", h("span", { id: "live-events" }, `${w.fromHistory} from the stored history, ${w.streamed} streamed`)],
        w.status.status === "interrupted" ? ["interrupted", "the server stopped while this session ran; the history up to then is shown"] : null,
        w.lagged ? ["lagged", `${w.lagged} events skipped`] : null,
      ])),
    // One column, one shared step axis: the GOA of each outcome above the Surprise Index (Figure 14).
    h("div", { class: "live-charts" },
      metrics.map((m) => h("section", { class: "card goa-chart", dataset: { metric: m } }, h("h2", {}, `GOA — ${m}`), goaChart(w, m, xmax))),
      h("section", { class: "card si-chart" }, h("h2", {}, "Surprise Index"), siChart(w, xmax))),
    h("div", { class: "grid2" },
      section("Triggers and re-assessments", h("div", { class: "scroll" }, table([
        { label: "t", cell: (tr) => String(tr.t) },
        { label: "SI", cell: (tr) => num(tr.si, 3) },
        { label: "dimension", cell: (tr) => tr.dim_name || "–" },
        { label: "GOA after", cell: (tr) => {
          const a = w.assessments.find((x) => x.t === tr.t);
          return a ? a.outcomes.map((o) => `${o.metric} ${num(o.goa)} (${o.label})`).join("; ") : "–";
        } },
      ], w.triggers, { empty: "No trigger yet: the forecast still explains what is observed.", caption: "SI ≤ δ events" }))),
      section("Current assessment", current ? [
        h("p", {}, `At t=${current.t} (${current.reason}):`),
        h("ul", { class: "statements" }, current.outcomes.map((o) => h("li", {}, goaBadge(o.label), ` ${o.metric}: GOA ${num(o.goa)}`,
          o.goa_ci ? ` (90% CI ${num(o.goa_ci[0])} to ${num(o.goa_ci[1])})` : "", `, P(acceptable) ${pct(o.p_acceptable)}`))),
        h("ul", { class: "statements" }, current.outcomes.flatMap((o) => o.statements || []).map((st) => h("li", {}, st))),
      ] : h("p", { class: "muted" }, "Waiting for the pre-mission assessment…"))),
    w.end ? section("Outcome", h("div", { id: "live-end" },
      dl([
        ["ended", `t=${w.end.t}, reason: ${w.end.reason}`],
        ["assessments", String(w.end.assessments)],
        ["compute", `${num(w.end.compute_seconds, 2)} s`],
        w.end.trajectory_id ? ["trajectory", h("a", { href: `#/trajectories/${w.end.trajectory_id}`, id: "live-trajectory" }, short(w.end.trajectory_id))] : null,
      ]),
      table([
        { label: "outcome", cell: (a) => a.metric },
        { label: "actual value", cell: (a) => (a.value === null || a.value === undefined ? "–" : num(a.value, 3)) },
        { label: "acceptable", cell: (a) => verdict(a.acceptable, "acceptable", "not acceptable") },
      ], w.end.actual || [], { caption: "Actual outcome against the thresholds" }))) : null,
    w.errors.length ? section("Errors", h("ul", {}, w.errors.map((e) => h("li", { class: "error" }, `t=${e.t ?? "–"}: ${e.message}`)))) : null,
    h("details", { class: "card" }, h("summary", {}, `Event log (${w.log.length})`), h("ol", { class: "log" }, w.log.slice(-200).map((l) => h("li", {}, l)))),
  );
}

/** Every stored event of a session, oldest first (walks the pages). */
async function history(app, id, onPage) {
  let cursor = null;
  for (;;) {
    const page = await get(`/api/v1/apps/${app}/live/${encodeURIComponent(id)}/events?limit=1000${cursor ? "&cursor=" + encodeURIComponent(cursor) : ""}`);
    onPage(page.items);
    if (!page.next_cursor) return;
    cursor = page.next_cursor;
  }
}

async function watch(root, app, id, ctx) {
  const [status, appInfo] = await Promise.all([get(`/api/v1/apps/${app}/live/${encodeURIComponent(id)}`), get(`/api/v1/apps/${app}`)]);
  const stored = JSON.parse(sessionStorage.getItem(REQ_KEY(id)) || "null");
  const w = new Watch(app, id, appInfo.spec, status, stored);
  const el = h("div", { id: "live-view" });
  const stop = h("button", { type: "button", id: "live-stop", class: "secondary" }, "Stop session");
  fill(root, h("h1", {}, `Live ET-GOA — ${app} `, h("code", {}, short(id))),
    h("p", { class: "buttons" }, h("a", { href: `#/live?app=${app}` }, "← all sessions, start another"), stop), el);
  let queued = false;
  const over = () => ["ended", "failed", "interrupted"].includes(w.status.status);
  const redraw = () => {
    if (queued) return;
    queued = true;
    requestAnimationFrame(() => {
      queued = false;
      renderWatch(el, w);
      stop.disabled = over();
      el.dataset.loaded = "1";
    });
  };
  stop.addEventListener("click", async () => {
    try {
      await post(`/api/v1/apps/${app}/live/${encodeURIComponent(id)}/stop`);
      ctx.notice("Stopping; the end event follows.");
    } catch (e) {
      ctx.notice(describe(e), "error");
    }
  });
  const finished = ["ended", "failed", "interrupted"].includes(status.status);
  // Subscribe before reading the history: every event is stored before it is
  // streamed, so history + (streamed events past its last seq) misses nothing.
  let stream = null;
  const early = [];
  let live = false;
  if (!finished) {
    stream = new Stream({ onStatus: (m) => { if (m.level === "warn" || m.op === "error") ctx.notice(m.message, "warn"); } });
    await stream.subscribe(`live/${id}`, (m) => {
      if (!live) {
        early.push(m);
        return;
      }
      if (m.op === "lagged") w.onEvent(m);
      else w.apply(m, "stream");
      redraw();
    });
  }
  try {
    await history(app, id, (items) => {
      for (const e of items) w.apply({ kind: e.kind, data: e.data }, "history");
    });
  } catch (e) {
    if (e.status !== 404) throw e;
    w.seedFromStatus(); // an older server without the history route
  }
  for (const m of early) {
    if (m.op === "lagged") w.onEvent(m);
    else w.apply(m, "stream");
  }
  live = true;
  if (finished) {
    w.status.status = status.status;
    if (!w.end && status.end) w.end = status.end;
  }
  renderWatch(el, w);
  stop.disabled = over();
  el.dataset.loaded = "1";
  if (finished) {
    const words = { ended: ["This session has ended; its stored history is shown.", "info"],
      interrupted: ["This session was interrupted (the server stopped while it ran); its stored history is shown.", "warn"],
      failed: [`This session failed: ${status.error}`, "error"] };
    ctx.notice(...words[status.status]);
    return null;
  }
  return () => stream.close();
}

export async function render(root, args, query, ctx) {
  if (args.length >= 2) return watch(root, args[0], args[1], ctx);
  const apps = await get("/api/v1/apps");
  startForm(root, apps, query, ctx);
  return null;
}
