// /ui/sessions/{id}: one session drawn to scale, its forecast, a timeline per robot, and
// counters, following the session's watch stream. Every robot's element carries
// data-robot="ID" and every task's data-task="ID" (data-state: pending, assigned or done).
import { Unauthorized, api, el, fmt, follow, svg, withKey } from "./api.js";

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
/** Pixels per cell: the map fits about 760 x 620 pixels, at least 1. */
function cellSize(map) {
  return Math.max(1, Math.floor(Math.min(760 / map.width, 620 / map.height)));
}

function drawGrid(map) {
  const k = cellSize(map);
  const canvas = $("grid");
  canvas.width = map.width * k;
  canvas.height = map.height * k;
  const ctx = canvas.getContext("2d");
  const style = getComputedStyle(document.documentElement);
  ctx.fillStyle = style.getPropertyValue("--free");
  ctx.fillRect(0, 0, canvas.width, canvas.height);
  ctx.fillStyle = style.getPropertyValue("--wall");
  map.rows.forEach((row, y) => {
    for (let x = 0; x < row.length; x++) if (row[x] === "@") ctx.fillRect(x * k, y * k, k, k);
  });
  ctx.fillStyle = style.getPropertyValue("--blocked");
  for (const [x, y] of map.blocked_by_events) ctx.fillRect(x * k, y * k, k, k);
  const overlay = $("overlay");
  overlay.setAttribute("width", canvas.width);
  overlay.setAttribute("height", canvas.height);
  overlay.setAttribute("viewBox", `0 0 ${map.width} ${map.height}`);
  state.drawnMap = `${map.revision}/${map.blocked_by_events.length}`;
}

/** Every task's visit so far (robot, visit), by task id. */
function visitsByTask(view) {
  const out = new Map();
  for (const r of view.schedule.robots) for (const v of r.visits) out.set(v.task, { robot: r.id, ...v });
  return out;
}

/** Where robot `robot` is at `now` along its route: between leaving and arriving, in step. */
function position(robot, route, visit, now) {
  if (!route || !visit || route.length < 2) return robot.cell;
  const left = visit.left ?? 0;
  const share = visit.arrive > left ? (now - left) / (visit.arrive - left) : 1;
  const i = Math.min(route.length - 1, Math.max(0, Math.round(share * (route.length - 1))));
  return route[i];
}

function slackClass(t) {
  if (!t) return "none";
  if (t.slack < 0) return "bad";
  return t.slack < 0.1 * t.deadline ? "tight" : "ok";
}

function drawOverlay() {
  const { view, forecast, routes } = state;
  const visits = visitsByTask(view);
  const forecastOf = new Map(forecast.tasks.map((t) => [t.task, t]));
  const routeOf = new Map(routes.robots.map((r) => [r.robot, r.route]));
  const r = Math.max(0.45, Math.min(view.tasks.length > 300 ? 0.9 : 1.4, state.map.width / 90));
  const tasks = view.tasks.map((t) => {
    const v = visits.get(t.id);
    const [x, y] = t.cell;
    let cls, tip;
    if (v) {
      const s = v.finish <= view.time ? "done" : "assigned";
      cls = `task ${s}`;
      tip = `${t.id}: ${s} by ${v.robot}, finish ${fmt(v.finish)} (deadline ${fmt(t.deadline)})`;
    } else {
      const f = forecastOf.get(t.id);
      cls = `task pending ${slackClass(f)}`;
      tip = f
        ? `${t.id}: pending, forecast ${f.robot} finishes ${fmt(f.finish)}, deadline ${fmt(t.deadline)}, slack ${fmt(f.slack)}`
        : `${t.id}: pending, no robot can serve it`;
    }
    const phase = v ? (v.finish <= view.time ? "done" : "assigned") : "pending";
    return svg("circle", { cx: x + 0.5, cy: y + 0.5, r, class: cls, "data-task": t.id, "data-state": phase },
      svg("title", {}, tip));
  });
  // the robot's current visit; it left for it at `since`, from `from`, where its route starts
  const current = new Map();
  for (const plan of view.schedule.robots) {
    const n = plan.visits.length;
    if (n) current.set(plan.id, plan.visits[n - 1]);
  }
  const robots = view.robots.map((robot) => {
    const route = routeOf.get(robot.id);
    const visit = robot.task && robot.status === "assigned" ? { ...current.get(robot.id), left: robot.since } : null;
    const [x, y] = position(robot, route, visit, view.time);
    const side = Math.max(1.2, r * 2);
    const g = svg("g", { class: `robot ${robot.status}`, "data-robot": robot.id, "data-status": robot.status });
    if (route) {
      const points = route.map(([cx, cy]) => `${cx + 0.5},${cy + 0.5}`).join(" ");
      g.append(svg("polyline", { points, "stroke-width": Math.max(0.25, r / 3) }));
    }
    g.append(
      svg("rect", { x: x + 0.5 - side / 2, y: y + 0.5 - side / 2, width: side, height: side, "stroke-width": side / 8 }),
      svg("title", {}, `${robot.id}: ${robot.status}${robot.task ? ` to ${robot.task}, free at ${fmt(robot.time)}` : ""}`),
    );
    return g;
  });
  $("overlay").replaceChildren(...tasks, ...robots);
}

function drawGantt() {
  const { view, forecast } = state;
  const deadlineOf = new Map(view.tasks.map((t) => [t.id, t.deadline]));
  const forecastOf = new Map(forecast.tasks.map((t) => [t.task, t]));
  const rows = view.schedule.robots;
  const ends = [view.time, ...forecast.tasks.map((t) => t.finish), ...view.tasks.map((t) => t.deadline)];
  for (const plan of rows) for (const v of plan.visits) ends.push(v.finish);
  const horizon = Math.max(1, ...ends.filter(Number.isFinite));
  const [label, width, rowH] = [56, 1100, 16];
  const x = (t) => label + (t / horizon) * (width - label - 8);
  const parts = [];
  const sequences = new Map(forecast.robots.map((r) => [r.robot, r.sequence]));
  rows.forEach((plan, i) => {
    const y = 14 + i * rowH;
    parts.push(svg("text", { x: 4, y: y + 11 }, plan.id));
    let left = 0;
    for (const v of plan.visits) {
      const cls = `bar ${v.finish <= view.time ? "done" : "current"}${v.on_time ? "" : " late"}`;
      parts.push(svg("rect", { x: x(left), y: y + 5, width: Math.max(0.5, x(v.arrive) - x(left)), height: 3, class: cls }));
      parts.push(svg("rect", { x: x(v.start), y: y + 2, width: Math.max(1, x(v.finish) - x(v.start)), height: 10, class: cls, "data-visit": v.task },
        svg("title", {}, `${v.task}: ${fmt(v.start)}–${fmt(v.finish)}, deadline ${fmt(deadlineOf.get(v.task))}`)));
      parts.push(deadline(x, y, deadlineOf.get(v.task), !v.on_time));
      left = v.finish;
    }
    for (const task of sequences.get(plan.id) ?? []) {
      const f = forecastOf.get(task);
      if (!f) continue;
      parts.push(svg("rect", { x: x(f.arrive), y: y + 2, width: Math.max(1, x(f.finish) - x(f.arrive)), height: 10, class: `bar forecast${f.on_time ? "" : " late"}` },
        svg("title", {}, `${task} (forecast): ${fmt(f.arrive)}–${fmt(f.finish)}, deadline ${fmt(f.deadline)}`)));
      parts.push(deadline(x, y, f.deadline, !f.on_time));
    }
  });
  const height = 20 + rows.length * rowH;
  parts.push(svg("line", { x1: x(view.time), x2: x(view.time), y1: 0, y2: height, class: "now" }));
  for (let k = 0; k <= 4; k++) {
    const t = (horizon * k) / 4;
    parts.push(svg("text", { x: x(t) - 8, y: 10 }, fmt(t)));
  }
  const g = $("gantt");
  g.setAttribute("width", width);
  g.setAttribute("height", height);
  g.replaceChildren(...parts);
}

function deadline(x, y, t, late) {
  return svg("line", { x1: x(t), x2: x(t), y1: y, y2: y + 14, class: `deadline${late ? " late" : ""}` });
}

function drawCounters() {
  const { view, forecast } = state;
  let onTime = 0;
  let late = 0;
  for (const r of view.schedule.robots) for (const v of r.visits) v.on_time ? onTime++ : late++;
  $("on-time").textContent = onTime;
  $("late").textContent = late;
  $("late").classList.toggle("bad", late > 0);
  $("pending").textContent = view.pending_tasks;
  $("unassigned").textContent = forecast.unassigned.length;
  $("forecast-late").textContent = forecast.late;
  $("forecast-late").classList.toggle("bad", forecast.late > 0);
  $("policy").textContent = view.policy;
  const ms = view.last_decision_ms;
  $("latency").textContent = ms == null ? "–" : ms < 1 ? `${(ms * 1000).toFixed(0)} µs` : `${ms.toFixed(1)} ms`;
  $("clock").textContent = fmt(view.time);
}

function render() {
  const started = performance.now();
  const mapKey = `${state.map.revision}/${state.map.blocked_by_events.length}`;
  if (state.drawnMap !== mapKey) drawGrid(state.map);
  drawCounters();
  drawOverlay();
  drawGantt();
  state.renders += 1;
  document.body.dataset.seq = state.view.seq;
  document.body.dataset.renders = state.renders;
  document.body.dataset.renderMs = (performance.now() - started).toFixed(1);
}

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

function onMessage(m) {
  if (m.id && m.event === "change") lastId = m.id;
  if (m.event === "hello") {
    lastId ??= String(m.data.seq);
    if (m.data.seq !== state.view?.seq) refresh();
  } else if (m.event === "change") {
    const list = $("events");
    list.prepend(el("li", {}, describe(m.data)));
    while (list.children.length > 50) list.lastChild.remove();
    refresh(m.data.event.type === "cells_changed");
  } else if (m.event === "resync") {
    refresh(true);
  } else if (m.event === "gone") {
    gone = true;
    $("gone").hidden = false;
    $("gone").textContent = "This session was deleted or expired.";
  } else if (m.event === "closing") {
    setStatus("the server is restarting…");
  }
}

async function live() {
  while (!gone) {
    try {
      setStatus("live", true);
      await follow(`${base}/watch`, lastId, onMessage);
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
