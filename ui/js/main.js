// The dashboard's entry: a hash router (#/page/arg…), the token control, the notice
// area. Each page module exports `render(root, args)` and may return a cleanup
// function, called when the operator navigates away.

import { askToken, setToken, token } from "./api.js";
import { h, fill } from "./dom.js";
import * as apps from "./pages/apps.js";
import * as live from "./pages/live.js";
import * as trajectories from "./pages/trajectories.js";
import * as assess from "./pages/assess.js";
import * as competency from "./pages/competency.js";
import * as runs from "./pages/runs.js";

const PAGES = { apps, live, trajectories, assess, competency, runs };
const TITLES = {
  apps: "Applications", live: "Live ET-GOA", trajectories: "Trajectories", assess: "Assess a scenario",
  competency: "Competency", runs: "V&V runs",
};

let cleanup = null;
let generation = 0;

/** Shows a message in the notice area (role=status). */
export function notice(text, level = "info") {
  const el = document.getElementById("notice");
  fill(el, text ? h("p", { class: "notice " + level }, level === "error" ? "Error: " : "", text) : null);
}

function parse() {
  const raw = location.hash.replace(/^#\/?/, "");
  const [path, query] = raw.split("?");
  const parts = path.split("/").filter(Boolean).map(decodeURIComponent);
  return { page: parts[0] || "apps", args: parts.slice(1), query: new URLSearchParams(query || "") };
}

async function route() {
  const { page, args, query } = parse();
  const my = ++generation;
  if (cleanup) {
    try { cleanup(); } catch (e) { console.warn("cleanup", e); }
    cleanup = null;
  }
  notice("");
  const mod = PAGES[page];
  for (const a of document.querySelectorAll("#nav a")) {
    if (a.dataset.page === page) a.setAttribute("aria-current", "page");
    else a.removeAttribute("aria-current");
  }
  const root = document.getElementById("view");
  if (!mod) {
    fill(root, h("h1", {}, "Not found"), h("p", {}, "No page ", h("code", {}, page), ". ", h("a", { href: "#/apps" }, "Applications")));
    return;
  }
  document.title = (TITLES[page] || page) + " — alpaca";
  fill(root, h("p", { class: "loading" }, "Loading…"));
  try {
    const c = await mod.render(root, args, query, { isCurrent: () => my === generation, notice });
    if (my === generation) cleanup = typeof c === "function" ? c : null;
    else if (typeof c === "function") c();
  } catch (e) {
    if (my !== generation) return;
    fill(root, h("h1", {}, TITLES[page] || page), h("p", { class: "error", role: "alert" }, "This page could not load: ", String(e.message || e)));
    console.warn(e);
  }
  // After a navigation (not the first load) move focus to the new content, as a
  // screen reader expects; the skip link stays the first stop on a fresh load.
  if (my === generation && my > 1 && document.activeElement === document.body) root.focus({ preventScroll: true });
}

function showToken() {
  const el = document.getElementById("token-state");
  const b = document.getElementById("token-button");
  if (token()) {
    el.textContent = "token set";
    b.textContent = "Change token";
  } else {
    el.textContent = "read-only";
    b.textContent = "Set token";
  }
}

document.getElementById("token-button").addEventListener("click", () => askToken());
document.getElementById("token-forget").addEventListener("click", () => {
  setToken(null);
  document.getElementById("token-dialog").close();
});
document.addEventListener("alpaca:token", showToken);
window.addEventListener("hashchange", route);
showToken();
route();
