// Competency drill-down (report future work #2): the general statements of an
// application's competency model ("If [condition] then [strategy] with
// [performance]"), grouped by strategy category and filtered by condition feature,
// strategy and support; a statement → its tree path (drawn here from the model's
// tree, the path highlighted) → example trajectories of its leaf → their SVG, state
// replay and fan chart (the trajectory viewer). Routes (issue 17):
// GET /api/v1/apps/{app}/competency-models[/{id}[/statements]]; a 404 means no
// competency model (or no such route) yet, and the page says so.

import { get, getOrNull, describe } from "../api.js";
import { h, s, fill, num, pct, short, dl, section, table } from "../dom.js";

function items(list) {
  return Array.isArray(list) ? list : (list && (list.items || list.models)) || [];
}

function perf(p) {
  if (!p) return "–";
  const v = (x) => (p.binary || p.metric === "success" ? pct(x) : num(x, 3) + (p.unit ? " " + p.unit : ""));
  return `${p.metric} ${v(p.mean)} (${v(p.lo)}–${v(p.hi)})`;
}

function strategyName(st) {
  return st ? `${st.strategy}${st.english ? ": " + st.english : ""}` : "any strategy";
}

async function statementsOf(app, id, model) {
  if (model && Array.isArray(model.statements) && model.statements.length && typeof model.statements[0] === "object") return model.statements;
  const out = [];
  let cursor = null;
  for (let page = 0; page < 20; page++) {
    const q = new URLSearchParams({ limit: "500" });
    if (cursor) q.set("cursor", cursor);
    const r = await get(`/api/v1/apps/${app}/competency-models/${encodeURIComponent(id)}/statements?${q}`);
    out.push(...items(r));
    cursor = r.next_cursor;
    if (!cursor) break;
  }
  return out;
}

function noModel(root, app, why) {
  fill(root, h("h1", {}, `Competency — ${app}`),
    h("div", { class: "card", id: "no-competency" },
      h("p", {}, h("strong", {}, "No competency model yet"), ` for ${app}. `, why || ""),
      h("p", {}, "Build one with ", h("code", {}, `POST /api/v1/apps/${app}/competency-models`), " (or ", h("code", {}, `alpaca competency build --app ${app}`), "). Meanwhile the ",
        h("a", { href: `#/trajectories?app=${app}` }, "stored trajectories"), " and ", h("a", { href: `#/assess/${app}` }, "pre-mission assessments"), " are available.")));
}

async function chooseApp(root) {
  const apps = await get("/api/v1/apps");
  fill(root, h("h1", {}, "Competency"), h("ul", { class: "pill-list" }, apps.map((a) => h("li", {}, h("a", { href: `#/competency/${a.id}` }, a.id)))));
}

async function latest(root, app) {
  const list = await getOrNull(`/api/v1/apps/${app}/competency-models`);
  if (list === null) return noModel(root, app, "This server answers 404 for its competency models.");
  const ms = items(list);
  if (!ms.length) return noModel(root, app, "None has been built.");
  location.replace(`#/competency/${app}/${encodeURIComponent(ms[0].id)}`);
}

function filters(stmts, onChange) {
  const features = [...new Set(stmts.flatMap((st) => (st.condition || []).map((c) => c.feature)))].sort();
  const strategies = [...new Set(stmts.map((st) => (st.strategy ? st.strategy.strategy : "any")))].sort();
  const metrics = [...new Set(stmts.map((st) => st.performance && st.performance.metric).filter(Boolean))].sort();
  const feat = h("select", { id: "cf-feature" }, h("option", { value: "" }, "any"), features.map((f) => h("option", { value: f }, f)));
  const strat = h("select", { id: "cf-strategy" }, h("option", { value: "" }, "any"), strategies.map((x) => h("option", { value: x }, x === "any" ? "any strategy (none named)" : x)));
  const metric = h("select", { id: "cf-metric" }, h("option", { value: "" }, "any"), metrics.map((x) => h("option", { value: x }, x)));
  const minN = h("input", { id: "cf-min-n", type: "number", min: 0, step: 1, value: 0 });
  const text = h("input", { id: "cf-text", type: "text", placeholder: "words in the statement" });
  const el = h("form", { class: "fields", id: "competency-filter", role: "search" },
    h("div", {}, h("label", { for: "cf-feature" }, "Condition feature"), feat),
    h("div", {}, h("label", { for: "cf-strategy" }, "Strategy"), strat),
    h("div", {}, h("label", { for: "cf-metric" }, "Performance measure"), metric),
    h("div", {}, h("label", { for: "cf-min-n" }, "Support n at least"), minN),
    h("div", {}, h("label", { for: "cf-text" }, "Text"), text));
  const pred = () => (st) =>
    (!feat.value || (st.condition || []).some((c) => c.feature === feat.value)) &&
    (!strat.value || (st.strategy ? st.strategy.strategy : "any") === strat.value) &&
    (!metric.value || (st.performance && st.performance.metric === metric.value)) &&
    st.n >= Number(minN.value || 0) &&
    (!text.value || st.text.toLowerCase().includes(text.value.toLowerCase()));
  for (const x of [feat, strat, metric, minN, text]) x.addEventListener("input", () => onChange(pred()));
  el.addEventListener("submit", (e) => e.preventDefault());
  return { el, pred };
}

async function model(root, app, id) {
  const m = await getOrNull(`/api/v1/apps/${app}/competency-models/${encodeURIComponent(id)}`);
  if (m === null) return noModel(root, app, `Model ${short(id)} was not found.`);
  const stmts = await statementsOf(app, id, m);
  // The summary lists the strategies (category, id, English, count); a full document has the strategy model.
  const strategies = m.strategies || [];
  const categories = (m.strategy_model && (m.strategy_model.categories || [])) || [];
  const catName = (c) => {
    const ss = strategies.filter((x) => x.category === c);
    if (ss.length) return `${c} (${ss.map((x) => `${x.id}: ${x.english}`).join("; ")})`;
    const k = categories.find((x) => x.id === c);
    return k && k.features && k.features.length ? `${c} (features: ${k.features.join(", ")})` : c;
  };
  const list = h("div", { id: "statement-groups" });
  const draw = (pred) => {
    const shown = stmts.filter(pred);
    const groups = new Map();
    for (const st of shown) {
      const key = st.strategy ? st.strategy.category : "";
      if (!groups.has(key)) groups.set(key, []);
      groups.get(key).push(st);
    }
    const keys = [...groups.keys()].sort((a, b) => (a === "" ? 1 : b === "" ? -1 : a.localeCompare(b)));
    fill(list, h("p", { role: "status" }, `${shown.length} of ${stmts.length} statements`),
      keys.map((k) => h("section", { class: "card statement-group" },
        h("h2", {}, k ? `Strategy category ${catName(k)}` : "Any strategy (performance statements)"),
        table([
          { label: "statement", cell: (st) => h("a", { href: `#/competency/${app}/${encodeURIComponent(id)}/${encodeURIComponent(st.id)}`, class: "statement-link" }, st.text) },
          { label: "strategy", cell: (st) => (st.strategy ? st.strategy.strategy : "any") },
          { label: "performance (95% CI)", cell: (st) => perf(st.performance) },
          { label: "n", cell: (st) => String(st.n) },
          { label: "imagined", cell: (st) => pct(st.imagined_share) },
        ], groups.get(k)))));
    if (!shown.length) list.append(h("p", { class: "empty" }, "No statement matches these filters."));
  };
  const f = filters(stmts, draw);
  fill(root, h("h1", {}, `Competency — ${app}`),
    section("Model", dl([
      ["id", h("code", {}, m.id)],
      ["created", m.created_at || "–"],
      ["world model", m.world_model ? `${m.world_model.version} (${m.world_model.variant})` : "none (real data only)"],
      ["data", m.data ? `${m.data.real} real + ${m.data.imagined} imagined trajectories` : "–"],
      ["statements", String(stmts.length)],
      ["trees", (m.trees || []).length ? h("ul", { class: "pill-list" }, m.trees.map((t) => h("li", {}, t.svg_url ? h("a", { href: t.svg_url }, t.id) : t.id, ` (n=${t.n})`))) : "0"],
      m.world_model_served === false ? ["warning", h("span", { class: "badge bad" }, "✗ its world model version is no longer served")] : null,
      m.settings && m.settings.rule ? ["stated leaves", m.settings.rule] : null,
    ])),
    section("Filter statements", f.el), list);
  draw(f.pred());
}

/** The tree of a statement drawn as nested boxes by depth, the root→leaf path highlighted. */
function treePath(tree, leaf) {
  const nodes = tree.nodes || [];
  const byId = new Map(nodes.map((n) => [n.id, n]));
  const parent = new Map();
  for (const n of nodes) if (n.split) { parent.set(n.split.left, [n.id, "left"]); parent.set(n.split.right, [n.id, "right"]); }
  const path = [leaf];
  while (parent.has(path[0])) path.unshift(parent.get(path[0])[0]);
  const onPath = new Set(path);
  // x order: in-order position of each node
  const xs = new Map();
  let k = 0;
  const walk = (id) => {
    const n = byId.get(id);
    if (!n) return;
    if (n.split) walk(n.split.left);
    xs.set(id, k++);
    if (n.split) walk(n.split.right);
  };
  if (nodes.length) walk(nodes[0].id);
  const depth = Math.max(0, ...nodes.map((n) => n.depth));
  const BW = 150, BH = 46, GX = 12, GY = 44;
  const W = Math.max(320, k * (BW / 2 + GX) + BW), H = (depth + 1) * (BH + GY) + 10;
  const px = (id) => 10 + (xs.get(id) || 0) * (BW / 2 + GX);
  const py = (n) => 10 + n.depth * (BH + GY);
  const svg = s("svg", { viewBox: `0 0 ${W} ${H}`, class: "chart tree-svg", role: "img", "aria-label": `Tree ${tree.label}: the path to leaf ${leaf} is drawn with thick borders and marked ▶` },
    s("title", {}, `Decision tree for ${tree.label}; path root → leaf ${leaf} highlighted`));
  // A long split label is squeezed into its box (and cut with "…" past 30
  // characters); the box's tooltip holds the whole label.
  const shorten = (t, m) => (t.length > m ? t.slice(0, m - 1) + "…" : t);
  const fitBox = (t) => (t.length > 18 ? { textLength: BW - 12, lengthAdjust: "spacingAndGlyphs" } : {});
  const label = (n) => (n.split ? (n.split.binary ? n.split.name : `${n.split.name} < ${num(n.split.threshold, 3)}${n.split.unit ? " " + n.split.unit : ""}`) : `leaf ${n.id}`);
  for (const n of nodes) {
    if (!n.split) continue;
    for (const [c, word] of [[n.split.left, "yes"], [n.split.right, "no"]]) {
      const ch = byId.get(c);
      if (!ch) continue;
      const hot = onPath.has(n.id) && onPath.has(c);
      svg.append(s("line", { x1: px(n.id) + BW / 2, y1: py(n) + BH, x2: px(c) + BW / 2, y2: py(ch), class: hot ? "tree-edge hot" : "tree-edge", stroke: hot ? "#111" : "#aaa", "stroke-width": hot ? 3 : 1 }));
      svg.append(s("text", { x: (px(n.id) + px(c)) / 2 + BW / 2, y: (py(n) + BH + py(ch)) / 2, "text-anchor": "middle" }, n.split.binary ? (word === "yes" ? "false" : "true") : word === "yes" ? "yes" : "no"));
    }
  }
  for (const n of nodes) {
    const hot = onPath.has(n.id);
    svg.append(s("g", { class: hot ? "tree-node on-path" : "tree-node", dataset: { node: n.id } },
      s("rect", { x: px(n.id), y: py(n), width: BW, height: BH, rx: 4, fill: hot ? "#fff6d6" : "#fff", stroke: hot ? "#111" : "#999", "stroke-width": hot ? 3 : 1 }),
      s("text", { x: px(n.id) + 6, y: py(n) + 16, ...fitBox((hot ? "▶ " : "") + shorten(label(n), 30)) }, (hot ? "▶ " : "") + shorten(label(n), 30)),
      s("text", { x: px(n.id) + 6, y: py(n) + 32 }, `n=${n.n} · ${String(n.prediction).slice(0, 16)}`),
      s("title", {}, `${label(n)} — n=${n.n}, prediction ${n.prediction}${hot ? " (on the statement's path)" : ""}`)));
  }
  const steps = path.slice(0, -1).map((id, i) => {
    const n = byId.get(id);
    const next = path[i + 1];
    const left = n.split.left === next;
    const sp = n.split;
    if (sp.binary) return left ? sp.negation || `not ${sp.name}` : sp.name;
    return `${sp.name} ${left ? "<" : "≥"} ${num(sp.threshold, 3)}${sp.unit ? " " + sp.unit : ""}`;
  });
  return h("div", { class: "tree" }, h("ol", { class: "tree-path", "aria-label": "path from the root" }, steps.map((x) => h("li", {}, x)), h("li", {}, `leaf ${leaf}: n=${byId.get(leaf) ? byId.get(leaf).n : "?"}`)),
    h("div", { class: "table-wrap" }, svg));
}

async function examples(app, id, st) {
  const direct = st.examples || st.trajectory_ids || st.trajectories;
  let ids = Array.isArray(direct) ? direct.map((x) => (typeof x === "string" ? x : x.id)) : null;
  let how = "listed by the model for this leaf";
  if (!ids) {
    const r = await getOrNull(`/api/v1/apps/${app}/competency-models/${encodeURIComponent(id)}/statements/${encodeURIComponent(st.id)}/trajectories?limit=6`);
    if (r) ids = items(r).map((x) => (typeof x === "string" ? x : x.id));
    how = r && r.matched !== undefined
      ? `${r.matched} stored trajectories fall in this leaf, among the ${r.scanned} most recent (condition checked with the model's own features${r.by_strategy ? ", strategy with its strategy model" : ""}${r.unchecked ? `; ${r.unchecked} could not be checked` : ""})`
      : "the server's trajectories of this leaf";
  }
  if (!ids) {
    // Clauses on observable scenario parameters can be checked here; scene features cannot.
    const appInfo = await get(`/api/v1/apps/${app}`);
    const params = new Set(Object.keys(appInfo.default_range.params));
    const checkable = (st.condition || []).filter((c) => params.has(c.feature));
    const unchecked = (st.condition || []).length - checkable.length;
    if ((st.condition || []).length && !checkable.length) {
      return h("p", { class: "muted", id: "no-examples" }, "This server does not list the trajectories of a leaf, and the condition is on scene features only, so none can be picked here. ",
        h("a", { href: `#/trajectories?app=${app}` }, "Browse the stored trajectories"), ".");
    }
    const page = await get(`/api/v1/trajectories?app=${app}&limit=40`);
    const found = [];
    for (const it of page.items) {
      if (found.length >= 5) break;
      const t = await get(`/api/v1/trajectories/${it.id}`);
      const ok = checkable.every((c) => {
        const v = t.scenario.params[c.feature];
        if (v === undefined) return false;
        return c.op === "lt" || c.op === "<" ? v < c.value : c.op === "eq" || c.op === "==" ? v === c.value : v >= c.value;
      });
      if (ok) found.push(it.id);
    }
    ids = found;
    how = `stored trajectories whose scenario parameters satisfy the condition${unchecked ? ` (${unchecked} clause(s) on scene features not checked)` : ""}`;
  }
  if (!ids.length) return h("p", { class: "muted", id: "no-examples" }, `No example trajectory (${how}).`);
  return h("div", { id: "examples" }, h("p", { class: "muted" }, `Examples: ${how}.`),
    h("ul", { class: "grid3 example-list" }, ids.slice(0, 6).map((tid) => h("li", { class: "card" },
      h("a", { href: `#/trajectories/${tid}`, class: "example-link" }, h("img", { src: `/api/v1/trajectories/${tid}/image.svg`, alt: `trajectory ${short(tid)}`, class: "fan", loading: "lazy" }), `Trajectory ${short(tid)}: replay, fan chart`)))));
}

async function statement(root, app, id, sid) {
  const m = await getOrNull(`/api/v1/apps/${app}/competency-models/${encodeURIComponent(id)}`);
  if (m === null) return noModel(root, app, `Model ${short(id)} was not found.`);
  const stmts = await statementsOf(app, id, m);
  const st = stmts.find((x) => x.id === sid);
  if (!st) throw new Error(`statement ${sid} is not in model ${short(id)}`);
  // The summary's trees carry only an SVG link; the path is drawn from the full
  // document (…/export), which holds every node.
  let tree = (m.trees || []).find((t) => t.id === st.tree);
  const svgUrl = tree && tree.svg_url;
  if (!(tree && tree.tree)) {
    const doc = await getOrNull(`/api/v1/apps/${app}/competency-models/${encodeURIComponent(id)}/export`);
    tree = doc && (doc.trees || []).find((t) => t.id === st.tree);
  }
  const exBox = h("div", {}, h("p", {}, "Looking for example trajectories…"));
  fill(root, h("h1", {}, "Competency statement"),
    h("p", {}, h("a", { href: `#/competency/${app}/${encodeURIComponent(id)}` }, "← all statements")),
    section("Statement", h("p", { class: "statement-text" }, h("strong", {}, st.text)),
      dl([
        ["condition", (st.condition || []).length ? h("ul", {}, st.condition.map((c) => h("li", {}, c.text))) : "any scenario"],
        ["strategy", strategyName(st.strategy)],
        st.strategy && st.strategy.share !== null && st.strategy.share !== undefined ? ["share", `${pct(st.strategy.share)} (${pct(st.strategy.lo)}–${pct(st.strategy.hi)})`] : null,
        ["performance", perf(st.performance)],
        ["support", `n = ${st.n}, ${pct(st.imagined_share)} imagined`],
        ["tree / leaf", `${st.tree} / node ${st.leaf}`],
      ])),
    section("Tree path", tree && tree.tree ? treePath(tree.tree, st.leaf) : h("p", { class: "muted" }, `The model has no tree ${st.tree}.`),
      h("figure", { class: "table-wrap server-tree" },
        h("img", { id: "tree-svg-highlighted", src: `/api/v1/apps/${app}/competency-models/${encodeURIComponent(id)}/statements/${encodeURIComponent(st.id)}/tree.svg`,
          alt: `The server's drawing of tree ${st.tree} with the path from the root to node ${st.leaf} highlighted: thick dashed edges, thick borders and ▶ on the path's boxes, the leaf ringed` }),
        h("figcaption", {}, "The tree as the server draws it, the statement's path highlighted (thick dashed edges, ▶).")),
      svgUrl ? h("p", {}, h("a", { href: svgUrl, id: "tree-svg-link" }, "the whole tree without the highlight (SVG)")) : null),
    section("Example trajectories", exBox),
    h("p", {}, h("a", { href: `#/assess/${app}` }, "Assess a scenario against this model's application")));
  fill(exBox, await examples(app, id, st).catch((e) => h("p", { class: "error" }, describe(e))));
}

export async function render(root, args) {
  const [app, id, sid] = args;
  if (!app) return chooseApp(root);
  if (!id) return latest(root, app);
  if (!sid) return model(root, app, id);
  return statement(root, app, id, sid);
}
