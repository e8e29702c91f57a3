// What a dispatcher can do from the session page, each as an event through the API with the
// page's key (the same as any client would post): add a task, cancel one, pin or restrict one
// to robots. A refusal shows the server's own message; nothing is changed on the page until
// the session's watch stream says so.
import { eventId, fmt, post } from "./api.js";
import { phaseOf, visitsByTask } from "./draw.js";

const $ = (x) => document.getElementById(x);

/**
 * Wires the panel to session `base` (`/v1/sessions/ID`). `current()` answers what the page
 * last read ({view, forecast}); `changed()` is called when the picked task or cell changes, to
 * redraw. Answers `pick(taskId)` and `sync()` (after each read).
 */
export function actions(base, current, changed) {
  let picked = null;
  let busy = false;

  function say(text, problem = false) {
    $("act-problem").textContent = problem ? text : "";
    $("act-done").textContent = problem ? "" : text;
  }

  /** Posts `event` (at the session's clock, with a fresh id); says what came of it. */
  async function send(event, done) {
    if (busy) return false;
    busy = true;
    document.querySelectorAll("#act button").forEach((b) => (b.disabled = true));
    try {
      const reply = await post(`${base}/events`, { ...event, time: current().view.time, event_id: eventId() });
      const given = reply.assignments.filter((a) => a.task).map((a) => `${a.robot} → ${a.task}`);
      say(`${done}${given.length ? `; ${given.join(", ")}` : ""}.`);
      return true;
    } catch (e) {
      const code = e.status ? ` (${e.status}${e.code ? ` ${e.code}` : ""})` : "";
      say(`Refused${code}: ${e.message}`, true);
      return false;
    } finally {
      busy = false;
      sync();
    }
  }

  function pick(id) {
    picked = id;
    $("task-pick").value = id ?? "";
    say("");
    sync();
    changed();
  }

  /** The picked task's panel, from the last read. */
  function sync() {
    const { view, forecast } = current();
    const tasks = new Map(view.tasks.map((t) => [t.id, t]));
    if (picked && !tasks.has(picked)) picked = null;
    const options = [...tasks.keys()].map((id) => new Option(id, id, false, id === picked));
    $("task-pick").replaceChildren(new Option("–", ""), ...options);
    const task = tasks.get(picked);
    $("task-actions").hidden = !task;
    document.querySelectorAll("#act button").forEach((b) => (b.disabled = busy));
    if (!task) return;
    const visit = visitsByTask(view).get(task.id);
    const phase = phaseOf(visit);
    const f = forecast.tasks.find((t) => t.task === task.id);
    const who = task.robots ? `only ${task.robots.join(", ")}` : "any equipped robot";
    const status = visit
      ? `${phase === "done" ? "finished" : "handed out"} by ${visit.robot}, finish ${fmt(visit.finish)}`
      : f ? `pending, forecast ${f.robot} finishes ${fmt(f.finish)}` : "pending, no robot can take it now";
    $("task-info").textContent =
      `${task.id}: ${status}; deadline ${fmt(task.deadline)}, payload ${task.payload}, for ${who}, priority ${task.priority ?? 1}`;
    $("task-info").dataset.state = phase;
    const robots = view.robots.filter((r) => r.status !== "left").map((r) => r.id);
    const allowed = new Set(task.robots ?? []);
    const boxes = robots.map((id) => {
      const box = Object.assign(document.createElement("input"), { type: "checkbox", value: id, checked: allowed.has(id) });
      const label = document.createElement("label");
      label.append(box, ` ${id}`);
      return label;
    });
    const list = $("robot-picks");
    // kept while the dispatcher ticks boxes: redrawn only when the task, the fleet or the
    // task's constraints change (an event from anyone), never undoing their clicks otherwise
    const key = JSON.stringify([task.id, robots, task.robots ?? null, task.priority ?? 1]);
    if (list.dataset.key !== key) {
      list.replaceChildren(...boxes);
      list.dataset.key = key;
      $("priority").value = task.priority ?? 1;
    }
  }

  $("task-pick").addEventListener("change", (e) => pick(e.target.value || null));
  $("cancel-task").addEventListener("click", () =>
    send({ type: "task_cancelled", task: picked }, `Task ${picked} cancelled`));
  $("constrain-task").addEventListener("click", () => {
    const ticked = [...document.querySelectorAll("#robot-picks input:checked")].map((b) => b.value);
    const priority = Number($("priority").value);
    const robots = ticked.length ? ticked : null;
    const what = robots ? `for ${robots.join(", ")}` : "for any robot";
    send({ type: "task_constraints_changed", task: picked, robots, priority }, `Task ${picked} is ${what}, priority ${priority}`);
  });
  $("add-task").addEventListener("submit", (e) => {
    e.preventDefault();
    const f = e.target.elements;
    const task = {
      id: f.id.value.trim(),
      cell: [Number(f.x.value), Number(f.y.value)],
      workload: Number(f.workload.value),
      payload: Number(f.payload.value),
      deadline: Number(f.deadline.value),
    };
    send({ type: "task_added", task }, `Task ${task.id} added`).then((ok) => {
      if (ok) f.id.value = "";
    });
  });
  return { pick, sync, picked: () => picked };
}

/** A task id the session does not have yet. */
export function freeId(view) {
  const ids = new Set(view.tasks.map((t) => t.id));
  let n = view.tasks.length + 1;
  while (ids.has(`task-${n}`)) n++;
  return `task-${n}`;
}

/** Fills the new task's form where it is empty: a free id, the latest deadline the session has. */
export function defaults(view) {
  const f = $("add-task").elements;
  if (!f.id.value) f.id.value = freeId(view);
  if (!f.deadline.value) f.deadline.value = Math.ceil(Math.max(view.time, ...view.tasks.map((t) => t.deadline)));
}

/** The new task's cell, picked on the map. */
export function pickCell([x, y]) {
  const f = $("add-task").elements;
  f.x.value = x;
  f.y.value = y;
}
