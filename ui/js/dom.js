// Small DOM helpers: element builders (HTML and SVG), formatting, tables.

const SVG_NS = "http://www.w3.org/2000/svg";

function put(el, attrs, children) {
  for (const [k, v] of Object.entries(attrs || {})) {
    if (v === undefined || v === null || v === false) continue;
    if (k === "on") {
      for (const [ev, fn] of Object.entries(v)) el.addEventListener(ev, fn);
    } else if (k === "text") {
      el.textContent = String(v);
    } else if (k === "dataset") {
      Object.assign(el.dataset, v);
    } else if (v === true) {
      el.setAttribute(k, "");
    } else {
      el.setAttribute(k, String(v));
    }
  }
  for (const c of children.flat(Infinity)) {
    if (c === undefined || c === null || c === false) continue;
    el.append(c instanceof Node ? c : document.createTextNode(String(c)));
  }
  return el;
}

/** An HTML element: h("p", {class: "x"}, "text", child…). */
export function h(tag, attrs, ...children) {
  return put(document.createElement(tag), attrs, children);
}

/** An SVG element. */
export function s(tag, attrs, ...children) {
  return put(document.createElementNS(SVG_NS, tag), attrs, children);
}

/** Replaces the children of `el`. */
export function fill(el, ...children) {
  el.replaceChildren();
  return put(el, {}, children);
}

/** A number with `d` decimals, "–" when missing. */
export function num(x, d = 2) {
  if (x === null || x === undefined || Number.isNaN(x)) return "–";
  if (typeof x !== "number") return String(x);
  return x.toFixed(d);
}

/** A probability as a percentage. */
export function pct(x, d = 0) {
  if (x === null || x === undefined) return "–";
  return (100 * x).toFixed(d) + "%";
}

/** A short id (first 8 characters). */
export function short(id) {
  return id ? String(id).slice(0, 8) : "–";
}

/** A table from column specs [{label, cell(row) → node|string}] and rows. */
export function table(columns, rows, { caption, empty = "Nothing yet.", rowAttrs } = {}) {
  if (!rows.length) return h("p", { class: "empty" }, empty);
  return h("div", { class: "table-wrap" },
    h("table", {},
      caption ? h("caption", {}, caption) : null,
      h("thead", {}, h("tr", {}, columns.map((c) => h("th", { scope: "col" }, c.label)))),
      h("tbody", {}, rows.map((r) =>
        h("tr", rowAttrs ? rowAttrs(r) : {}, columns.map((c, i) =>
          i === 0 ? h("th", { scope: "row" }, c.cell(r)) : h("td", {}, c.cell(r))))))));
}

/** A labelled value list. */
export function dl(pairs) {
  return h("dl", { class: "kv" }, pairs.filter(Boolean).map(([k, v]) => [h("dt", {}, k), h("dd", {}, v)]));
}

/** A GOA label ("very_bad" …) as a badge with its words (not colour alone). */
export function goaBadge(label) {
  const l = String(label || "unknown");
  return h("span", { class: "badge goa-" + l.replace(/[^a-z_]/g, "") }, l.replace(/_/g, " "));
}

/** A yes/no verdict badge with a symbol and a word. */
export function verdict(ok, yes = "yes", no = "no") {
  if (ok === null || ok === undefined) return h("span", { class: "badge" }, "– n/a");
  return ok ? h("span", { class: "badge ok" }, "✓ " + yes) : h("span", { class: "badge bad" }, "✗ " + no);
}

/** A section with a heading. */
export function section(title, ...children) {
  return h("section", { class: "card" }, h("h2", {}, title), children);
}
