// The session page's pictures, from what it last read (`state`: view, forecast, routes, map):
// the map with its robots and tasks, the timeline, the counters and the alert strip. Every
// robot's element carries data-robot="ID" and every task's data-task="ID" (data-state:
// pending, assigned or done).
import { el, fmt, svg } from "./api.js";

const $ = (x) => document.getElementById(x);

/** Pixels per cell: the map fits about 760 x 620 pixels, at least 1. */
export function cellSize(map) {
  return Math.max(1, Math.floor(Math.min(760 / map.width, 620 / map.height)));
}

/** The grid: free cells, walls and the cells events blocked. */
export function drawGrid(map) {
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
}

/** Every task's visit so far (robot, visit, whether it is finished), by task id. */
export function visitsByTask(view) {
  const out = new Map();
  for (const r of view.schedule.robots) {
    for (const v of r.visits) out.set(v.task, { robot: r.id, finished: v.finish <= view.time, ...v });
  }
  return out;
}

/** What each task is now: pending, assigned (handed out, not finished) or done. */
export function phaseOf(visit) {
  return visit ? (visit.finished ? "done" : "assigned") : "pending";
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

/** Robots (labelled, with their routes) and tasks over the grid; `picked` is ringed. */
export function drawOverlay({ view, forecast, routes, map }, picked) {
  const visits = visitsByTask(view);
  const forecastOf = new Map(forecast.tasks.map((t) => [t.task, t]));
  const routeOf = new Map(routes.robots.map((r) => [r.robot, r.route]));
  const r = Math.max(0.45, Math.min(view.tasks.length > 300 ? 0.9 : 1.4, map.width / 90));
  const tasks = view.tasks.map((t) => {
    const v = visits.get(t.id);
    const [x, y] = t.cell;
    const phase = phaseOf(v);
    let cls, tip;
    if (v) {
      const how = v.on_time ? "on time" : "late";
      cls = `task ${phase}`;
      tip = `${t.id}: ${v.finished ? "finished" : "handed out"} by ${v.robot}, finish ${fmt(v.finish)} ${how} (deadline ${fmt(t.deadline)})`;
    } else {
      const f = forecastOf.get(t.id);
      cls = `task pending ${slackClass(f)}`;
      tip = f
        ? `${t.id}: pending, forecast ${f.robot} finishes ${fmt(f.finish)}, deadline ${fmt(t.deadline)}, slack ${fmt(f.slack)}`
        : `${t.id}: pending, no robot can serve it`;
    }
    if (t.id === picked) cls += " picked";
    return svg("circle", { cx: x + 0.5, cy: y + 0.5, r, class: cls, "data-task": t.id, "data-state": phase },
      svg("title", {}, tip));
  });
  // the robot's current visit; it left for it at `since`, from `from`, where its route starts
  const current = new Map();
  for (const plan of view.schedule.robots) {
    const n = plan.visits.length;
    if (n) current.set(plan.id, plan.visits[n - 1]);
  }
  const side = Math.max(1.2, r * 2);
  const font = Math.max(1.6, side * 1.1);
  const robots = view.robots.map((robot) => {
    const route = routeOf.get(robot.id);
    const visit = robot.task && robot.status === "assigned" ? { ...current.get(robot.id), left: robot.since } : null;
    const [x, y] = position(robot, route, visit, view.time);
    const g = svg("g", { class: `robot ${robot.status}`, "data-robot": robot.id, "data-status": robot.status });
    if (route) {
      const points = route.map(([cx, cy]) => `${cx + 0.5},${cy + 0.5}`).join(" ");
      g.append(svg("polyline", { points, "stroke-width": Math.max(0.25, r / 3) }));
    }
    g.append(
      svg("rect", { x: x + 0.5 - side / 2, y: y + 0.5 - side / 2, width: side, height: side, "stroke-width": side / 8 }),
      label(robot.id, x + 0.5, y + 0.5, side, font, map.width),
      svg("title", {}, `${robot.id}: ${robot.status}${robot.task ? ` to ${robot.task}, free at ${fmt(robot.time)}` : ""}`),
    );
    return g;
  });
  $("overlay").replaceChildren(...tasks, ...robots);
}

/** A robot's id beside it: to its right, or to its left near the map's right edge. */
function label(id, cx, cy, side, font, width) {
  const room = font * 0.62 * id.length + side;
  const right = cx + room < width;
  const x = right ? cx + side * 0.7 : cx - side * 0.7;
  return svg("text", { x, y: Math.max(font, cy - side * 0.5), "font-size": font, class: "label", "text-anchor": right ? "start" : "end" }, id);
}

/** Ticks for an axis from 0 to `end`: a round step (1, 2 or 5 times a power of ten), 4 to 10 of them. */
function ticks(end) {
  const rough = end / 8;
  const power = 10 ** Math.floor(Math.log10(rough));
  const step = [1, 2, 5, 10].map((m) => m * power).find((s) => end / s <= 10);
  const out = [];
  for (let t = 0; t <= end + 1e-9; t += step) out.push(t);
  return out;
}

/**
 * One row per robot: its visits (travel thin, service thick; finished faded), then its
 * forecast (light), deadlines as ticks, now as a dashed line, on an axis of the fleet's clock.
 */
export function drawGantt({ view, forecast }) {
  const deadlineOf = new Map(view.tasks.map((t) => [t.id, t.deadline]));
  const forecastOf = new Map(forecast.tasks.map((t) => [t.task, t]));
  const rows = view.schedule.robots;
  // the axis ends at the last thing drawn: a deadline beyond it is in its bar's tooltip
  const ends = [view.time, ...forecast.tasks.map((t) => t.finish)];
  for (const plan of rows) for (const v of plan.visits) ends.push(v.finish);
  const horizon = Math.max(1, ...ends.filter(Number.isFinite));
  const width = Math.max(800, $("gantt").parentElement.clientWidth - 2);
  const [label, rowH, top, right] = [64, 16, 22, 36];
  const x = (t) => label + (t / horizon) * (width - label - right);
  const parts = [];
  const mark = (t, y, late) =>
    t <= horizon ? [svg("line", { x1: x(t), x2: x(t), y1: y, y2: y + 14, class: `deadline${late ? " late" : ""}` })] : [];
  const sequences = new Map(forecast.robots.map((r) => [r.robot, r.sequence]));
  rows.forEach((plan, i) => {
    const y = top + i * rowH;
    parts.push(svg("text", { x: 4, y: y + 11, class: "robot-name" }, plan.id));
    let left = 0;
    for (const v of plan.visits) {
      const cls = `bar ${v.finish <= view.time ? "done" : "current"}${v.on_time ? "" : " late"}`;
      parts.push(svg("rect", { x: x(left), y: y + 5, width: Math.max(0.5, x(v.arrive) - x(left)), height: 3, class: cls }));
      parts.push(svg("rect", { x: x(v.start), y: y + 2, width: Math.max(1, x(v.finish) - x(v.start)), height: 10, class: cls, "data-visit": v.task },
        svg("title", {}, `${v.task}: ${fmt(v.start)}–${fmt(v.finish)}, deadline ${fmt(deadlineOf.get(v.task))}`)));
      parts.push(...mark(deadlineOf.get(v.task), y, !v.on_time));
      left = v.finish;
    }
    for (const task of sequences.get(plan.id) ?? []) {
      const f = forecastOf.get(task);
      if (!f) continue;
      parts.push(svg("rect", { x: x(f.arrive), y: y + 2, width: Math.max(1, x(f.finish) - x(f.arrive)), height: 10, class: `bar forecast${f.on_time ? "" : " late"}` },
        svg("title", {}, `${task} (forecast): ${fmt(f.arrive)}–${fmt(f.finish)}, deadline ${fmt(f.deadline)}`)));
      parts.push(...mark(f.deadline, y, !f.on_time));
    }
  });
  const height = top + 6 + rows.length * rowH;
  parts.push(svg("line", { x1: x(view.time), x2: x(view.time), y1: top - 4, y2: height, class: "now" }));
  parts.push(svg("line", { x1: x(0), x2: x(horizon), y1: top - 4, y2: top - 4, class: "axis" }));
  parts.push(svg("text", { x: 4, y: 12, class: "axis-title" }, "time"));
  for (const t of ticks(horizon)) {
    parts.push(svg("line", { x1: x(t), x2: x(t), y1: top - 8, y2: top - 4, class: "axis" }));
    parts.push(svg("text", { x: x(t), y: 12, "text-anchor": "middle", class: "tick" }, fmt(t)));
  }
  const g = $("gantt");
  g.setAttribute("width", width);
  g.setAttribute("height", height);
  g.replaceChildren(...parts);
}

/** What the session's tasks come to now, each counted once. */
export function tally({ view, forecast }) {
  const n = { finishedOnTime: 0, finishedLate: 0, outOnTime: 0, outLate: 0 };
  for (const v of visitsByTask(view).values()) {
    if (v.finished) v.on_time ? n.finishedOnTime++ : n.finishedLate++;
    else v.on_time ? n.outOnTime++ : n.outLate++;
  }
  return { ...n, pending: view.pending_tasks, pendingLate: forecast.late, unassigned: forecast.unassigned.length };
}

export function drawCounters(state) {
  const { view } = state;
  const n = tally(state);
  const set = (id, value, bad = false) => {
    $(id).textContent = value;
    $(id).classList.toggle("bad", bad);
  };
  set("finished-on-time", n.finishedOnTime);
  set("finished-late", n.finishedLate, n.finishedLate > 0);
  set("out-on-time", n.outOnTime);
  set("out-late", n.outLate, n.outLate > 0);
  set("pending", n.pending);
  set("pending-late", n.pendingLate, n.pendingLate > 0);
  set("unassigned", n.unassigned, n.unassigned > 0);
  set("policy", view.policy);
  // a policy that keeps a plan (plan) says what it comes to
  $("plan-box").hidden = !view.plan;
  if (view.plan) {
    set("plan", `${(view.plan.predicted_on_time * 100).toFixed(1)}%`);
    const p = view.plan;
    $("plan-box").title = `The share of the session's tasks done on time or planned to be, by the plan; ` +
      `${p.tasks} pending tasks in it; searched ${(p.searched_ms / 1000).toFixed(1)} s, ` +
      `changed ${p.improvements} times, last from the state at ${fmt(p.improved_at)}`;
    $("plan-box").dataset.improvements = p.improvements;
  }
  const ms = view.last_decision_ms;
  set("latency", ms == null ? "–" : ms < 1 ? `${(ms * 1000).toFixed(0)} µs` : `${ms.toFixed(1)} ms`);
  set("clock", fmt(view.time));
}

/** The tasks the forecast says will be late or that no robot can take, named (the first few). */
export function drawAlerts({ view, forecast }, pick) {
  const late = [];
  for (const v of visitsByTask(view).values()) if (!v.finished && !v.on_time) late.push(v.task);
  late.push(...forecast.tasks.filter((t) => !t.on_time).map((t) => t.task));
  const groups = [
    [late, "forecast late", "bad"],
    [forecast.unassigned, "no robot can take", "none"],
  ].filter(([ids]) => ids.length);
  const strip = $("alerts");
  strip.hidden = groups.length === 0;
  strip.replaceChildren(...groups.map(([ids, what, cls]) => {
    const named = ids.slice(0, 8).map((id) =>
      el("button", { type: "button", class: "link", "data-pick": id, title: `select ${id}` }, id));
    named.forEach((b) => b.addEventListener("click", () => pick(b.dataset.pick)));
    const more = ids.length > 8 ? [` and ${ids.length - 8} more`] : [];
    const count = `${ids.length} task${ids.length === 1 ? "" : "s"} ${what}: `;
    return el("p", { class: cls, "data-alert": what }, el("b", {}, count), ...joined(named), ...more);
  }));
}

function joined(items) {
  return items.flatMap((item, i) => (i ? [", ", item] : [item]));
}
