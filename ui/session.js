// /ui/sessions/{id}: one session drawn to scale, its forecast, a timeline per robot, counters
// and alerts (draw.js), and what a dispatcher can do (actions.js), following the session's
// watch stream: its last 200 changes from the store first, then the live ones.
import { Unauthorized, api, el, fmt, follow, withKey } from "./api.js";
import { actions, defaults, pickCell } from "./actions.js";
import { drawAlerts, drawCounters, drawGantt, drawGrid, drawOverlay } from "./draw.js";

const id = decodeURIComponent(location.pathname.split("/").pop());
const base = `/v1/sessions/${encodeURIComponent(id)}`;
const $ = (x) => document.getElementById(x);

/** What the page last read of the session. */
const state = { view: null, forecast: null, routes: null, map: null, drawnMap: null, renders: 0 };
let lastId = null;
let gone = false;

document.title = `mrta · ${id}`;
$("title").textContent = id;

function setStatus(text, live = false) {
  $("status").textContent = text;
  $("status").classList.toggle("live", live);
}

// ---- reading: one load at a time; asked for meanwhile, one more after it ----
let loading = null;
let again = false;
let againMap = false;

function load(withMap = false) {
  againMap ||= withMap;
  if (loading) {
    again = true;
    return loading;
  }
  loading = (async () => {
    do {
      again = false;
      const wantMap = againMap || !state.map;
      againMap = false;
      const [view, forecast, routes, map] = await Promise.all([
        api(base),
        api(`${base}/forecast`),
        api(`${base}/routes`),
        wantMap ? api(`${base}/map`) : state.map,
      ]);
      Object.assign(state, { view, forecast, routes, map });
      render();
    } while (again);
  })().finally(() => {
    loading = null;
  });
  return loading;
}

/** A load that reports its failure on the page instead of throwing. */
function refresh(withMap = false) {
  return load(withMap).catch((e) => {
    if (e instanceof Unauthorized) return withKey(() => load(true));
    setStatus(`error: ${e.message}`);
  });
}

// ---- drawing ----
const act = actions(base, () => state, () => render());

function render() {
  const started = performance.now();
  const mapKey = `${state.map.revision}/${state.map.blocked_by_events.length}`;
  if (state.drawnMap !== mapKey) {
    drawGrid(state.map);
    state.drawnMap = mapKey;
  }
  drawCounters(state);
  drawOverlay(state, act.picked());
  drawGantt(state);
  drawAlerts(state, act.pick);
  defaults(state.view);
  act.sync();
  state.renders += 1;
  document.body.dataset.seq = state.view.seq;
  document.body.dataset.renders = state.renders;
  document.body.dataset.renderMs = (performance.now() - started).toFixed(1);
}

// a click on a task picks it; anywhere else, the cell is the new task's
$("overlay").addEventListener("click", (e) => {
  const task = e.target.closest("[data-task]");
  if (task) return act.pick(task.dataset.task);
  if (!state.map) return;
  const box = $("overlay").getBoundingClientRect();
  const cell = [
    Math.floor(((e.clientX - box.left) / box.width) * state.map.width),
    Math.floor(((e.clientY - box.top) / box.height) * state.map.height),
  ];
  pickCell(cell);
});

// ---- live ----
// What each event kind reads as in the log: the one table of event labels (a test keeps its
// keys equal to the domain's event kinds, the proto's and openapi.yaml's).
const EVENT_LABELS = {
  idle: (e) => `${e.robot} idle`,
  task_added: (e) => `task ${e.task.id} added`,
  task_cancelled: (e) => `task ${e.task} cancelled`,
  task_constraints_changed: (e) =>
    `task ${e.task} for ${e.robots ? e.robots.join(", ") : "any robot"}, priority ${e.priority ?? 1}`,
  robot_joined: (e) => `${e.robot.id} joined`,
  robot_left: (e) => `${e.robot} left`,
  capacity_changed: (e) => `${e.robot} capacity changed`,
  cells_changed: (e) => `${e.blocked?.length ?? 0} cells blocked, ${e.freed?.length ?? 0} freed`,
};

function describe(change) {
  const e = change.event;
  // a kind this page does not know yet (a newer server) is named, not mislabelled
  const what = (EVENT_LABELS[e.type] ?? ((e) => e.type))(e);
  const given = change.assignments.filter((a) => a.task).map((a) => `${a.robot} → ${a.task}`);
  return `#${change.seq} t=${fmt(e.time)} ${what}${given.length ? `: ${given.join(", ")}` : ""}`;
}

/** The most events the list keeps: what the first read brings from the store. */
const KEPT = 200;

/** Puts change `change` in the list, newest first, once. */
function logChange(change) {
  const list = $("events");
  if (list.querySelector(`[data-seq="${change.seq}"]`)) return;
  const item = el("li", { "data-seq": change.seq }, describe(change));
  const after = [...list.children].find((li) => Number(li.dataset.seq) < change.seq);
  list.insertBefore(item, after ?? null);
  while (list.children.length > KEPT) list.lastChild.remove();
}

/** The seq the stream's hello gave: changes up to it are history, already in what was read. */
let helloSeq = null;

function onMessage(m) {
  if (m.id && m.event === "change") lastId = m.id;
  if (m.event === "hello") {
    helloSeq = m.data.seq;
    lastId ??= String(m.data.seq);
    if (m.data.seq !== state.view?.seq) refresh();
  } else if (m.event === "change") {
    logChange(m.data);
    if (m.data.seq > helloSeq) refresh(m.data.event.type === "cells_changed");
  } else if (m.event === "plan") {
    // a search between events landed a better plan: the forecast and the plan box change
    if (m.data.seq >= (state.view?.seq ?? 0)) refresh();
  } else if (m.event === "resync") {
    refresh(true);
  } else if (m.event === "gone") {
    gone = true;
    $("gone").hidden = false;
    $("gone").textContent = "This session was deleted or expired.";
    document.querySelectorAll("#act button, #act input, #act select").forEach((c) => (c.disabled = true));
  } else if (m.event === "closing") {
    setStatus("the server is restarting…");
  }
}

async function live() {
  while (!gone) {
    try {
      setStatus("live", true);
      // the first stream brings the history; a reconnect, what it missed since lastId
      const path = lastId == null ? `${base}/watch?history=${KEPT}` : `${base}/watch`;
      await follow(path, lastId, onMessage);
    } catch (e) {
      if (e instanceof Unauthorized) throw e;
      if (e.status === 404) {
        onMessage({ event: "gone", data: {} });
        break;
      }
      setStatus(`reconnecting (${e.message})`);
    }
    if (!gone) await new Promise((done) => setTimeout(done, 1000));
  }
  setStatus("ended");
}

withKey(async () => {
  await load(true);
  await live();
});
