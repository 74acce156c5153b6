// roverd console: plain JS and canvas, no libraries, nothing fetched from the internet.
// The server (tools/console/server.py) relays Zenoh through tools/ground.py; see its docstring
// for the messages. Safety: setpoints go out only while a drive key or the gamepad's
// dead-man is held; nothing here repeats a setpoint after that, so the rover's own command
// timeout brings HOLD when the operator lets go, the page is hidden or the socket is lost.
"use strict";

const WINDOW_S = 30; // plots
const TRACK_MAX = 6000;
const SAMPLES_MAX = 3000;
const SETPOINT_PERIOD_MS = 100; // 10 Hz, well inside the rover's command timeout
const KEEPALIVE_PERIOD_MS = 200; // 5 Hz: speed 0 (AUTO) or neutral (MANUAL) while no key is held
// telemetry comes at 50 Hz: no message for this long (12.5 periods) is a rover lost; gaps
// on a loaded laptop stay far below it, and the alarm still comes well within a second
const STALE_MS = 250;
const LINK_CHECK_MS = 50;
const BEEP_EVERY_MS = 1000;
const CONFIRM_MS = 3000; // a second click within this confirms disarm, reset, release
const EARTH_RADIUS_M = 6378137.0; // roverd/geodesy.py: the same flat-earth arithmetic
const DRIVE_KEYS = {
  ArrowUp: "up", KeyW: "up", ArrowDown: "down", KeyS: "down",
  ArrowLeft: "left", KeyA: "left", ArrowRight: "right", KeyD: "right",
};

const app = {
  ws: null, open: false, rover: null, station: "", nextId: 1,
  telemetry: null, status: null, samples: [], track: [], events: [], path: null,
  draft: [], rovers: [], held: new Set(), headingSet: null, driving: false,
  view: null, lastMode: null, lastFailsafes: "",
  pending: new Map(), // id -> {command, sentAt}
  // the link to the rover, as telemetry shows it: age, rate, loss (from seq), round trips
  link: { lastRx: 0, stale: false, staleSince: 0, staleAlarms: 0, lastSeq: null, lost: 0,
          got: 0, rx: [], rttMs: [], lastBeep: 0, beeps: 0 },
  mission: { state: "none", reason: "" }, focused: document.hasFocus(),
  keepalives: 0, cursor: null,
  stats: { received: 0, frames: 0, drawnSeq: 0, lastLagMs: 0, lagMs: [], frameTimes: [],
           behind: 0, drawMs: [], estopSentAt: 0, estopLatencyMs: [], replies: 0, setpointsSent: 0 },
};
window.consoleApp = app;

const $ = (id) => document.getElementById(id);
const deg = (r) => (r * 180) / Math.PI;
const rad = (d) => (d * Math.PI) / 180;
const deg360 = (r) => ((deg(r) % 360) + 360) % 360; // the page's one heading convention
const hdg = (r) => `${deg360(r).toFixed(0).padStart(3, "0")} deg`;
const wrapPi = (a) => Math.atan2(Math.sin(a), Math.cos(a));
const fmt = (x, n = 2) => (typeof x === "number" && isFinite(x) ? x.toFixed(n) : "-");

// ---- socket ---------------------------------------------------------------------------------

function connect() {
  const ws = new WebSocket(`ws://${location.host}/ws`);
  app.ws = ws;
  ws.onopen = () => { app.open = true; setServer(true); };
  ws.onclose = () => {
    app.open = false; setServer(false); releaseAll("socket lost");
    setTimeout(connect, 1000);
  };
  ws.onmessage = (ev) => onMessage(JSON.parse(ev.data));
}

function setServer(ok) { // the WebSocket to roverctl console: not the rover's link
  const el = $("server");
  el.textContent = ok ? "console server: linked" : "console server: NO LINK";
  el.className = ok ? "pill" : "pill bad";
}

// ---- the rover's link: age of its telemetry, the stale alarm, rate, loss ----------------

function telemetryAgeMs(now = performance.now()) {
  return app.link.lastRx ? now - app.link.lastRx : Infinity;
}

function checkLink() {
  const L = app.link, now = performance.now(), age = telemetryAgeMs(now);
  const el = $("link"), alarm = $("stale-alarm");
  const stale = L.lastRx > 0 && age > STALE_MS;
  if (stale && !L.stale) {
    L.stale = true; L.staleSince = now; L.lastRxBefore = L.lastRx; L.staleAlarms++;
    releaseAll("rover lost");
    app.dirty = true;
  } else if (!stale && L.stale) {
    L.stale = false; app.dirty = true;
  }
  if (!L.lastRx) {
    el.textContent = `rover ${app.rover || "?"}: no telemetry yet`; el.className = "pill bad";
    alarm.hidden = true;
  } else if (L.stale) {
    const s = (age / 1000).toFixed(1);
    el.textContent = `ROVER LOST: no telemetry for ${s} s`; el.className = "pill stale";
    const why = app.open ? "" : " (the link to the console server is down)";
    alarm.textContent = `NO TELEMETRY from ${app.rover} for ${s} s${why}: what this page shows ` +
      "is the rover's last known state, not its state now";
    alarm.hidden = false;
    if (now - L.lastBeep >= BEEP_EVERY_MS) { L.lastBeep = now; beep(); }
    if (Math.floor(age / 250) !== Math.floor((age - LINK_CHECK_MS) / 250)) app.dirty = true; // the age on the map
  } else {
    el.textContent = `rover linked: telemetry ${age.toFixed(0)} ms old`; el.className = "pill";
    alarm.hidden = true;
  }
  if (now - lastHealthDraw > 250) { lastHealthDraw = now; renderLinkHealth(now); renderRoversModes(); }
  keepAlive();
}
let lastHealthDraw = 0;

let audio = null;
function beep() { // audible alarm: a short 880 Hz tone (a page may only sound after a user gesture)
  app.link.beeps++;
  try {
    audio = audio || new (window.AudioContext || window.webkitAudioContext)();
    const osc = audio.createOscillator(), gain = audio.createGain();
    osc.frequency.value = 880; gain.gain.value = 0.2;
    osc.connect(gain); gain.connect(audio.destination);
    osc.start(); osc.stop(audio.currentTime + 0.25);
  } catch (e) { /* no audio device: the banner stays */ }
}

function percentile(xs, q) {
  if (!xs.length) return NaN;
  const s = [...xs].sort((a, b) => a - b);
  return s[Math.min(s.length - 1, Math.floor(q * s.length))];
}

function renderLinkHealth(now) {
  const L = app.link, rows = [];
  const add = (k, v, bad = false) => rows.push(`<tr><td>${k}</td><td${bad ? ' class="bad"' : ""}>${v}</td></tr>`);
  const age = telemetryAgeMs(now);
  while (L.rx.length && L.rx[0] < now - 2000) L.rx.shift();
  add("telemetry age", L.lastRx ? `${fmt(age, 0)} ms${L.stale ? " (STALE)" : ""}` : "none yet", L.stale || !L.lastRx);
  const span = L.rx.length > 1 ? (now - L.rx[0]) / 1000 : 0;
  const rate = span > 0 ? (L.rx.length - 1) / span : 0;
  app.link.rateHz = rate;
  add("telemetry rate", `${rate.toFixed(1)} Hz (last 2 s)`, L.lastRx > 0 && rate < 5);
  const expected = L.got + L.lost;
  add("telemetry lost", `${L.lost} of ${expected} (${expected ? fmt((100 * L.lost) / expected, 1) : "0.0"}%, from seq gaps)`, L.lost > 0 && L.lost / Math.max(1, expected) > 0.05);
  add("command round trip", L.rttMs.length ? `p50 ${fmt(percentile(L.rttMs, 0.5), 1)} ms, p99 ${fmt(percentile(L.rttMs, 0.99), 1)} ms, last ${fmt(L.rttMs[L.rttMs.length - 1], 1)} ms (${L.rttMs.length} replies)` : "no reply yet");
  const s = app.status;
  if (s) {
    const esc = (x) => String(x).replace(/[&<>]/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;" })[c]);
    const links = s.station_links || [];
    const who = links.map((l) => `${esc(l.name)}${l.name === app.station ? " (this console)" : ""}: ` +
      `${l.alive ? "present" : "no token"}, heard ${l.heard_s_ago == null ? "never" : fmt(l.heard_s_ago, 1) + " s ago"}`);
    add("rover's operators", who.length ? who.join("<br>") : "none", !who.length);
    add("in control", s.controller == null ? "nobody" : s.controller === app.station ? "this console" : esc(s.controller));
  }
  $("linkhealth").innerHTML = rows.join("");
}

function send(obj) {
  if (app.ws && app.open) { app.ws.send(JSON.stringify(obj)); return true; }
  return false;
}

function command(body) {
  const id = app.nextId++;
  app.pending.set(id, { command: body, sentAt: performance.now() });
  if (!send({ type: "command", id, command: body })) {
    app.pending.delete(id);
    logReply({ command: body.type, accepted: false, reason: "no link to the console server" });
  }
  return id;
}

function onMessage(m) {
  switch (m.type) {
    case "hello":
      app.station = m.station; $("station").textContent = `station ${m.station}`;
      setRover(m.rover); break;
    case "telemetry":
      if (m.rover === app.rover) onTelemetry(m.data); break;
    case "status":
      if (m.rover === app.rover) { app.status = m.data; app.statusRx = performance.now(); onStatusPath(m.data); renderStatus(); } break;
    case "rovers":
      app.rovers = m.rovers; if (m.selected !== app.rover) setRover(m.selected);
      renderRovers(); break;
    case "selected": setRover(m.rover); break;
    case "waypoints":
      if (m.error) { showRefusal(m.error); logReply({ command: "load", accepted: false, reason: m.error }); }
      else { app.draft = m.points.map((p) => [p[0], p[1], p[2]]); renderDraft(); fitView(); }
      break;
    case "reply": onReply(m); break;
  }
}

function setRover(name) {
  if (name === app.rover) return;
  app.rover = name; $("rover-name").textContent = name;
  app.telemetry = null; app.status = null; app.samples = []; app.track = []; app.events = [];
  app.path = null; app.view = null; app.lastMode = null; app.lastFailsafes = "";
  app.link = { ...app.link, lastRx: 0, stale: false, lastSeq: null, lost: 0, got: 0, rx: [] };
  app.mission = { state: "none", reason: "" };
  releaseAll("rover switched");
  renderStatus(); renderRovers();
}

// ---- telemetry, status, replies -------------------------------------------------------------

function onTelemetry(t) {
  const now = performance.now();
  t._rx = now;
  if (t.mode === "ESTOP" && app.stats.estopSentAt) { // click -> ESTOP seen in telemetry
    app.stats.estopLatencyMs.push(now - app.stats.estopSentAt);
    app.stats.estopSentAt = 0;
  }
  app.telemetry = t;
  app.stats.received++;
  const L = app.link;
  L.lastRx = now; L.rx.push(now); L.got++;
  if (L.lastSeq !== null && t.seq > L.lastSeq + 1) L.lost += t.seq - L.lastSeq - 1;
  if (L.lastSeq !== null && t.seq <= L.lastSeq) { L.lost = 0; L.got = 1; } // the rover restarted
  L.lastSeq = t.seq;
  if (L.stale) checkLink();
  app.samples.push(t);
  if (app.samples.length > SAMPLES_MAX) app.samples.splice(0, app.samples.length - SAMPLES_MAX);
  const last = app.track[app.track.length - 1];
  // the rover reports exactly 0, 0 while it has no trusted position: not part of the track
  const placed = t.north_m !== 0 || t.east_m !== 0;
  if (placed && (!last || Math.hypot(t.north_m - last[0], t.east_m - last[1]) > 0.2)) {
    app.track.push([t.north_m, t.east_m]);
    if (app.track.length > TRACK_MAX) app.track.splice(0, app.track.length - TRACK_MAX);
  }
  if (t.mode !== app.lastMode) {
    if (app.lastMode !== null) app.events.push({ t: t.t_s, label: t.mode, color: "#2563eb" });
    app.lastMode = t.mode;
  }
  const fs = (t.failsafes || []).join("; ");
  const codes = (t.failsafe_codes || []).filter((c) => !(t.held_after || []).includes(c)).join(" ");
  if (codes !== app.lastFailsafes) { // marked by code: short, and stable while figures change
    if (codes) app.events.push({ t: t.t_s, label: codes, color: "#dc2626" });
    app.lastFailsafes = codes;
  }
  if (app.events.length > 200) app.events.splice(0, app.events.length - 200);
  const mode = $("mode");
  mode.textContent = t.mode; mode.className = `mode ${t.mode}`;
  $("failsafe-banner").textContent = fs ? `FAILSAFE: ${fs}` : "";
  const c = t.controller;
  $("control").textContent = `control: ${c == null ? "nobody" : c === app.station ? "this console" : c}`;
  renderMission();
  app.dirty = true;
}

// ---- mission: the path the rover holds (from its status) and progress (from telemetry) -----

function onStatusPath(s) {
  const p = s.path;
  app.path = p ? { points: p.points, lookahead_m: p.lookahead_m, path_id: p.path_id, state: p.state, length_m: p.length_m } : null;
  const M = app.mission;
  // an upload is settled once the rover's status holds a path newer than the one before it
  if (M.state === "uploading" && p && p.path_id > (M.before || 0)) M.state = "none";
  renderMission();
}

function missionState() {
  const M = app.mission, t = app.telemetry, p = app.path;
  if (M.state === "refused") return ["refused", `refused: ${M.reason}`];
  if (M.state === "uploading") return ["uploading", "uploading: waiting for the rover's status to hold it"];
  if (t && t.mode === "PATH" && t.path) {
    const g = t.path, n = p ? p.points.length - 1 : "?";
    const eta = g.eta_s == null ? "no ETA (a waypoint speed of 0 ahead)" : `ETA ${fmt(g.eta_s, 0)} s`;
    // after a slide the guidance drives a slower profile: say so, and that the ETA does not know
    const slid = g.slides ? `; slid ${g.slides} time${g.slides > 1 ? "s" : ""}, driven for ` +
      `${fmt(g.lateral_accel_limit_m_s2, 2)} m/s² of lateral acceleration (the ETA assumes the configured profile)` : "";
    return ["running", `running path ${g.path_id}: segment ${g.segment + 1} of ${n}, ` +
      `${fmt(g.to_go_m, 1)} m to go, ${eta}, cross-track ${fmt(g.cross_track_m, 2)} m${slid}`];
  }
  if (app.draft.length) return ["draft", `draft: ${app.draft.length} points, not uploaded`];
  if (p && p.state === "done") return ["done", `done: path ${p.path_id} (${fmt(p.length_m, 1)} m) completed`];
  if (p && p.state === "running") return ["running", `running path ${p.path_id}`];
  if (p) return ["uploaded", `uploaded: path ${p.path_id}, ${p.points.length} points, ${fmt(p.length_m, 1)} m: PATH follows it`];
  return ["none", "no path on the rover"];
}

function renderMission() {
  const [state, text] = missionState();
  const el = $("mission");
  if (el.textContent !== text) el.textContent = text;
  if (el.dataset.state !== state) { el.className = `mission ${state}`; el.dataset.state = state; }
  if (!app.draft.length) renderRoverPath();
}

let shownPath = null, shownSegment = null;
function renderRoverPath() { // no draft: the table shows the path the rover holds
  const p = app.path, t = app.telemetry;
  const seg = t && t.mode === "PATH" && t.path ? t.path.segment : null;
  if (p === shownPath && seg === shownSegment) return;
  shownPath = p; shownSegment = seg;
  const body = $("wp-table").querySelector("tbody");
  body.innerHTML = "";
  if (!p) { $("wp-count").textContent = "0 points"; return; }
  p.points.forEach((q, i) => {
    const tr = document.createElement("tr");
    if (seg !== null && i === seg + 1) tr.className = "current"; // the waypoint ahead
    tr.innerHTML = `<td>${i + 1}</td><td>${q[0].toFixed(2)}</td><td>${q[1].toFixed(2)}</td><td>${q[2].toFixed(2)}</td><td></td>`;
    body.appendChild(tr);
  });
  $("wp-count").textContent = `${p.points.length} points (on the rover, path ${p.path_id})`;
}

function onReply(m) {
  const p = app.pending.get(m.id);
  app.pending.delete(m.id);
  app.stats.replies++;
  if (m.command === "estop" && p) app.stats.lastEstopReplyMs = performance.now() - p.sentAt;
  if (typeof m.round_trip_ms === "number" && m.mode) {
    app.link.rttMs.push(m.round_trip_ms);
    if (app.link.rttMs.length > 500) app.link.rttMs.shift();
  }
  if (m.command === "path") {
    if (m.accepted) {
      app.mission = { state: "uploading", reason: "", before: app.path ? app.path.path_id : 0 };
      app.draft = []; renderDraft();
    }
    else app.mission = { state: "refused", reason: m.reason };
    renderMission();
  }
  const setpoint = m.command === "drive" || m.command === "manual" || m.command === "heartbeat";
  if (!m.accepted) {
    showRefusal(`${m.command}: refused: ${m.reason}`);
    if (setpoint) releaseAll(`refused: ${m.reason}`);
  } else if (!setpoint) {
    hideRefusal();
  }
  if (!setpoint || !m.accepted) logReply(m);
}

function logReply(m) {
  const li = document.createElement("li");
  li.className = m.accepted ? "accepted" : "refused";
  const time = new Date().toLocaleTimeString();
  li.textContent = `${time} ${m.command}: ${m.accepted ? "accepted" : "REFUSED: " + m.reason + (m.code ? ` [${m.code}]` : "")}` +
    (m.mode ? ` (mode ${m.mode})` : "");
  const log = $("log");
  log.prepend(li);
  while (log.children.length > 60) log.lastChild.remove();
}

function showRefusal(text) { const el = $("refusal"); el.textContent = text; el.hidden = false; }
function hideRefusal() { $("refusal").hidden = true; }

function renderStatus() {
  const s = app.status, t = app.telemetry;
  const rows = [];
  const add = (k, v, bad = false) => rows.push(`<tr><td>${k}</td><td${bad ? ' class="bad"' : ""}>${v}</td></tr>`);
  if (!s) { $("status").innerHTML = "<tr><td>status</td><td>none yet (1 Hz)</td></tr>"; return; }
  const statusAge = app.statusRx ? (performance.now() - app.statusRx) / 1000 : 0;
  const old = app.link.stale || statusAge > 3;
  $("status").className = old ? "kv stale" : "kv";
  if (old) rows.push(`<tr><td>as of</td><td class="bad">${fmt(statusAge, 1)} s ago: the rover is not heard; the rest is its last status</td></tr>`);
  const esc = (x) => String(x).replace(/[&<>]/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;" })[c]);
  add("mode", esc(s.mode) + (s.estop_latched ? " (ESTOP latched: reset, then arm)" : ""), s.estop_latched);
  add("failsafes", s.failsafes.length ? s.failsafes.map(esc).join("<br>") : "none", s.failsafes.length > 0);
  add("last transition", esc(s.last_transition || "-"));
  const n = s.nav420 || {};
  const age = n.age_of_last_sample_s;
  add("NAV420", `${n.connected ? "connected" : "DISCONNECTED"}, ${fmt(n.packet_rate_hz, 0)} Hz, last sample ` +
    `${age == null ? "-" : fmt(age * 1000, 0) + " ms"} ago, checksum errors ${n.checksum_errors ?? "-"}`, !n.connected);
  const mo = s.maestro || {};
  add("Maestro", `${mo.connected ? "connected" : "DISCONNECTED"}, errors seen ${mo.errors_seen ?? "-"}, ` +
    `serial timeouts ${mo.serial_timeouts_seen ?? "-"}`, !mo.connected);
  const l = s.loop || {};
  const tri = (v) => (v ? v.map((x) => fmt(x, 0)).join(" / ") : "-");
  add("loop", `period error p50/p99/max ${tri(l.period_error_us)} us; exec ${tri(l.exec_time_us)} us; ` +
    `overruns ${l.overruns}, missed ${l.missed_periods}, ticks ${l.ticks}`);
  add(...processRow(s.process, esc));
  const a = s.adaptation || {};
  add("adaptation", `${a.enabled ? "on" : "off"}${t ? (t.adapting ? ", adapting" : ", not adapting") : ""}; ` +
    `|W| ${fmt(a.weight_norm_speed)} / ${fmt(a.weight_norm_yaw)}` +
    (a.fault ? `<br>FALL-BACK to the fixed controller: ${esc(a.fault)}` : ""), !!a.fault);
  const o = s.origin;
  add("origin", o ? `${o.lat_deg.toFixed(7)}, ${o.lon_deg.toFixed(7)} (${esc(o.source)})` : "unknown yet");
  const g = s.gps;
  add("GPS fix", g ? `${esc(g.fix)}${g.accuracy == null ? "" : `, accuracy code ${g.accuracy}`}` +
    `${g.status_word == null ? "" : `, status 0x${g.status_word.toString(16).padStart(4, "0")}`}` : "not reported", !g || g.fix !== "ok");
  if (t && o) { const [la, lo] = latLon(t.north_m, t.east_m); add("rover position", `${la.toFixed(7)}, ${lo.toFixed(7)}`); }
  add("stations", (s.stations || []).map(esc).join(", ") || "none");
  $("status").innerHTML = rows.join("");
}

// the Status's process settings, named as roverctl status names them (tools/roverctl.py)
const PROCESS_SETTINGS = [
  ["realtime", "SCHED_FIFO", (v) => `priority ${v}`],
  ["memory_locked", "memory lock", (v) => `${v}`],
  ["cpu_pinned", "CPU pin", (v) => `CPU ${v}`],
  ["cpu_latency", "wake-up latency", (v) => `${v} us`],
  ["gc_frozen", "gc freeze", (v) => `${v}`],
];

function processRow(process, esc) {
  if (!process) return ["process", "not reported (a runner that applies no process settings)"];
  const parts = [], refusals = [];
  for (const [key, name, value] of PROCESS_SETTINGS) {
    const setting = process[key] || {};
    const state = setting.state || "?";
    const shown = setting.requested == null ? "" : " " + value(setting.requested);
    parts.push(esc(`${name}${shown} ${state}`));
    if (state === "refused") refusals.push(esc(`${name}: ${setting.reason}`));
  }
  const text = parts.join(", ") + (refusals.length ? "<br>refused: " + refusals.join("; ") : "");
  return ["process", text, refusals.length > 0];
}

function renderRoversModes() { // the selected rover's mode as its telemetry says, not 1 Hz status
  for (const li of document.querySelectorAll("#rovers li")) {
    if (li.dataset.rover !== app.rover) continue;
    const t = app.telemetry, el = li.querySelector(".rmode"), h = li.querySelector(".health");
    if (app.link.stale) { li.classList.add("lost"); el.textContent = "LOST"; h.textContent = `last seen in ${t ? t.mode : "?"}`; }
    else if (t) { li.classList.remove("lost"); el.textContent = t.mode; }
  }
}

function renderRovers() {
  const ul = $("rovers");
  ul.innerHTML = "";
  for (const r of app.rovers) {
    const li = document.createElement("li");
    li.dataset.rover = r.name;
    li.className = (r.name === app.rover ? "selected " : "") + (r.alive ? "" : "gone");
    li.innerHTML = `<span class="name"></span><span class="rmode"></span><span class="dim health"></span>`;
    li.querySelector(".name").textContent = r.name;
    li.querySelector(".rmode").textContent = r.mode;
    li.querySelector(".health").textContent = r.alive ? r.health : "not seen";
    li.onclick = () => send({ type: "select", rover: r.name });
    ul.appendChild(li);
  }
  renderRoversModes();
}

// ---- controls --------------------------------------------------------------------------------

function estop() {
  app.stats.estopSentAt = performance.now();
  releaseAll("ESTOP");
  command({ type: "estop" });
}

for (const b of document.querySelectorAll("button[data-cmd]")) {
  const label = b.textContent;
  let armedUntil = 0, timer = null;
  b.addEventListener("click", () => {
    if (b.dataset.confirm) { // stops the rover or gives up control: a second click confirms
      const now = performance.now();
      if (now > armedUntil) {
        armedUntil = now + CONFIRM_MS;
        b.textContent = `confirm ${label}?`; b.classList.add("confirm");
        clearTimeout(timer);
        timer = setTimeout(() => { b.textContent = label; b.classList.remove("confirm"); armedUntil = 0; }, CONFIRM_MS);
        return;
      }
      clearTimeout(timer); armedUntil = 0; b.textContent = label; b.classList.remove("confirm");
    }
    command(JSON.parse(b.dataset.cmd));
  });
}
$("estop").addEventListener("click", estop);
$("fit").addEventListener("click", () => fitView());

document.addEventListener("keydown", (ev) => {
  if (ev.code === "Space") { ev.preventDefault(); if (!ev.repeat) estop(); return; }
  const key = DRIVE_KEYS[ev.code];
  if (!key || ev.target.tagName === "INPUT") return;
  ev.preventDefault();
  if (!app.held.has(key)) { app.held.add(key); driveTick(); }
});
document.addEventListener("keyup", (ev) => {
  const key = DRIVE_KEYS[ev.code];
  if (key) app.held.delete(key);
  if (app.held.size === 0 && !gamepadHeld()) stopDriving("keys released");
});
window.addEventListener("blur", () => { app.focused = false; releaseAll("page lost focus"); });
window.addEventListener("focus", () => { app.focused = true; });
document.addEventListener("visibilitychange", () => { if (document.hidden) releaseAll("page hidden"); });

function releaseAll(why) { app.held.clear(); stopDriving(why); }

function stopDriving(why) {
  if (app.driving) $("drive-state").textContent = `stream stopped (${why}): the rover holds on its command timeout`;
  app.driving = false; app.headingSet = null;
}

let gamepadState = { held: false, x: 0, y: 0 };
function gamepadHeld() { return gamepadState.held; }

function pollGamepad() {
  const pads = navigator.getGamepads ? Array.from(navigator.getGamepads()).filter(Boolean) : [];
  const pad = pads[0];
  if (!pad) {
    if (gamepadState.held) { gamepadState = { held: false, x: 0, y: 0 }; if (!app.held.size) stopDriving("gamepad gone"); }
    $("gamepad").textContent = "no gamepad"; return;
  }
  const dz = (v) => (Math.abs(v) < 0.12 ? 0 : v);
  const held = !!(pad.buttons[4]?.pressed || pad.buttons[5]?.pressed); // a shoulder button: dead-man
  if (pad.buttons[1]?.pressed) estop(); // B / circle
  const was = gamepadState.held;
  gamepadState = { held, x: dz(pad.axes[0] || 0), y: dz(-(pad.axes[1] || 0)) };
  $("gamepad").textContent = `gamepad ${pad.id.slice(0, 40)}: ${held ? "dead-man held" : "hold a shoulder button to drive"}`;
  if (was && !held && !app.held.size) stopDriving("dead-man released");
}

function driveTick() {
  const t = app.telemetry;
  const active = app.held.size > 0 || gamepadHeld();
  if (!active) return;
  if (!t || !app.open || document.hidden) { stopDriving("no telemetry or no link"); return; }
  const h = app.held, g = gamepadState;
  const fwd = (h.has("up") ? 1 : 0) - (h.has("down") ? 1 : 0) + g.y;
  const turn = (h.has("right") ? 1 : 0) - (h.has("left") ? 1 : 0) + g.x;
  let body;
  if (t.mode === "AUTO") {
    if (app.headingSet === null) app.headingSet = t.heading_rad;
    app.headingSet = wrapPi(app.headingSet + rad(+$("drive-turn").value) * (SETPOINT_PERIOD_MS / 1000) * Math.max(-1, Math.min(1, turn)));
    const v = +$("drive-speed").value * Math.max(-0.5, Math.min(1, fwd));
    body = { type: "drive", speed_m_s: v, heading_rad: app.headingSet };
    $("drive-state").textContent = `streaming AUTO: ${v.toFixed(2)} m/s, heading ${hdg(app.headingSet)}`;
  } else if (t.mode === "MANUAL") {
    const thr = +$("manual-throttle").value * Math.max(-1, Math.min(1, fwd));
    const st = +$("manual-steer").value * Math.max(-1, Math.min(1, turn));
    body = { type: "manual", throttle: thr, steer: st };
    $("drive-state").textContent = `streaming MANUAL: throttle ${thr.toFixed(2)}, steer ${st.toFixed(2)}`;
  } else {
    $("drive-state").textContent = `drive keys work in AUTO or MANUAL (mode is ${t.mode}): click AUTO or MANUAL first`;
    return;
  }
  app.driving = true;
  app.stats.setpointsSent++;
  command(body);
}
setInterval(driveTick, SETPOINT_PERIOD_MS);

// While no key is held, in AUTO or MANUAL, with this console in control and the page open,
// in front and linked to a rover it hears: speed 0 at the commanded heading (AUTO) or
// neutral (MANUAL) at 5 Hz, so that the mode does not lapse to HOLD before the operator's
// first key. Anything else (page hidden, closed or unfocused, socket or rover lost, another
// station in control) sends nothing, and the rover's command timeout brings HOLD.
let lastKeepAlive = 0;
function keepAlive() {
  const t = app.telemetry, now = performance.now();
  if (now - lastKeepAlive < KEEPALIVE_PERIOD_MS) return;
  if (!t || app.driving || app.held.size || gamepadHeld()) return;
  if (!app.open || document.hidden || !app.focused || app.link.stale) return;
  if (t.controller !== app.station || (t.mode !== "AUTO" && t.mode !== "MANUAL")) return;
  lastKeepAlive = now;
  app.keepalives++;
  if (t.mode === "AUTO") {
    command({ type: "drive", speed_m_s: 0, heading_rad: wrapPi(t.heading_cmd_rad) });
    $("drive-state").textContent = `AUTO kept alive by this page at speed 0, heading ${hdg(t.heading_cmd_rad)}: hold a key to drive`;
  } else {
    command({ type: "manual", throttle: 0, steer: 0 });
    $("drive-state").textContent = "MANUAL kept alive by this page at neutral: hold a key to drive";
  }
}

// ---- waypoints -------------------------------------------------------------------------------

function renderDraft() {
  renderMission();
  if (!app.draft.length) { shownPath = undefined; renderRoverPath(); return; }
  const body = $("wp-table").querySelector("tbody");
  body.innerHTML = "";
  app.draft.forEach((p, i) => {
    const tr = document.createElement("tr");
    tr.innerHTML = `<td>${i + 1}</td><td>${p[0].toFixed(2)}</td><td>${p[1].toFixed(2)}</td>` +
      `<td><input type="number" step="0.1" min="0" max="5" class="wp-speed"></td><td><button class="wp-del">x</button></td>`;
    const input = tr.querySelector("input");
    input.value = p[2];
    input.addEventListener("change", () => { app.draft[i][2] = +input.value; });
    tr.querySelector(".wp-del").onclick = () => { app.draft.splice(i, 1); renderDraft(); };
    body.appendChild(tr);
  });
  $("wp-count").textContent = `${app.draft.length} points (draft)`;
}

$("wp-upload").addEventListener("click", () => {
  command({ type: "path", points: app.draft.map((p) => [p[0], p[1], p[2]]), lookahead_m: +$("wp-lookahead").value });
});
$("wp-clear").addEventListener("click", () => { app.draft = []; renderDraft(); });
$("wp-undo").addEventListener("click", () => { app.draft.pop(); renderDraft(); });
$("wp-file").addEventListener("change", (ev) => {
  const file = ev.target.files[0];
  if (!file) return;
  file.text().then((text) => send({ type: "load", id: app.nextId++, filename: file.name, text,
    speed_m_s: +$("wp-speed").value }));
  ev.target.value = "";
});

// ---- map -------------------------------------------------------------------------------------

const map = $("map");
function sizeCanvas(c) {
  const w = Math.round(c.clientWidth), h = Math.round(c.clientHeight);
  if (c.width !== w || c.height !== h) { c.width = w; c.height = h; return true; }
  return false;
}

function fitView() {
  const pts = [[0, 0], ...app.track, ...app.draft, ...(app.path ? app.path.points.map((p) => [p[0], p[1]]) : [])];
  if (app.telemetry) pts.push([app.telemetry.north_m, app.telemetry.east_m]);
  let nmin = Infinity, nmax = -Infinity, emin = Infinity, emax = -Infinity;
  for (const [n, e] of pts) { nmin = Math.min(nmin, n); nmax = Math.max(nmax, n); emin = Math.min(emin, e); emax = Math.max(emax, e); }
  const W = map.width || 640, H = map.height || 440;
  const span = Math.max(20, (nmax - nmin) * 1.3, ((emax - emin) * 1.3 * H) / W);
  app.view = { cn: (nmin + nmax) / 2, ce: (emin + emax) / 2, mpp: span / H };
}

function toPixel(n, e) {
  const v = app.view;
  return [map.width / 2 + (e - v.ce) / v.mpp, map.height / 2 - (n - v.cn) / v.mpp];
}
function toLocal(x, y) {
  const v = app.view;
  return [v.cn - (y - map.height / 2) * v.mpp, v.ce + (x - map.width / 2) * v.mpp];
}
app.toPixel = (n, e) => { // page coordinates, for the tests
  const [x, y] = toPixel(n, e); const r = map.getBoundingClientRect();
  return [r.left + x, r.top + y];
};

map.addEventListener("click", (ev) => {
  if (!app.view) fitView();
  const r = map.getBoundingClientRect();
  const [n, e] = toLocal(ev.clientX - r.left, ev.clientY - r.top);
  app.draft.push([n, e, +$("wp-speed").value]);
  if (app.mission.state === "refused") app.mission.state = "none";
  renderDraft();
});
map.addEventListener("mousemove", (ev) => {
  if (!app.view) return;
  const r = map.getBoundingClientRect();
  const [n, e] = toLocal(ev.clientX - r.left, ev.clientY - r.top);
  app.cursor = [n, e];
  $("cursor").textContent = `cursor: N ${n.toFixed(1)} m, E ${e.toFixed(1)} m` + (origin() ? `, ${latLonText(n, e)}` : "");
});
map.addEventListener("mouseleave", () => { app.cursor = null; $("cursor").textContent = "cursor: -"; });

function origin() { const o = app.status && app.status.origin; return o || null; }
function latLon(n, e) { // roverd/geodesy.py from_local, in degrees
  const o = origin(); if (!o) return [NaN, NaN];
  const lat0 = rad(o.lat_deg), lon0 = rad(o.lon_deg);
  return [deg(lat0 + n / EARTH_RADIUS_M), deg(lon0 + e / (EARTH_RADIUS_M * Math.cos(lat0)))];
}
function latLonText(n, e) { const [la, lo] = latLon(n, e); return `${la.toFixed(7)}, ${lo.toFixed(7)}`; }
app.latLon = latLon;

map.addEventListener("wheel", (ev) => {
  ev.preventDefault();
  if (!app.view) fitView();
  app.view.mpp *= ev.deltaY > 0 ? 1.15 : 1 / 1.15;
}, { passive: false });

function niceLength(m) {
  const p = Math.pow(10, Math.floor(Math.log10(m)));
  for (const k of [1, 2, 5, 10]) if (k * p >= m) return k * p;
  return 10 * p;
}

function polyline(ctx, pts, close = false) {
  ctx.beginPath();
  pts.forEach(([n, e], i) => { const [x, y] = toPixel(n, e); i ? ctx.lineTo(x, y) : ctx.moveTo(x, y); });
  if (close) ctx.closePath();
  ctx.stroke();
}

function drawMap() {
  sizeCanvas(map);
  const ctx = map.getContext("2d");
  const W = map.width, H = map.height;
  ctx.clearRect(0, 0, W, H);
  if (!app.view) fitView();
  const t = app.telemetry;
  if (t) { // keep the rover in sight
    const [x, y] = toPixel(t.north_m, t.east_m);
    if (x < 10 || y < 10 || x > W - 10 || y > H - 10) fitView();
  }
  // grid
  const step = niceLength(app.view.mpp * 60);
  ctx.strokeStyle = "#f0f0f0"; ctx.lineWidth = 1;
  const [n0, e0] = toLocal(0, H), [n1, e1] = toLocal(W, 0);
  for (let e = Math.ceil(e0 / step) * step; e <= e1; e += step) { const [x] = toPixel(0, e); ctx.beginPath(); ctx.moveTo(x, 0); ctx.lineTo(x, H); ctx.stroke(); }
  for (let n = Math.ceil(n0 / step) * step; n <= n1; n += step) { const [, y] = toPixel(n, 0); ctx.beginPath(); ctx.moveTo(0, y); ctx.lineTo(W, y); ctx.stroke(); }
  // origin
  const [ox, oy] = toPixel(0, 0);
  ctx.strokeStyle = "#9ca3af"; ctx.beginPath(); ctx.moveTo(ox - 6, oy); ctx.lineTo(ox + 6, oy); ctx.moveTo(ox, oy - 6); ctx.lineTo(ox, oy + 6); ctx.stroke();
  // the path the rover holds (its status), the segment ahead emphasised while running
  if (app.path && app.path.points) {
    ctx.strokeStyle = "#2563eb"; ctx.lineWidth = 2; ctx.setLineDash([6, 4]);
    polyline(ctx, app.path.points); ctx.setLineDash([]);
    if (t && t.mode === "PATH" && t.path && app.path.points[t.path.segment + 1]) {
      const a = app.path.points[t.path.segment], b = app.path.points[t.path.segment + 1];
      ctx.strokeStyle = "#047857"; ctx.lineWidth = 4; polyline(ctx, [a, b]);
    }
  }
  // draft waypoints
  if (app.draft.length) {
    ctx.strokeStyle = "#f59e0b"; ctx.lineWidth = 1.5; polyline(ctx, app.draft);
    ctx.fillStyle = "#b45309"; ctx.font = "11px sans-serif";
    app.draft.forEach(([n, e], i) => { const [x, y] = toPixel(n, e); ctx.beginPath(); ctx.arc(x, y, 4, 0, 2 * Math.PI); ctx.fill(); ctx.fillText(String(i + 1), x + 6, y - 6); });
  }
  // track
  if (app.track.length > 1) { ctx.strokeStyle = "#16a34a"; ctx.lineWidth = 2; polyline(ctx, app.track); }
  if (t) {
    if (t.target_m) { // the guidance's target point
      const [tx, ty] = toPixel(t.target_m[0], t.target_m[1]);
      const [rx, ry] = toPixel(t.north_m, t.east_m);
      ctx.strokeStyle = "#c026d3"; ctx.lineWidth = 1; ctx.beginPath(); ctx.moveTo(rx, ry); ctx.lineTo(tx, ty); ctx.stroke();
      ctx.beginPath(); ctx.arc(tx, ty, 6, 0, 2 * Math.PI); ctx.stroke();
      ctx.beginPath(); ctx.moveTo(tx - 9, ty); ctx.lineTo(tx + 9, ty); ctx.moveTo(tx, ty - 9); ctx.lineTo(tx, ty + 9); ctx.stroke();
    }
    const [x, y] = toPixel(t.north_m, t.east_m);
    const h = t.heading_rad, s = 12;
    const pt = (a, r) => [x + Math.sin(h + a) * r, y - Math.cos(h + a) * r];
    ctx.beginPath(); ctx.moveTo(...pt(0, s)); ctx.lineTo(...pt(2.5, s * 0.8)); ctx.lineTo(...pt(-2.5, s * 0.8)); ctx.closePath();
    if (app.link.stale) { // the last known pose, drawn hollow and grey with its age
      ctx.setLineDash([3, 2]); ctx.strokeStyle = "#9ca3af"; ctx.lineWidth = 2; ctx.stroke(); ctx.setLineDash([]);
      ctx.fillStyle = "#dc2626"; ctx.font = "bold 12px sans-serif";
      ctx.fillText(`last known, ${(telemetryAgeMs() / 1000).toFixed(1)} s ago`, x + 14, y + 4);
    } else {
      ctx.fillStyle = t.mode === "ESTOP" ? "#dc2626" : "#111827"; ctx.fill();
    }
  }
  // north arrow and scale
  ctx.fillStyle = "#111"; ctx.strokeStyle = "#111"; ctx.lineWidth = 2;
  ctx.beginPath(); ctx.moveTo(24, 44); ctx.lineTo(24, 14); ctx.stroke();
  ctx.beginPath(); ctx.moveTo(24, 8); ctx.lineTo(18, 20); ctx.lineTo(30, 20); ctx.closePath(); ctx.fill();
  ctx.font = "bold 12px sans-serif"; ctx.fillText("N", 34, 20);
  const len = niceLength(app.view.mpp * 100), px = len / app.view.mpp;
  ctx.beginPath(); ctx.moveTo(16, H - 16); ctx.lineTo(16 + px, H - 16); ctx.moveTo(16, H - 21); ctx.lineTo(16, H - 11); ctx.moveTo(16 + px, H - 21); ctx.lineTo(16 + px, H - 11); ctx.stroke();
  ctx.font = "12px sans-serif"; ctx.fillText(`${len} m`, 20 + px, H - 12);
  if (t) {
    const text = `N ${t.north_m.toFixed(1)} m  E ${t.east_m.toFixed(1)} m  ${t.speed_m_s.toFixed(2)} m/s  heading ${hdg(t.heading_rad)}`;
    ctx.fillText(text, 60, 20);
    $("pose").textContent = `rover: ${text}` + (origin() ? `, ${latLonText(t.north_m, t.east_m)}` : "") + (app.link.stale ? " (last known)" : "");
  }
}

// ---- plots -----------------------------------------------------------------------------------

const PLOTS = [
  { id: "plot-speed", title: "speed m/s", series: [
    ["V", "#111827", (t) => t.speed_m_s], ["ref", "#2563eb", (t) => t.speed_ref_m_s], ["cmd", "#9ca3af", (t) => t.speed_cmd_m_s]] },
  { id: "plot-heading", title: "heading deg (0-360, N 0, cw)", wrap: true, range: [0, 360], ticks: [90, 180, 270], series: [
    ["psi", "#111827", (t) => deg360(t.heading_rad)], ["ref", "#2563eb", (t) => deg360(t.heading_ref_rad)], ["cmd", "#9ca3af", (t) => deg360(t.heading_cmd_rad)]] },
  { id: "plot-yaw", title: "yaw rate deg/s", series: [
    ["r", "#111827", (t) => deg(t.yaw_rate_rad_s)], ["ref", "#2563eb", (t) => deg(t.yaw_rate_ref_rad_s)]] },
  { id: "plot-inputs", title: "throttle, steering rad", series: [
    ["thr F", "#16a34a", (t) => t.throttle[0]], ["thr R", "#86efac", (t) => t.throttle[1]],
    ["steer F", "#c026d3", (t) => t.steer_rad[0]], ["steer R", "#f0abfc", (t) => t.steer_rad[1]]] },
  { id: "plot-nn", title: "network outputs", series: [
    ["nn V m/s2", "#ea580c", (t) => t.nn_speed_m_s2], ["nn r rad/s2", "#0891b2", (t) => t.nn_yaw_rad_s2]] },
  { id: "plot-weights", title: "weight norms", series: [
    ["|W| V", "#ea580c", (t) => t.weight_norm_speed], ["|W| r", "#0891b2", (t) => t.weight_norm_yaw]] },
];

function drawPlot(p, samples, t1) {
  const c = $(p.id);
  sizeCanvas(c);
  const ctx = c.getContext("2d"), W = c.width, H = c.height;
  const L = 38, R = 6, T = 16, B = 14;
  ctx.clearRect(0, 0, W, H);
  const t0 = t1 - WINDOW_S;
  let lo = Infinity, hi = -Infinity;
  for (const s of samples) for (const [, , f] of p.series) { const v = f(s); if (isFinite(v)) { lo = Math.min(lo, v); hi = Math.max(hi, v); } }
  if (!isFinite(lo)) { lo = -1; hi = 1; }
  if (hi - lo < 1e-3) { lo -= 0.5; hi += 0.5; }
  const pad = (hi - lo) * 0.08; lo -= pad; hi += pad;
  if (p.range) [lo, hi] = p.range; // a wrapped angle: a fixed scale, never stretched by the wrap
  const X = (t) => L + ((t - t0) / WINDOW_S) * (W - L - R);
  const Y = (v) => T + (1 - (v - lo) / (hi - lo)) * (H - T - B);
  ctx.strokeStyle = "#e5e7eb"; ctx.lineWidth = 1; ctx.strokeRect(L, T, W - L - R, H - T - B);
  ctx.fillStyle = "#6b7280"; ctx.font = "10px sans-serif";
  const dec = p.range ? 0 : 2;
  ctx.fillText(hi.toFixed(dec), 2, T + 8); ctx.fillText(lo.toFixed(dec), 2, H - B);
  for (const v of p.ticks || []) {
    ctx.strokeStyle = "#f3f4f6"; ctx.beginPath(); ctx.moveTo(L, Y(v)); ctx.lineTo(W - R, Y(v)); ctx.stroke();
    ctx.fillText(String(v), 2, Y(v) + 3);
  }
  if (lo < 0 && hi > 0) { ctx.strokeStyle = "#f3f4f6"; ctx.beginPath(); ctx.moveTo(L, Y(0)); ctx.lineTo(W - R, Y(0)); ctx.stroke(); }
  // mode changes (blue) and failsafes (red): every one a line; a label only where it has room
  // (two rows, never over another label; the newest wins), so repeated changes stay legible
  const shown = [];
  ctx.font = "10px sans-serif";
  for (let k = app.events.length - 1; k >= 0; k--) {
    const ev = app.events[k];
    if (ev.t < t0) break;
    const x = X(ev.t);
    ctx.strokeStyle = ev.color; ctx.setLineDash([3, 3]); ctx.beginPath(); ctx.moveTo(x, T); ctx.lineTo(x, H - B); ctx.stroke(); ctx.setLineDash([]);
    const text = ev.label.slice(0, 22), w = ctx.measureText(text).width + 4;
    const lx = Math.min(x + 2, W - R - w);
    for (const row of [0, 1]) {
      if (shown.some((o) => o.row === row && lx < o.x + o.w && o.x < lx + w)) continue;
      shown.push({ x: lx, w, row, text });
      ctx.fillStyle = "rgba(255,255,255,0.85)"; ctx.fillRect(lx - 1, T + 2 + 11 * row, w, 11);
      ctx.fillStyle = ev.color; ctx.fillText(text, lx, T + 11 + 11 * row);
      break;
    }
  }
  app.plotLabels = app.plotLabels || {};
  app.plotLabels[p.id] = shown;
  // at most about one sample per pixel column: the cost of a frame stays bounded
  const stride = Math.max(1, Math.floor(samples.length / (W - L - R)));
  for (const [, color, f] of p.series) {
    ctx.strokeStyle = color; ctx.lineWidth = 1.3; ctx.beginPath();
    let prev = null;
    for (let k = 0; k < samples.length; k += stride) {
      const s = samples[k];
      const v = f(s); if (!isFinite(v)) { prev = null; continue; }
      const x = X(s.t_s), y = Y(v);
      if (prev === null || (p.wrap && Math.abs(v - prev) > 180)) ctx.moveTo(x, y); else ctx.lineTo(x, y);
      prev = v;
    }
    ctx.stroke();
  }
  let lx = L + 4;
  ctx.font = "bold 11px sans-serif"; ctx.fillStyle = "#111"; ctx.fillText(p.title, lx, 11); lx += ctx.measureText(p.title).width + 10;
  ctx.font = "10px sans-serif";
  for (const [name, color] of p.series) { ctx.fillStyle = color; ctx.fillText(name, lx, 11); lx += ctx.measureText(name).width + 8; }
}

function drawPlots() { // (the page's figures for the tests: the label boxes each plot drew)
  const t = app.telemetry;
  if (!t) return;
  const t1 = t.t_s, t0 = t1 - WINDOW_S;
  let i = app.samples.length - 1;
  while (i > 0 && app.samples[i - 1].t_s >= t0) i--;
  const window = app.samples.slice(Math.max(0, i));
  for (const p of PLOTS) drawPlot(p, window, t1);
}

// ---- frame loop: draw whatever arrived since the last frame ---------------------------------

let lastStatusDraw = 0;
function frame(now) {
  pollGamepad();
  if (app.dirty) {
    app.dirty = false;
    const t0 = performance.now();
    drawMap();
    drawPlots();
    app.stats.drawMs.push(performance.now() - t0);
    if (app.stats.drawMs.length > 2000) app.stats.drawMs.shift();
    const t = app.telemetry;
    const s = app.stats;
    s.frames++;
    if (s.drawnSeq && t.seq > s.drawnSeq + 5) s.behind++; // more than 5 samples in one frame
    s.drawnSeq = t.seq;
    s.lastLagMs = performance.now() - t._rx; // received -> drawn
    s.lagMs.push(s.lastLagMs); if (s.lagMs.length > 2000) s.lagMs.shift();
    s.frameTimes.push(now); if (s.frameTimes.length > 2000) s.frameTimes.shift();
    const recent = s.frameTimes.filter((x) => x > now - 1000).length;
    $("rate").textContent = `drawing ${recent} frames/s, telemetry seq ${t.seq}`;
    if (now - lastStatusDraw > 500) { renderStatus(); lastStatusDraw = now; }
  } else if (!app.telemetry) {
    drawMap();
  }
  requestAnimationFrame(frame);
}

setInterval(checkLink, LINK_CHECK_MS);
renderStatus();
renderDraft();
connect();
requestAnimationFrame(frame);
