// A client of `WS /api/v1/stream` (protocol alpaca.stream.v1): subscribe to topics
// and receive their events. Reads need no token.

/** One websocket connection with per-topic handlers. */
export class Stream {
  constructor({ onStatus } = {}) {
    this.handlers = new Map();
    this.onStatus = onStatus || (() => {});
    this.closed = false;
    this.nextId = 1;
    const scheme = location.protocol === "https:" ? "wss:" : "ws:";
    this.ws = new WebSocket(scheme + "//" + location.host + "/api/v1/stream", ["alpaca.stream.v1"]);
    this.ready = new Promise((resolve, reject) => {
      this.ws.addEventListener("open", () => resolve());
      this.ws.addEventListener("error", () => reject(new Error("websocket error")));
    });
    this.ws.addEventListener("message", (m) => this.dispatch(m.data));
    this.ws.addEventListener("close", (e) => {
      if (!this.closed) this.onStatus({ level: "warn", message: "stream closed (" + e.code + (e.reason ? ": " + e.reason : "") + ")" });
    });
    this.acks = new Map();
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
