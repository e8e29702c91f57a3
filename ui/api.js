// The operator page's talk with the API. With a keys file on the server, the page asks for a
// key once and keeps it in sessionStorage: for this browser session only, never in a URL.
"use strict";

const KEY = "mrta.api-key";

/** The server wants a key (401), or a better one. */
export class Unauthorized extends Error {}

/** The server refused a request (a 4xx or 5xx): its status and its error's code and field. */
export class Refused extends Error {
  constructor(path, status, error) {
    super(error?.message ?? `${path}: HTTP ${status}`);
    Object.assign(this, { status, code: error?.code ?? null, field: error?.field ?? null });
  }
}

function headers(accept) {
  const h = { Accept: accept };
  const key = sessionStorage.getItem(KEY);
  if (key) h.Authorization = `Bearer ${key}`;
  return h;
}

/** GET `path` as JSON; a 4xx or 5xx is thrown ([`Refused`]) with the server's own message. */
export async function api(path) {
  return answer(path, await fetch(path, { headers: headers("application/json"), cache: "no-store" }));
}

/** POSTs `body` as JSON to `path`; the answer as `api` reads it. */
export async function post(path, body) {
  const h = { ...headers("application/json"), "Content-Type": "application/json" };
  return answer(path, await fetch(path, { method: "POST", headers: h, body: JSON.stringify(body), cache: "no-store" }));
}

async function answer(path, r) {
  if (r.status === 401) throw new Unauthorized(path);
  const body = await r.json().catch(() => null);
  if (!r.ok) throw new Refused(path, r.status, body?.error);
  return body;
}

/** A fresh id for an event, so that a retried request is applied once. */
export function eventId() {
  const bytes = crypto.getRandomValues(new Uint8Array(12));
  return `ui-${[...bytes].map((b) => b.toString(16).padStart(2, "0")).join("")}`;
}

/** Runs `load`; when the server asks for a key, asks the user and runs it again. */
export async function withKey(load) {
  try {
    await load();
  } catch (e) {
    if (!(e instanceof Unauthorized)) throw e;
    askKey(() => withKey(load), sessionStorage.getItem(KEY) ? "That key was refused." : "");
  }
}

/** The key prompt, made once. */
function keyDialog() {
  let dialog = document.getElementById("key");
  if (dialog) return dialog;
  const input = el("input", {
    name: "key", type: "password", autocomplete: "off", placeholder: "mrta_…", "aria-label": "API key", required: "",
  });
  const form = el("form", {},
    el("h2", {}, "API key"),
    el("p", {}, "This server has API keys. The page keeps yours for this browser session only."),
    el("p", { class: "problem" }),
    input,
    el("button", { type: "submit" }, "Show"));
  dialog = el("dialog", { id: "key" }, form);
  document.body.append(dialog);
  return dialog;
}

function askKey(then, problem) {
  const dialog = keyDialog();
  const form = dialog.querySelector("form");
  dialog.querySelector(".problem").textContent = problem;
  form.onsubmit = (e) => {
    e.preventDefault();
    const key = form.elements.key.value.trim();
    if (!key) return;
    sessionStorage.setItem(KEY, key);
    form.reset();
    dialog.close();
    then();
  };
  if (!dialog.open) dialog.showModal();
}

/**
 * Follows a server-sent event stream with fetch (EventSource cannot send an Authorization
 * header), calling `onMessage({event, id, data})` for each message until the stream ends.
 */
export async function follow(path, lastId, onMessage, signal) {
  const h = headers("text/event-stream");
  if (lastId != null) h["Last-Event-ID"] = String(lastId);
  const r = await fetch(path, { headers: h, cache: "no-store", signal });
  if (r.status === 401) throw new Unauthorized(path);
  if (!r.ok) {
    const body = await r.json().catch(() => null);
    throw new Refused(path, r.status, body?.error);
  }
  const reader = r.body.pipeThrough(new TextDecoderStream()).getReader();
  let buffer = "";
  let message = { event: "message", id: null, data: "" };
  for (;;) {
    const { value, done } = await reader.read();
    if (done) return;
    buffer += value;
    let end;
    while ((end = buffer.indexOf("\n")) >= 0) {
      const line = buffer.slice(0, end).replace(/\r$/, "");
      buffer = buffer.slice(end + 1);
      if (line === "") {
        if (message.data) onMessage({ ...message, data: JSON.parse(message.data) });
        message = { event: "message", id: null, data: "" };
      } else if (!line.startsWith(":")) {
        const colon = line.indexOf(":");
        const field = colon < 0 ? line : line.slice(0, colon);
        const text = colon < 0 ? "" : line.slice(colon + 1).replace(/^ /, "");
        if (field === "event") message.event = text;
        else if (field === "id") message.id = text;
        else if (field === "data") message.data += (message.data ? "\n" : "") + text;
      }
    }
  }
}

/** An HTML element with attributes and children (strings become text). */
export function el(tag, attrs = {}, ...children) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) if (v != null) e.setAttribute(k, v);
  e.append(...children);
  return e;
}

const SVG = "http://www.w3.org/2000/svg";

/** An SVG element with attributes. */
export function svg(tag, attrs = {}, ...children) {
  const e = document.createElementNS(SVG, tag);
  for (const [k, v] of Object.entries(attrs)) if (v != null) e.setAttribute(k, v);
  e.append(...children);
  return e;
}

/** A time of the fleet's clock, short. */
export function fmt(t) {
  return t == null ? "–" : Math.abs(t) >= 100 ? t.toFixed(0) : t.toFixed(1);
}
