// The HTTP client of the dashboard: reads without a token, writes with the bearer
// token the operator gives once (kept in sessionStorage only, never localStorage).

const KEY = "alpaca.token";

/** An error answer of the API (`{"error":{"code","message","details"}}`). */
export class ApiError extends Error {
  constructor(status, code, message, details) {
    super(message);
    this.status = status;
    this.code = code;
    this.details = details;
  }
}

export function token() {
  return sessionStorage.getItem(KEY);
}

export function setToken(t) {
  if (t) sessionStorage.setItem(KEY, t);
  else sessionStorage.removeItem(KEY);
  document.dispatchEvent(new CustomEvent("alpaca:token"));
}

let pending = null;

/** Opens the token dialog; resolves with the token, or null when cancelled. */
export function askToken(reason) {
  if (pending) return pending;
  const dlg = document.getElementById("token-dialog");
  const input = document.getElementById("token-input");
  const err = document.getElementById("token-error");
  err.textContent = reason || "";
  input.value = "";
  pending = new Promise((resolve) => {
    const done = (value) => {
      form.removeEventListener("submit", onSubmit);
      cancel.removeEventListener("click", onCancel);
      dlg.removeEventListener("cancel", onCancel);
      if (dlg.open) dlg.close();
      pending = null;
      resolve(value);
    };
    const form = document.getElementById("token-form");
    const cancel = document.getElementById("token-cancel");
    const onSubmit = (e) => {
      e.preventDefault();
      const v = input.value.trim();
      if (v.length < 8) {
        err.textContent = "A token has at least 8 characters.";
        return;
      }
      setToken(v);
      done(v);
    };
    const onCancel = (e) => {
      e.preventDefault();
      done(null);
    };
    form.addEventListener("submit", onSubmit);
    cancel.addEventListener("click", onCancel);
    dlg.addEventListener("cancel", onCancel);
    dlg.showModal();
    input.focus();
  });
  return pending;
}

async function request(method, path, body, auth) {
  const headers = { Accept: "application/json" };
  if (body !== undefined) headers["Content-Type"] = "application/json";
  if (auth) headers.Authorization = "Bearer " + auth;
  const r = await fetch(path, {
    method,
    headers,
    body: body === undefined ? undefined : JSON.stringify(body),
  });
  const text = await r.text();
  let json = null;
  try {
    json = text ? JSON.parse(text) : null;
  } catch {
    json = null;
  }
  if (!r.ok) {
    const e = (json && json.error) || {};
    throw new ApiError(r.status, e.code || "http_" + r.status, e.message || text || r.statusText, e.details);
  }
  return json;
}

/** GET a JSON resource (no token). */
export function get(path) {
  return request("GET", path);
}

/** GET that answers null on 404 (a route or resource that does not exist yet). */
export async function getOrNull(path) {
  try {
    return await get(path);
  } catch (e) {
    if (e instanceof ApiError && e.status === 404) return null;
    throw e;
  }
}

/** A write (POST): asks for the token when there is none, and again once when refused. */
export async function post(path, body) {
  let t = token() || (await askToken());
  if (!t) throw new ApiError(0, "cancelled", "This action needs the bearer token; none was given.");
  try {
    return await request("POST", path, body === undefined ? {} : body, t);
  } catch (e) {
    if (e instanceof ApiError && (e.status === 401 || e.status === 403)) {
      setToken(null);
      t = await askToken("The server refused that token (" + e.message + "). Try another.");
      if (!t) throw e;
      return await request("POST", path, body === undefined ? {} : body, t);
    }
    throw e;
  }
}

/** A human sentence for an error, naming the field when the API named one. */
export function describe(e) {
  if (e instanceof ApiError) {
    const field = e.details && (e.details.field || e.details.path);
    return (e.status ? e.status + " " : "") + e.code + ": " + e.message + (field ? " (field " + field + ")" : "");
  }
  return String(e && e.message ? e.message : e);
}
