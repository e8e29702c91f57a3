// /ui/: every session of the caller's tenant, refreshed every few seconds.
import { Unauthorized, api, el, fmt, withKey } from "./api.js";

const REFRESH_MS = 3000;
const status = document.getElementById("status");

async function load() {
  const { sessions } = await api("/v1/sessions");
  const rows = sessions.map((s) => {
    const link = el("a", { href: `/ui/sessions/${encodeURIComponent(s.id)}` }, s.id);
    const cells = [link, s.map_id, s.policy, s.robots, s.tasks];
    const counts = [
      el("span", { class: "ok" }, String(s.on_time)),
      el("span", { class: s.late ? "bad" : "" }, String(s.late)),
      String(s.pending),
      String(s.seq),
      fmt(s.time),
    ];
    const td = (c) => el("td", {}, typeof c === "number" ? String(c) : c);
    return el("tr", { "data-session": s.id }, ...[...cells, ...counts].map(td));
  });
  document.querySelector("#sessions tbody").replaceChildren(...rows);
  document.getElementById("empty").hidden = sessions.length > 0;
  status.textContent = `${sessions.length} session${sessions.length === 1 ? "" : "s"} · updated ${new Date().toLocaleTimeString()}`;
  document.body.dataset.ready = "1";
}

async function loop() {
  try {
    await load();
    status.classList.remove("bad");
  } catch (e) {
    if (e instanceof Unauthorized) throw e;
    status.textContent = `error: ${e.message} (retrying)`;
    status.classList.add("bad");
  }
  setTimeout(() => withKey(loop), REFRESH_MS);
}

withKey(loop);
