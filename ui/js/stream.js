// A client of `WS /api/v1/stream` (protocol alpaca.stream.v1): subscribe to topics
// and receive their events. Reads need no token.
//
// When the connection drops (server restart, a load balancer moving us to another
// API node, a network blip) the client reconnects with a growing delay (1 s … 10 s)
// and subscribes again to every topic. For topics whose events carry `log_seq`
// (the cluster's event log: a queued run's trajectories, a worker's job progress)
// it resumes after the last one it saw, so the server replays what was missed
// (`"replay": true`) before live events continue; other topics simply continue.

/** One websocket connection with per-topic handlers, reconnecting when it drops. */
export class Stream {
  constructor({ onStatus } = {}) {
    this.handlers = new Map();
    this.lastLogSeq = new Map();
    this.onStatus = onStatus || (() => {});
    this.closed = false;
    this.nextId = 1;
    this.acks = new Map();
    this.retryMs = 1000;
    this.connect();
  }

  connect() {
    const scheme = location.protocol === "https:" ? "wss:" : "ws:";
    const ws = new WebSocket(scheme + "//" + location.host + "/api/v1/stream", ["alpaca.stream.v1"]);
    this.ws = ws;
    this.ready = new Promise((resolve, reject) => {
      ws.addEventListener("open", () => resolve());
      ws.addEventListener("error", () => reject(new Error("websocket error")));
    });
    // A failed reconnect is retried by the close handler; nobody awaits it.
    this.ready.catch(() => {});
    ws.addEventListener("open", () => {
      this.retryMs = 1000;
    });
    ws.addEventListener("message", (m) => this.dispatch(m.data));
    ws.addEventListener("close", (e) => {
      if (this.closed || ws !== this.ws) return;
      const wait = this.retryMs;
      this.retryMs = Math.min(this.retryMs * 2, 10000);
      this.onStatus({
        level: "warn",
        message: "stream closed (" + e.code + (e.reason ? ": " + e.reason : "") + "); reconnecting in " + wait / 1000 + " s",
      });
      setTimeout(() => this.reconnect(), wait);
    });
  }

  async reconnect() {
    if (this.closed) return;
    this.connect();
    try {
      await this.ready;
    } catch {
      return; // its close handler schedules the next try
    }
    for (const topic of this.handlers.keys()) {
      const msg = { op: "subscribe", topic };
      if (this.lastLogSeq.has(topic)) msg.after = this.lastLogSeq.get(topic);
      this.ws.send(JSON.stringify(msg));
    }
    this.onStatus({ level: "info", message: "stream reconnected" });
  }

  dispatch(raw) {
    let m;
    try {
      m = JSON.parse(raw);
    } catch {
      return;
    }
    if (m.id !== undefined && this.acks.has(m.id)) {
      this.acks.get(m.id)(m);
      this.acks.delete(m.id);
    }
    if (m.op === "event" || m.op === "lagged") {
      if (m.op === "event" && typeof m.log_seq === "number") this.lastLogSeq.set(m.topic, m.log_seq);
      const fn = this.handlers.get(m.topic);
      if (fn) fn(m);
    } else if (m.op === "error" || m.op === "status") {
      this.onStatus(m);
    }
  }

  /** Subscribes `handler(message)` to `topic`; resolves once the server confirmed. */
  async subscribe(topic, handler) {
    await this.ready;
    this.handlers.set(topic, handler);
    const id = this.nextId++;
    const ack = new Promise((resolve) => this.acks.set(id, resolve));
    this.ws.send(JSON.stringify({ op: "subscribe", topic, id }));
    const m = await ack;
    if (m.op === "error") throw new Error(m.message);
    return m;
  }

  close() {
    this.closed = true;
    try {
      this.ws.close(1000, "page left");
    } catch {
      /* already closed */
    }
  }
}
