#!/usr/bin/env python3
"""Browser tests of the operator dashboard (`/ui/`, `src/api/ui.rs`, `ui/`).

Starts the real server (`target/release/alpaca serve`, HTTPS with its self-signed
certificate, a temporary data directory, the repository's trained models), seeds it
over the API (a few Pusher episodes, one UAV episode, one live session), then drives
Debian's headless Chromium with Playwright through every page and checks:

- each page loads with no console error, no uncaught exception, no failed request
  (except the documented 404s of routes this server may not have yet: competency
  models and V&V runs, whose pages then say so), and no request to another origin;
- the key elements of each page are present;
- a live session's charts fill as its events arrive (the Surprise Index series grows
  while it runs, and ends with one point per observation and the actual outcome);
- a simulated live session can be started from the page (token dialog included);
- the drill-down from the list reaches a trajectory (picture, replay slider, fan
  chart) and its "assess this scenario" form answers with GOA and statements; with a
  competency model on the server, statement → tree path → example trajectory;
- keyboard navigation works and the pages fit 1280×800 and a narrow window.

Screenshots go to target/ui-screenshots/. Run through `scripts/test-ui.sh` (which
installs chromium and playwright first) or `make test-ui`. Exit status 0 = all
checks passed; 1 = a check failed (each printed as FAIL with its reason).
"""

import json
import os
import re
import shutil
import socket
import ssl
import subprocess
import sys
import tempfile
import time
import traceback
import urllib.error
import urllib.request
from pathlib import Path

from playwright.sync_api import sync_playwright

ROOT = Path(__file__).resolve().parents[2]
TARGET = Path(os.environ.get("CARGO_TARGET_DIR", ROOT / "target"))
BIN = Path(os.environ.get("ALPACA_BIN", TARGET / "release" / "alpaca"))
SHOTS = TARGET / "ui-screenshots"
CHROMIUM = os.environ.get("ALPACA_CHROMIUM", "/usr/bin/chromium")
TOKEN = "ui-test-token-0123456789"
# Routes other issues add; until a server has them, their pages must say so.
MAY_BE_MISSING = [
    re.compile(r"/api/v1/apps/[^/]+/competency-models(\?|$)"),
    re.compile(r"/api/v1/runs(\?|$)"),
    # Probed for a leaf's example trajectories; without it the page picks them itself.
    re.compile(r"/api/v1/apps/[^/]+/competency-models/[^/]+/statements/[^/]+/trajectories(\?|$)"),
]
CTX = ssl.create_default_context()
CTX.check_hostname = False
CTX.verify_mode = ssl.CERT_NONE

results = []


def check(name, fn):
    t0 = time.monotonic()
    try:
        fn()
        results.append((name, True, ""))
        print(f"PASS {name} ({time.monotonic() - t0:.1f} s)", flush=True)
    except Exception as e:  # noqa: BLE001 - every failure is reported
        results.append((name, False, str(e)))
        print(f"FAIL {name}: {e}", flush=True)
        traceback.print_exc()


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Api:
    def __init__(self, base):
        self.base = base

    def call(self, method, path, body=None, token=TOKEN, timeout=120):
        data = json.dumps(body).encode() if body is not None else None
        req = urllib.request.Request(self.base + path, data=data, method=method)
        req.add_header("Accept", "application/json")
        if data is not None:
            req.add_header("Content-Type", "application/json")
        if token:
            req.add_header("Authorization", "Bearer " + token)
        try:
            with urllib.request.urlopen(req, context=CTX, timeout=timeout) as r:
                return r.status, json.loads(r.read() or b"null")
        except urllib.error.HTTPError as e:
            return e.code, json.loads(e.read() or b"null")

    def get(self, path):
        return self.call("GET", path, token=None)

    def text(self, path):
        with urllib.request.urlopen(self.base + path, context=CTX, timeout=60) as r:
            return r.status, r.read().decode()

    def post(self, path, body):
        return self.call("POST", path, body)


def start_server(data_dir):
    port = free_port()
    env = dict(os.environ)
    env.update({
        "ALPACA__DATA_DIR": str(data_dir),
        "ALPACA__AUTH__TOKENS": TOKEN,
        "ALPACA__MODELS__DIR": str(ROOT / "models"),
        "ALPACA__LOG__LEVEL": "warn",
        "ALPACA__JOBS__MAX_CONCURRENT": "1",
    })
    log = open(data_dir / "server.log", "w")
    proc = subprocess.Popen([str(BIN), "serve", "--host", "127.0.0.1", "--port", str(port)],
                            cwd=data_dir, env=env, stdout=log, stderr=subprocess.STDOUT)
    base = f"https://127.0.0.1:{port}"
    api = Api(base)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError("the server exited: " + (data_dir / "server.log").read_text()[-2000:])
        try:
            st, _ = api.get("/readyz")
            if st == 200:
                return proc, api
        except (urllib.error.URLError, ConnectionError, OSError):
            pass
        time.sleep(0.2)
    proc.kill()
    raise RuntimeError("the server did not become ready in 60 s")


def seed(api):
    st, r = api.post("/api/v1/apps/pusher/episodes", {"episodes": 6, "seed": 20261218})
    assert st == 201, (st, r)
    pusher = r["ids"]
    st, r = api.post("/api/v1/apps/uav/episodes", {"episodes": 1, "seed": 7})
    assert st == 201, (st, r)
    return {"pusher": pusher, "uav": r["ids"], "scenario": api.get(f"/api/v1/trajectories/{pusher[0]}")[1]["scenario"]}


class Watcher:
    """Collects what would make a page fail: console errors, exceptions, failed or foreign requests."""

    def __init__(self, page, base):
        self.base = base
        self.errors = []
        page.on("console", self.on_console)
        page.on("pageerror", lambda e: self.errors.append(f"uncaught exception: {e}"))
        page.on("response", self.on_response)
        page.on("request", self.on_request)
        page.on("requestfailed", lambda r: self.errors.append(f"request failed: {r.url} {r.failure}")
                if not r.url.endswith("/api/v1/stream") else None)

    def allowed(self, url):
        path = url[len(self.base):] if url.startswith(self.base) else url
        return any(p.search(path) for p in MAY_BE_MISSING)

    def on_console(self, m):
        if m.type != "error":
            return
        url = (m.location or {}).get("url", "")
        if m.text.startswith("Failed to load resource") and self.allowed(url):
            return
        self.errors.append(f"console error: {m.text} ({url})")

    def on_response(self, r):
        if r.status >= 400 and not (r.status == 404 and self.allowed(r.url)):
            self.errors.append(f"HTTP {r.status} for {r.request.method} {r.url}")

    def on_request(self, r):
        if not (r.url.startswith(self.base) or r.url.startswith(self.base.replace("https", "wss"))
                or r.url.startswith("data:")):
            self.errors.append(f"request to another origin: {r.url}")

    def take(self):
        e, self.errors = self.errors, []
        return e


def main():
    if not BIN.exists():
        print(f"FAIL: {BIN} is missing (cargo build --release --locked --bin alpaca)")
        return 1
    if not Path(CHROMIUM).exists():
        print(f"FAIL: {CHROMIUM} is missing (scripts/setup-ui-tests.sh installs it)")
        return 1
    if SHOTS.exists():
        shutil.rmtree(SHOTS)
    SHOTS.mkdir(parents=True)
    t_start = time.monotonic()
    data_dir = Path(tempfile.mkdtemp(prefix="alpaca-ui-"))
    proc, api = start_server(data_dir)
    try:
        seeded = seed(api)
        print(f"server {api.base}, seeded {len(seeded['pusher'])} pusher + {len(seeded['uav'])} uav episodes", flush=True)
        has_comp = api.get("/api/v1/apps/pusher/competency-models")[0] != 404
        has_runs = api.get("/api/v1/runs")[0] != 404
        first_run = None
        if has_runs:
            st, r = api.post("/api/v1/runs", {"app": "pusher", "mode": "condition", "conditions": ["small_ball"],
                                              "episodes": 4, "seed": 5, "assess": {"samples": 8}})
            assert st == 202, (st, r)
            first_run = r["id"]
            deadline = time.monotonic() + 60
            while api.get(f"/api/v1/runs/{first_run}")[1]["status"] in ("queued", "running"):
                assert time.monotonic() < deadline, "the seeded run did not finish in 60 s"
                time.sleep(0.3)
            assert api.get(f"/api/v1/runs/{first_run}")[1]["status"] == "succeeded"
        if has_comp:
            # A small competency model of what is stored (no strategy search, to stay fast).
            # Not honest: the seeded 10 trajectories would be halved below the trees' minimum.
            st, r = api.post("/api/v1/apps/pusher/competency-models", {
                "strategies": False, "honest": False, "min_n": 4, "min_leaf": 4, "max_depth": 2, "limit": 200})
            assert st == 202, (st, r)
            job = r.get("job_id") or r.get("id")
            deadline = time.monotonic() + 90
            while True:
                j = api.get(f"/api/v1/jobs/{job}")[1]
                if j["status"] not in ("queued", "running"):
                    break
                assert time.monotonic() < deadline, "the competency model build did not finish in 90 s"
                time.sleep(0.5)
            assert j["status"] == "succeeded", j
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
            ctx = browser.new_context(ignore_https_errors=True, viewport={"width": 1280, "height": 800})
            ctx.set_default_timeout(20000)
            page = ctx.new_page()
            w = Watcher(page, api.base)
            base = api.base + "/ui/"

            def clean(what):
                errs = w.take()
                assert not errs, f"{what}: " + "; ".join(errs)

            def shot(name, full=True):
                page.screenshot(path=str(SHOTS / name), full_page=full)

            def wait_js(expr, timeout=20):
                # page.wait_for_function evaluates a string, which the dashboard's CSP
                # (no unsafe-eval) refuses: poll with evaluate instead.
                deadline = time.monotonic() + timeout
                while not page.evaluate(expr):
                    if time.monotonic() > deadline:
                        raise AssertionError(f"timed out after {timeout} s waiting for {expr}")
                    page.wait_for_timeout(100)

            def goto(hash_):
                page.goto(base + hash_)
                page.wait_for_selector("#view :is(h1)")
                wait_js("!document.querySelector('#view .loading')")

            def apps_page():
                r = page.goto(api.base + "/")
                assert page.url.endswith("/ui/") or "/ui/" in page.url, page.url
                csp = r.all_headers().get("content-security-policy", "") if r else ""
                assert "default-src 'self'" in csp, csp
                goto("#/apps")
                page.wait_for_selector(".app-card[data-app=pusher] .wm-version")
                page.wait_for_selector(".app-card[data-app=uav] .wm-version")
                assert page.locator(".app-card").count() >= 2
                assert page.locator(".app-card[data-app=pusher] svg.chart").count() >= 1, "training curve"
                assert page.locator(".app-card[data-app=pusher] .no-competency").count() == (0 if has_comp else 1)
                assert page.get_attribute("#nav a[data-page=apps]", "aria-current") == "page"
                # the world model's reliability diagram, from its stored calibration bins
                wm = api.get("/api/v1/apps/pusher/world-models")[1]
                maps = [c for v in ("stochastic", "deterministic") for c in ((wm.get(v) or {}).get("calibration") or [])
                        if c.get("reliability_raw")]
                figs = page.locator(".app-card[data-app=pusher] figure.reliability")
                assert figs.count() == len(maps) >= 1, f"{figs.count()} diagrams for {len(maps)} calibration maps"
                fig = figs.first
                assert fig.locator("svg.chart").count() == 1
                assert "held-out scenarios" in fig.inner_text()
                nonempty = sum(1 for b in maps[0]["reliability_raw"] if b["count"] > 0)
                d = fig.locator("path.line").nth(1).get_attribute("d")
                assert d.count("L") + 1 == nonempty, (d, nonempty)
                shot("01-apps.png")
                fig.screenshot(path=str(SHOTS / "16-apps-reliability.png"))
                clean("apps page")

            def keyboard():
                goto("#/apps")
                page.reload()
                page.wait_for_selector(".app-card")
                page.keyboard.press("Tab")
                assert page.evaluate("document.activeElement.className") == "skip"
                for _ in range(4):  # brand, Apps, Live, Trajectories
                    page.keyboard.press("Tab")
                assert page.evaluate("document.activeElement.textContent") == "Trajectories"
                page.keyboard.press("Enter")
                page.wait_for_selector("#traj-list table")
                assert page.url.endswith("#/trajectories")
                clean("keyboard navigation")

            def trajectories_drilldown():
                goto("#/trajectories?app=pusher")
                page.wait_for_selector("#traj-list table")
                n = page.locator("a.traj-link").count()
                stored = len(api.get("/api/v1/trajectories?app=pusher&limit=25")[1]["items"])
                assert n == stored >= len(seeded["pusher"]), f"{n} rows for {stored} stored pusher trajectories"
                shot("02-trajectories.png")
                page.locator("a.traj-link").first.click()
                page.wait_for_selector("#traj-image")
                wait_js("document.querySelector('#traj-image').naturalWidth > 0")
                # the replay slider moves the replayed step
                page.fill("#replay-t", "0")
                page.dispatch_event("#replay-t", "input")
                assert page.inner_text("#replay-t-value").startswith("t = 0 "), page.inner_text("#replay-t-value")
                page.eval_on_selector("#replay-t", "e => { e.value = 5; e.dispatchEvent(new Event('input')); }")
                assert page.inner_text("#replay-t-value").startswith("t = 5 ")
                # the picture follows the slider: the server draws the arm at step 5
                wait_js("document.querySelector('#traj-image').dataset.step === '5'")
                wait_js("document.querySelector('#traj-image').complete && document.querySelector('#traj-image').naturalWidth > 0")
                src = page.get_attribute("#traj-image", "src")
                assert src.endswith("/steps/5/image.svg"), src
                tid = src.split("/trajectories/")[1].split("/")[0]
                at5, full = api.text(src)[1], api.text(f"/api/v1/trajectories/{tid}/image.svg")[1]
                assert at5 != full and "replay: step 5 of" in at5, "the step-5 picture is the episode cut at 5"
                shot("03-trajectory.png")
                clean("trajectory viewer")

            def token_dialog_and_fan():
                # the first action asks for the token once; it is kept in sessionStorage
                page.click("#fan-button")
                page.wait_for_selector("#token-dialog[open]")
                shot("04-token-dialog.png", full=False)
                page.fill("#token-input", TOKEN)
                page.click("#token-ok")
                page.wait_for_selector("#fan-box img.fan")
                wait_js("document.querySelector('#fan-box img.fan').naturalWidth > 0", 60)
                assert page.evaluate("sessionStorage.getItem('alpaca.token')") == TOKEN
                assert page.evaluate("localStorage.length") == 0
                assert page.inner_text("#token-state") == "token set"
                shot("05-trajectory-fan-chart.png")
                clean("fan chart")

            def assess():
                page.click("#assess-link")
                page.wait_for_selector("#assess-params input")
                assert page.locator("#assess-params input").count() == len(seeded["scenario"]["params"])
                page.fill("#assess-samples", "40")
                page.fill("input[name=threshold-time_to_goal]", "5")
                page.click("#assess-submit")
                page.wait_for_selector("#assess-result", timeout=60000)
                assert page.locator("#assess-result tbody tr").count() == 2, "two outcomes assessed"
                assert page.locator("#assess-statements li").count() >= 2
                txt = page.inner_text("#assess-statements")
                assert "confident" in txt, txt
                wait_js("document.querySelector('#assess-result img.fan').naturalWidth > 0")
                shot("06-assess.png")
                clean("assess form")
                # a bad value is answered with the field named, on the page
                # (the input's own min stops the browser first; without it the server answers)
                page.fill("#assess-samples", "1")
                page.eval_on_selector("#assess-samples", "e => e.removeAttribute('min')")
                page.click("#assess-submit")
                page.wait_for_selector("#assess-out .error")
                assert "samples" in page.inner_text("#assess-out .error")
                errs = [e for e in w.take() if not ("/assessments" in e and ("HTTP 422" in e or "status of 422" in e))]
                assert not errs, errs

            def live_fills():
                st, r = api.post("/api/v1/apps/pusher/live", {
                    "scenario": seeded["scenario"], "speed": 1, "wait_for_subscriber_secs": 30,
                    "outcomes": [{"metric": "success"}, {"metric": "time_to_goal", "threshold": 5}],
                    "monitor": {"samples": 16, "trigger": {"kind": "surprise", "delta": 0.05}}})
                assert st == 201, (st, r)
                sid = r["id"]
                goto(f"#/live/pusher/{sid}")
                page.wait_for_selector(".si-chart svg")
                counts = []
                deadline = time.monotonic() + 60
                while time.monotonic() < deadline:
                    # The status first: the card is redrawn whole on every event, so a
                    # count read after "ended" is the final one (read the other way
                    # round, the last observation and the end can land in between).
                    ended = page.inner_text("#live-status") == "ended"
                    c = int(page.inner_text("#live-count"))
                    counts.append(c)
                    if ended:
                        break
                    if len(counts) == 8:
                        shot("07-live-running.png")
                    page.wait_for_timeout(250)
                assert page.inner_text("#live-status") == "ended", "the session did not end in 60 s"
                grew = [c for c in counts if 0 < c < counts[-1]]
                assert grew, f"the chart never showed a partial episode: {counts[:20]}…"
                page.wait_for_selector("#live-end")
                final = api.get(f"/api/v1/apps/pusher/live/{sid}")[1]
                assert counts[-1] == final["observations"], (counts[-1], final["observations"])
                # one SI point per observation: the SI path has as many vertices
                d = page.get_attribute(".si-chart path.line", "d")
                assert d.count("L") + 1 == final["observations"], (d.count("L") + 1, final["observations"])
                assert page.locator(".goa-chart").count() == 2
                assert page.locator(".goa-chart svg.chart path.mk.ok, .goa-chart svg.chart path.mk.bad").count() == 2, "one actual-outcome star per outcome"
                assert page.locator(".si-chart svg.chart line.ref").count() == 1, "the δ line"
                assert "δ = 0.05" in page.inner_text(".si-chart"), "δ labelled"
                assert f"{final['triggers']}" == page.inner_text("#live-triggers")
                shot("08-live-ended.png")
                tid = final["end"]["trajectory_id"]
                assert page.get_attribute("#live-trajectory", "href") == f"#/trajectories/{tid}"
                clean("live view")

            def live_joined_mid_session():
                # A session already running when the page opens: the page reads the
                # stored history, then follows the stream, and ends with every step.
                st, r = api.post("/api/v1/apps/pusher/live", {
                    "scenario": seeded["scenario"], "speed": 1, "wait_for_subscriber_secs": 0,
                    "outcomes": [{"metric": "success"}],
                    "monitor": {"samples": 16, "trigger": {"kind": "surprise", "delta": 0.05}}})
                assert st == 201, (st, r)
                sid = r["id"]
                deadline = time.monotonic() + 30
                before = 0
                while before < 15:
                    assert time.monotonic() < deadline, f"only {before} observations stored in 30 s"
                    time.sleep(0.2)
                    before = len(api.get(f"/api/v1/apps/pusher/live/{sid}/events?kind=observation&limit=1000")[1]["items"])
                goto(f"#/live/pusher/{sid}")
                wait_js("document.querySelector('#live-view') && document.querySelector('#live-view').dataset.loaded === '1'")
                first = int(page.inner_text("#live-count"))
                assert first >= before, f"the page showed {first} steps on arrival, {before} were stored"
                assert "from the stored history" in page.inner_text("#live-events")
                shot("17-live-joined.png")
                wait_js("document.querySelector('#live-status').textContent === 'ended'", 60)
                final = api.get(f"/api/v1/apps/pusher/live/{sid}")[1]
                page.wait_for_selector("#live-end")
                assert int(page.inner_text("#live-count")) == final["observations"]
                d = page.get_attribute(".si-chart path.line", "d")
                assert d.count("L") + 1 == final["observations"], "one SI point per step, none missed at the join"
                hist, streamed = [int(x) for x in re.findall(r"\d+", page.inner_text("#live-events"))[:2]]
                assert hist > 0 and streamed > 0, page.inner_text("#live-events")
                events = len(api.get(f"/api/v1/apps/pusher/live/{sid}/events?limit=1000")[1]["items"])
                assert hist + streamed == events, (hist, streamed, events)
                assert page.locator(".goa-chart svg.chart path.mk.ok, .goa-chart svg.chart path.mk.bad").count() == 1
                clean("live session joined mid-way")
                # an ended session opened later: all of it from the history
                goto("#/apps")
                goto(f"#/live/pusher/{sid}")
                wait_js("document.querySelector('#live-view') && document.querySelector('#live-view').dataset.loaded === '1'")
                assert int(page.inner_text("#live-count")) == final["observations"]
                assert page.inner_text("#live-events").startswith(f"{events} from the stored history, 0 streamed")
                shot("18-live-history.png")
                clean("ended live session from its history")

            def live_from_page():
                goto("#/live?app=pusher&speed=0&samples=8")
                page.wait_for_selector("a.live-session-link")
                listed = api.get("/api/v1/apps/pusher/live?limit=20")[1]["items"]
                assert page.locator("a.live-session-link").count() == len(listed) >= 2
                assert page.get_attribute("a.live-session-link >> nth=0", "href") == f"#/live/pusher/{listed[0]['id']}"
                shot("09-live-form.png")
                page.select_option("#live-source", "sample")
                page.click("#live-start")  # the token is already in sessionStorage
                page.wait_for_url(re.compile(r"#/live/pusher/[0-9a-f-]+$"), timeout=30000)
                wait_js("document.querySelector('#live-status') && document.querySelector('#live-status').textContent === 'ended'", 60)
                assert int(page.inner_text("#live-count")) > 0
                clean("live session started from the page")

            def competency():
                goto("#/competency/pusher")
                if not has_comp:
                    page.wait_for_selector("#no-competency")
                    assert "No competency model yet" in page.inner_text("#no-competency")
                    shot("10-competency-none.png")
                    clean("competency page without a model route")
                    return
                st, lst = api.get("/api/v1/apps/pusher/competency-models")
                if not (lst if isinstance(lst, list) else lst.get("items", [])):
                    page.wait_for_selector("#no-competency")
                    shot("10-competency-none.png")
                    clean("competency page without a model")
                    return
                page.wait_for_selector("a.statement-link")
                shot("10-competency.png")
                # filters narrow the list
                total = page.locator("a.statement-link").count()
                page.fill("#cf-min-n", "100000")
                page.wait_for_selector("#statement-groups .empty")
                page.fill("#cf-min-n", "0")
                assert page.locator("a.statement-link").count() == total
                # statement → tree path → an example trajectory of its leaf
                page.locator("a.statement-link").first.click()
                page.wait_for_selector(".tree-svg")
                assert page.locator(".tree-node.on-path").count() >= 1
                page.wait_for_selector("#examples, #no-examples")
                # the server's tree with the statement's path highlighted
                wait_js("document.querySelector('#tree-svg-highlighted').complete && document.querySelector('#tree-svg-highlighted').naturalWidth > 0")
                svg = api.text(page.get_attribute("#tree-svg-highlighted", "src"))[1]
                assert 'class="path"' in svg and "the path from the root to node" in svg
                assert "fall in this leaf" in page.inner_text("#examples"), page.inner_text("#examples")
                assert page.evaluate("getComputedStyle(document.querySelector('ul.example-list')).listStyleType") == "none"
                shot("11-competency-statement.png")
                assert page.locator("a.example-link").count() >= 1, page.inner_text("#no-examples")
                page.locator("a.example-link").first.click()
                page.wait_for_selector("#traj-image")
                # replay the example: the picture moves with the slider
                page.eval_on_selector("#replay-t", "e => { e.value = 3; e.dispatchEvent(new Event('input')); }")
                wait_js("document.querySelector('#traj-image').dataset.step === '3'")
                wait_js("document.querySelector('#traj-image').complete && document.querySelector('#traj-image').naturalWidth > 0")
                assert page.get_attribute("#traj-image", "src").endswith("/steps/3/image.svg")
                shot("19-competency-example-replay.png")
                clean("competency drill-down")

            def runs():
                goto("#/runs")
                if not has_runs:
                    page.wait_for_selector("#no-runs")
                    assert "No V&V run" in page.inner_text("#no-runs")
                    shot("12-runs-none.png")
                    clean("runs page without a runs route")
                    return
                page.wait_for_selector("a.run-link")
                assert page.locator("a.run-link").count() == 1
                shot("12-runs.png")
                # a run started now: its page follows it to the end over the stream
                st, r = api.post("/api/v1/runs", {"app": "pusher", "mode": "condition", "conditions": ["small_ball", "large_ball"],
                                                  "episodes": 6, "seed": 9, "assess": {"samples": 8}, "metrics_every": 2})
                assert st == 202, (st, r)
                goto(f"#/runs/{r['id']}")
                page.wait_for_selector("#run-status")
                seen = set()
                deadline = time.monotonic() + 60
                while time.monotonic() < deadline:
                    seen.add(page.inner_text("#run-status"))
                    if "succeeded" in seen:
                        break
                    page.wait_for_timeout(200)
                assert "succeeded" in seen, f"statuses seen: {seen}"
                print(f"  run statuses seen on its page: {sorted(seen)}", flush=True)
                page.wait_for_selector("text=12 of 12 finished")
                page.wait_for_selector("#run-report svg.chart")
                wait_js("document.querySelector('#run-report dd') && document.querySelector('#run-report dd').textContent === '12'")
                assert page.locator("#run-trajectories tbody tr").count() == 12
                shot("13-run.png")
                # the first run's report, then its trajectories → one trajectory
                goto(f"#/runs/{first_run}")
                page.wait_for_selector("#run-report svg.chart")
                assert "fidelity (1 − Brier)" in page.inner_text("#run-report")
                page.locator("#run-trajectories a[href^='#/trajectories/']").first.click()
                page.wait_for_selector("#traj-image")
                clean("runs pages")

            def narrow():
                page.set_viewport_size({"width": 390, "height": 844})
                for hash_, name in [("#/apps", "14-narrow-apps.png"), ("#/live?app=uav", "15-narrow-live-form.png")]:
                    goto(hash_)
                    if hash_ == "#/apps":
                        page.wait_for_selector(".app-card[data-app=uav] .wm-version")
                    over = page.evaluate("document.documentElement.scrollWidth - document.documentElement.clientWidth")
                    assert over <= 1, f"{hash_} scrolls sideways by {over}px at 390 px wide"
                    shot(name)
                page.set_viewport_size({"width": 1280, "height": 800})
                clean("narrow window")

            for name, fn in [("apps overview", apps_page), ("keyboard navigation", keyboard),
                             ("trajectories drill-down", trajectories_drilldown),
                             ("token dialog and fan chart", token_dialog_and_fan),
                             ("assess this scenario", assess), ("live chart fills", live_fills),
                             ("live session joined mid-way", live_joined_mid_session),
                             ("live session from the page", live_from_page),
                             ("competency", competency), ("V&V runs", runs), ("narrow window", narrow)]:
                check(name, fn)
            browser.close()
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
        if all(ok for _, ok, _ in results):
            shutil.rmtree(data_dir, ignore_errors=True)
        else:
            print(f"server log kept in {data_dir}/server.log")
    failed = [n for n, ok, _ in results if not ok]
    print(f"ui tests: {len(results) - len(failed)} passed, {len(failed)} failed in {time.monotonic() - t_start:.1f} s; screenshots in {SHOTS}")
    for f in sorted(SHOTS.iterdir()):
        print("  " + str(f.relative_to(ROOT)) if f.is_relative_to(ROOT) else "  " + str(f))
    return 1 if failed or not results else 0


if __name__ == "__main__":
    sys.exit(main())
