// hilnav replay status page: sessions, live send-time error and frame-rate plots, counters per
// output, start/pause/resume/stop/seek, fault toggles. Plain JS, no network but the daemon.
"use strict";

const COMMON_FAULTS = ["drop", "corrupt_checksum", "split", "delay", "duplicate"];
const COLORS = ["#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b"];
const HISTORY_S = 60; // plots show at most the last minute
const MIN_SPAN_S = 10;
const MAX_EVENTS = 5000;
const RATE_WINDOW_S = 1.0;

const state = { sessions: [], selected: null, detail: null, history: {}, faults: {}, events: [] };
const $ = (id) => document.getElementById(id);

async function api(method, path, body) {
  const opts = { method, headers: {}, credentials: "same-origin" };
  if (body !== undefined) {
    opts.headers["Content-Type"] = "application/json";
    opts.body = JSON.stringify(body);
  }
  const r = await fetch(path.replace(/^\//, ""), opts);
  const text = await r.text();
  const data = text ? JSON.parse(text) : null;
  if (!r.ok) throw new Error((data && data.detail) || `${r.status} ${r.statusText}`);
  return data;
}

function say(msg, isError) {
  const m = $("message");
  m.textContent = msg;
  m.className = isError ? "error" : "";
}

function fmt(v, digits = 0) {
  if (v === null || v === undefined) return "–";
  return typeof v === "number" ? v.toLocaleString("en-US", { maximumFractionDigits: digits }) : String(v);
}

// ------------------------------------------------------------------ sessions list
async function refreshSessions() {
  state.sessions = await api("GET", "/sessions");
  const tb = $("sessions").querySelector("tbody");
  tb.replaceChildren();
  for (const s of state.sessions) {
    const tr = document.createElement("tr");
    tr.dataset.id = s.id;
    if (s.id === state.selected) tr.className = "selected";
    tr.innerHTML = `<td>${s.id}</td><td></td><td><span class="badge ${s.state}">${s.state}</span></td>`;
    tr.children[1].textContent = s.recording;
    tr.addEventListener("click", () => select(s.id));
    tb.appendChild(tr);
  }
}

async function refreshRecordings() {
  const recs = await api("GET", "/recordings");
  const sel = $("new-recording");
  const keep = sel.value;
  sel.replaceChildren();
  for (const r of recs) {
    if (r.error) continue;
    const o = document.createElement("option");
    o.value = r.name;
    o.textContent = `${r.name} (${fmt(r.duration_s, 1)} s)`;
    sel.appendChild(o);
  }
  if (keep) sel.value = keep;
}

async function createSession(ev) {
  ev.preventDefault();
  const f = ev.target;
  const outputs = [];
  if (f["out-imu"].checked) outputs.push({ name: "imu", kind: "pty" });
  if (f["out-gnss"].checked) outputs.push({ name: "gnss", kind: "pty" });
  if (f["out-can"].checked) outputs.push({ name: "can", kind: "slcan-pty" });
  try {
    const s = await api("POST", "/sessions", {
      recording: $("new-recording").value, outputs,
      rate: parseFloat($("new-rate").value), loop: $("new-loop").checked,
      on_end: $("new-hold").checked ? "hold" : "release",
    });
    say(`session ${s.id} created`);
    await refreshSessions();
    await select(s.id);
  } catch (e) { say(e.message, true); }
}

// ------------------------------------------------------------------ jobs
async function refreshJobs() {
  const jobs = await api("GET", "/jobs");
  const tb = $("jobs").querySelector("tbody");
  tb.replaceChildren();
  for (const j of jobs.slice(0, 10)) {
    const tr = document.createElement("tr");
    tr.dataset.id = j.id;
    const what = j.kind === "render" ? `render ${j.request.scene || j.request.scene_file} → ${j.request.out}`
      : `${j.kind} ${j.request.recording || ""}`;
    tr.innerHTML = `<td></td><td><span class="badge ${j.state}">${j.state}</span></td><td></td>`;
    tr.children[0].textContent = what;
    tr.children[2].textContent = j.progress != null ? `${Math.round(100 * j.progress)} %` : "";
    tr.title = j.error || j.message || "";
    tb.appendChild(tr);
  }
}

async function submitRender(ev) {
  ev.preventDefault();
  const body = { kind: "render", scene: $("job-scene").value, out: $("job-out").value };
  const dur = parseFloat($("job-duration").value);
  if (!Number.isNaN(dur)) body.duration_s = dur;
  try {
    const j = await api("POST", "/jobs", body);
    say(`job ${j.id} queued`);
    refreshJobs();
  } catch (e) { say(e.message, true); }
}

// ------------------------------------------------------------------ one session
async function select(id) {
  state.selected = id;
  state.history = {};
  state.events = [];
  for (const tr of $("sessions").querySelectorAll("tbody tr")) tr.className = tr.dataset.id === id ? "selected" : "";
  try {
    state.detail = await api("GET", `/sessions/${id}`);
    state.faults = {};
    for (const f of state.detail.faults || []) {
      state.faults[`${f.output}:${f.kind}`] = f;
    }
    state.events = (await api("GET", `/sessions/${id}/events?limit=${MAX_EVENTS}&newest=true`)).slice(-MAX_EVENTS);
  } catch (e) { say(e.message, true); return; }
  $("empty").hidden = true;
  $("detail").hidden = false;
  renderFaults();
  renderDetail();
  renderEvents();
}

function outputKinds(name) {
  // the fault kinds this output's streams take, as the daemon lists them in the session's plan
  const fk = (state.detail.plan && state.detail.plan.fault_kinds) || {};
  return fk[name] || COMMON_FAULTS;
}

function renderFaults() {
  const box = $("faults");
  box.replaceChildren();
  const outs = Object.keys((state.detail.plan && state.detail.plan.outputs) || state.detail.ports || {});
  for (const out of outs) {
    const div = document.createElement("div");
    div.className = "out";
    div.innerHTML = `<b></b>`;
    div.firstChild.textContent = out;
    for (const kind of outputKinds(out)) {
      const lab = document.createElement("label");
      const cb = document.createElement("input");
      cb.type = "checkbox";
      cb.id = `fault-${out}-${kind}`;
      cb.checked = `${out}:${kind}` in state.faults;
      cb.addEventListener("change", () => toggleFault(out, kind, cb));
      lab.append(cb, ` ${kind}`);
      div.appendChild(lab);
    }
    box.appendChild(div);
  }
}

async function toggleFault(output, kind, cb) {
  const key = `${output}:${kind}`;
  const next = { ...state.faults };
  if (cb.checked) {
    next[key] = { output, kind, probability: parseFloat($("fault-p").value), seed: 1 };
  } else {
    delete next[key];
  }
  try {
    state.detail = await api("PUT", `/sessions/${state.selected}/faults`, { faults: Object.values(next) });
    state.faults = next;
    say(`${kind} on ${output} ${cb.checked ? "on" : "off"}`);
    renderDetail();
  } catch (e) {
    cb.checked = !cb.checked;
    say(e.message, true);
  }
}

async function command(cmd, body) {
  if (!state.selected) return;
  try {
    state.detail = await api("POST", `/sessions/${state.selected}/${cmd}`, body);
    say(`${cmd}: ${state.detail.state}`);
    renderDetail();
    refreshSessions();
  } catch (e) { say(e.message, true); }
}

async function deleteSession() {
  if (!state.selected) return;
  try {
    await api("DELETE", `/sessions/${state.selected}`);
    say(`session ${state.selected} deleted`);
    state.selected = null;
    $("detail").hidden = true;
    $("empty").hidden = false;
    refreshSessions();
  } catch (e) { say(e.message, true); }
}

function renderDetail() {
  const d = state.detail;
  if (!d) return;
  const st = d.status || {};
  const s = st.state || d.state;
  $("d-id").textContent = d.id;
  $("d-state").textContent = s;
  $("d-state").className = `badge ${s}`;
  $("d-recording").textContent = `${d.recording} · rate ${fmt(st.rate ?? d.request.rate ?? 1, 2)}` +
    `${d.request.loop ? " · loop" : ""}`;
  const rt = st.realtime || {};
  const yes = (v) => (v ? "yes" : "no");
  $("d-realtime").textContent = st.realtime ? `timing: SCHED_FIFO ${yes(rt.sched_fifo)}, memory locked ` +
    `${yes(rt.mlockall)}${st.cpu_percent != null ? `, CPU ${fmt(st.cpu_percent, 0)} %` : ""}` +
    `${(rt.notes || []).length ? " — " + rt.notes.join("; ") : ""}` : "";
  const dur = st.duration_s || 0;
  $("d-progress").max = dur || 1;
  $("d-progress").value = st.position_s || 0;
  $("d-position").textContent = `${fmt(st.position_s, 2)} / ${fmt(dur, 2)} s`;
  $("d-loops").textContent = st.loop_count ? `loop ${st.loop_count}` : "";
  const can = (c) => ({
    start: ["ready"], pause: ["running"], resume: ["paused"], stop: ["ready", "running", "paused"],
    seek: ["ready", "running", "paused"],
  }[c].includes(s) && d.live);
  for (const c of ["start", "pause", "resume", "stop", "seek"]) $(`btn-${c}`).disabled = !can(c);
  const ports = $("d-ports");
  ports.replaceChildren();
  for (const [name, path] of Object.entries(d.ports || {})) {
    const li = document.createElement("li");
    li.textContent = d.live ? `${name}: ${path}` : `${name}: ${path} (released)`;
    ports.appendChild(li);
  }
  const tb = $("counters").querySelector("tbody");
  tb.replaceChildren();
  Object.entries(st.outputs || {}).forEach(([name, o], i) => {
    const tr = document.createElement("tr");
    tr.dataset.output = name;
    const e = o.send_err_us || {};
    const cells = [name, fmt(o.frames), fmt(o.bytes), fmt(o.unsent), fmt(o.late), fmt(e.p50, 1), fmt(e.p99, 1),
      fmt(e.max, 1), fmt(o.faults_injected), o.reader_connected ? "connected" : "–"];
    for (const c of cells) {
      const td = document.createElement("td");
      td.textContent = c;
      tr.appendChild(td);
    }
    // unsent: frames not written (no room) plus frames the stale-reader flush discarded unread
    tr.children[3].title = `${fmt(o.unsent_flushed)} discarded unread (stale reader), ` +
      `${fmt(o.unsent_bytes)} bytes`;
    tr.children[0].style.color = COLORS[i % COLORS.length];
    tb.appendChild(tr);
  });
  const errs = $("d-errors");
  errs.replaceChildren();
  for (const m of st.errors || []) {
    const li = document.createElement("li");
    li.textContent = m;
    errs.appendChild(li);
  }
}

function renderEvents() {
  // newest first; a run of the same kind on the same output (e.g. random drops) is one line
  const groups = [];
  for (const e of state.events) {
    const g = groups[groups.length - 1];
    if (g && g.kind === e.kind && g.output === e.output && e.kind !== "state") {
      g.n++; g.last = e;
    } else groups.push({ kind: e.kind, output: e.output, first: e, last: e, n: 1 });
  }
  const ol = $("d-events");
  ol.replaceChildren();
  const t = (e) => (e.recording_s !== null && e.recording_s !== undefined ? `${e.recording_s.toFixed(3)} s` : "");
  for (const g of groups.slice(-100).reverse()) {
    const li = document.createElement("li");
    const where = `${g.kind}${g.output ? " " + g.output : ""}`;
    li.textContent = g.n === 1 ? `${t(g.first)} ${where} ${JSON.stringify(g.first.detail || {})}`
      : `${t(g.first)}–${t(g.last)} ${where} ×${g.n}, last ${JSON.stringify(g.last.detail || {})}`;
    ol.appendChild(li);
  }
}

// ------------------------------------------------------------------ plots
function addSample(st) {
  // one point per status snapshot; the frame rate over the last second of snapshots
  const now = performance.now() / 1000;
  for (const [name, o] of Object.entries(st.outputs || {})) {
    const h = (state.history[name] = state.history[name] || []);
    let rate = null;
    for (let i = h.length - 1; i >= 0; i--) {
      if (now - h[i].t >= RATE_WINDOW_S || i === 0) {
        if (now > h[i].t && (o.frames || 0) >= h[i].frames) rate = ((o.frames || 0) - h[i].frames) / (now - h[i].t);
        break;
      }
    }
    h.push({ t: now, frames: o.frames || 0, p99: (o.send_err_us || {}).p99, rate });
    while (h.length && h[0].t < now - HISTORY_S) h.shift();
  }
}

function plot(canvas, key) {
  const ctx = canvas.getContext("2d");
  const W = canvas.width, H = canvas.height, L = 48, B = 18;
  ctx.clearRect(0, 0, W, H);
  const now = performance.now() / 1000;
  let ymax = 0, t0 = now;
  for (const h of Object.values(state.history)) {
    for (const p of h) {
      if (p[key] != null) ymax = Math.max(ymax, p[key]);
      t0 = Math.min(t0, p.t);
    }
  }
  const span = Math.min(HISTORY_S, Math.max(MIN_SPAN_S, now - t0));
  ymax = ymax > 0 ? ymax * 1.15 : 1;
  ctx.strokeStyle = "#ccc"; ctx.fillStyle = "#666"; ctx.font = "11px sans-serif"; ctx.lineWidth = 1;
  for (let i = 0; i <= 4; i++) {
    const y = 4 + (H - B - 8) * (1 - i / 4);
    ctx.beginPath(); ctx.moveTo(L, y); ctx.lineTo(W - 4, y); ctx.stroke();
    ctx.fillText(fmt(ymax * i / 4, ymax < 10 ? 1 : 0), 2, y + 4);
  }
  ctx.fillText(`-${span.toFixed(0)} s`, L, H - 4); ctx.fillText("now", W - 28, H - 4);
  const x = (t) => L + (W - 4 - L) * (1 - (now - t) / span);
  const y = (v) => 4 + (H - B - 8) * (1 - v / ymax);
  Object.entries(state.history).forEach(([name, h], i) => {
    ctx.strokeStyle = COLORS[i % COLORS.length]; ctx.lineWidth = 1.5; ctx.beginPath();
    let started = false;
    for (const p of h) {
      if (p[key] == null) continue;
      if (!started) { ctx.moveTo(x(p.t), y(p[key])); started = true; } else ctx.lineTo(x(p.t), y(p[key]));
    }
    ctx.stroke();
    ctx.fillStyle = COLORS[i % COLORS.length];
    ctx.fillText(name, L + 6 + 50 * i, 14);
  });
}

function drawPlots() {
  if (state.detail) {
    plot($("plot-err"), "p99");
    plot($("plot-rate"), "rate");
  }
  requestAnimationFrame(() => setTimeout(drawPlots, 250));
}

// ------------------------------------------------------------------ live status (SSE)
function connect() {
  const es = new EventSource("events");
  es.onopen = () => { $("live").textContent = "live"; $("live").className = "badge online"; };
  es.onerror = () => { $("live").textContent = "offline"; $("live").className = "badge offline"; };
  es.addEventListener("status", (ev) => {
    const m = JSON.parse(ev.data);
    const row = state.sessions.find((s) => s.id === m.session);
    if (row && row.state !== m.status.state) refreshSessions();
    if (m.session !== state.selected || !state.detail) return;
    state.detail.status = m.status;
    state.detail.state = m.status.state;
    addSample(m.status);
    renderDetail();
  });
  es.addEventListener("event", (ev) => {
    const m = JSON.parse(ev.data);
    if (m.session !== state.selected) return;
    state.events.push(m);
    if (state.events.length > MAX_EVENTS) state.events.splice(0, state.events.length - MAX_EVENTS);
    renderEvents();
  });
  es.addEventListener("job", (ev) => {
    const j = JSON.parse(ev.data).job;
    refreshJobs();
    if (j.state === "succeeded") refreshRecordings();
    if (j.state === "failed") say(`job ${j.id} failed: ${j.error}`, true);
  });
}

async function init() {
  try {
    const h = await api("GET", "/health");
    $("health").textContent = `hilnav ${h.version} · ${h.data_dir}`;
  } catch (e) { $("health").textContent = e.message; }
  $("new-session").addEventListener("submit", createSession);
  $("new-job").addEventListener("submit", submitRender);
  for (const c of ["start", "pause", "resume", "stop"]) $(`btn-${c}`).addEventListener("click", () => command(c));
  $("btn-seek").addEventListener("click", () => command("seek", { t_s: parseFloat($("seek-t").value) }));
  $("btn-delete").addEventListener("click", deleteSession);
  await Promise.all([refreshSessions(), refreshRecordings(), refreshJobs()]);
  const want = new URLSearchParams(location.search).get("session");
  if (want) await select(want);
  connect();
  drawPlots();
  setInterval(() => refreshSessions().catch(() => {}), 5000);
}

init();
