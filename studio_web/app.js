// Repositioning Studio page: panels around the embedded viser 3D view.
// Reads the live state from /ws/state (20 Hz), acts through the REST API.
"use strict";

const JOINTS = [];
for (const side of ["left", "right"]) for (let i = 1; i <= 7; i++) JOINTS.push(`${side} j${i}`);

const params = new URLSearchParams(location.search);
const token = params.get("token") || sessionStorage.getItem("studio-token") || "";
if (token) sessionStorage.setItem("studio-token", token);

function newClientId() {
  const bytes = new Uint8Array(9);
  crypto.getRandomValues(bytes);
  return "c" + Array.from(bytes, (b) => b.toString(16).padStart(2, "0")).join("");
}
const clientId = sessionStorage.getItem("studio-client-id") || newClientId();
sessionStorage.setItem("studio-client-id", clientId);
const clientLabel = `${navigator.platform || "browser"} ${clientId.slice(1, 5)}`;

const $ = (id) => document.getElementById(id);
let config = null;
let state = null;

// ------------------------------------------------------------------ helpers
let messages = 0;
function toast(text, kind = "error") {
  if (kind === "error") {  // a toast lasts seconds; the last error stays readable (and testable)
    const last = $("last-message");
    last.dataset.count = String(++messages);
    last.textContent = `last error: ${text}`;
  }
  const el = document.createElement("div");
  el.className = `toast ${kind}`;
  el.textContent = text;
  $("toasts").appendChild(el);
  setTimeout(() => el.remove(), kind === "error" ? 5000 : 2000);
}

// a form field that must hold a whole number: it, or null after a one-line refusal ("1e3", "2.5"
// and a blank field are refused, not read as 1, 2 or a default)
function wholeNumberField(id, what, min, max) {
  const raw = $(id).value.trim();
  const value = Number(raw);
  if (raw === "" || !Number.isInteger(value) || value < min || value > max) {
    toast(`${what} must be a whole number from ${min} to ${max}${raw === "" ? " (the field is empty)" : `, not ${raw}`}`);
    return null;
  }
  return value;
}

class ApiError extends Error {
  constructor(message, status) { super(message); this.status = status; }
}

// GET without a body, POST with one; a refusal shows its one-line message (unless quiet) and throws
async function api(path, body, { quiet = false } = {}) {
  const headers = { "X-Studio-Client": clientId };
  if (token) headers.Authorization = `Bearer ${token}`;
  const init = { method: body === undefined ? "GET" : "POST", headers };
  if (body !== undefined) {
    headers["Content-Type"] = "application/json";
    init.body = JSON.stringify(body);
  }
  const response = await fetch(path, init);
  let data = null;
  try { data = await response.json(); } catch (_) { /* empty body */ }
  if (!response.ok) {
    const message = (data && data.error) || `${response.status} ${response.statusText}`;
    if (!quiet) toast(message);
    throw new ApiError(message, response.status);
  }
  return data;
}

function wsUrl(path, extra = {}) {
  const url = new URL(path, location.href);
  url.protocol = location.protocol === "https:" ? "wss:" : "ws:";
  if (token) url.searchParams.set("token", token);
  for (const [k, v] of Object.entries(extra)) url.searchParams.set(k, v);
  return url.toString();
}

// ------------------------------------------------------------------ actions
const actions = {
  toggle_mode: () => api("/api/mode", { mode: "toggle" }),
  set_mode: (mode) => api("/api/mode", { mode }),
  record_start: () => {
    const untilStop = $("record-until-stop").checked;
    const steps = untilStop ? null : wholeNumberField("record-steps", "steps", 1, 72000);
    if (!untilStop && steps === null) return Promise.resolve();  // refused above; nothing starts
    const body = { max_steps: steps };
    if ($("record-reset").checked) body.reset_scene = true;
    return api("/api/record/start", body).then((r) => toast(`recording ${r.episode_id}`, "info"));
  },
  record_stop: () => api("/api/record/stop", {}).then((r) => toast(`saved ${r.last_episode_id} (${r.steps} steps)`, "info")),
  takeover: () => {
    const run = state && state.autonomy;
    const path = run && run.driver === "operator" ? "/api/autonomy/handback" : "/api/autonomy/takeover";
    return api(path, {}).then((t) => toast(t.driver === "operator" ? "you drive (O hands back)" : "the policy drives", "info"));
  },
  help: () => toggleHelp(),
};

function toggleHelp(show) {
  const overlay = $("help-overlay");
  overlay.hidden = show === undefined ? !overlay.hidden : !show;
}

// the view shown: "live" (teleoperation) or "episodes" (review); episodes.js switches it
let currentView = "live";

function runAction(name, event) {
  const action = actions[name];
  // not every action is a request (help toggles the overlay): a plain value is a settled promise
  if (action) Promise.resolve().then(() => action(event)).catch(() => {});
}

document.addEventListener("keydown", (event) => {
  if (event.ctrlKey || event.metaKey || event.altKey) return;
  const target = event.target;
  const typing = target && (target.tagName === "TEXTAREA" || target.tagName === "SELECT" || target.isContentEditable ||
    (target.tagName === "INPUT" && ["text", "number", "search", "password", "email", "range"].includes(target.type)));
  if (typing) return;
  if (event.key === "Escape") { toggleHelp(false); return; }
  const key = event.key.length === 1 ? event.key.toUpperCase() : event.key;
  const binding = (config ? config.keys : []).find((k) => k.key === key && (k.view === "any" || k.view === currentView));
  if (!binding) return;
  event.preventDefault();
  if (event.repeat && !binding.action.startsWith("review_step")) return;  // holding an arrow scrubs
  runAction(binding.action, event);
});

$("help-button").onclick = () => toggleHelp();
$("help-close").onclick = () => toggleHelp(false);
// a click outside the box (on the dimmed page) closes it too
$("help-overlay").addEventListener("click", (event) => { if (event.target === $("help-overlay")) toggleHelp(false); });
$("record-start").onclick = () => actions.record_start().catch(() => {});
$("record-stop").onclick = () => actions.record_stop().catch(() => {});
$("mode-soft").onclick = () => actions.set_mode("soft").catch(() => {});
$("mode-hard").onclick = () => actions.set_mode("hard").catch(() => {});
$("take-control").onclick = () => {
  const force = state && state.control.holder && state.control.holder !== clientId;
  if (force && !confirm(`Take over control from ${state.control.holder_label || state.control.holder}?`)) return;
  api("/api/control/take", { client_id: clientId, label: clientLabel, force: !!force }).catch(() => {});
};
$("release-control").onclick = () => api("/api/control/release", { client_id: clientId, label: clientLabel }).catch(() => {});
$("bed-height").oninput = () => { $("bed-height-value").textContent = `${parseFloat($("bed-height").value).toFixed(1)} cm`; };
$("bed-apply").onclick = () => api("/api/bed_height", { bed_height_cm: parseFloat($("bed-height").value) }).catch(() => {});
$("scene-reset").onclick = () => api("/api/reset", {}).catch(() => {});
$("pose-calibrate").onclick = () => api("/api/pose/calibrate", {}).then(() => toast("pose stream calibrated", "info")).catch(() => {});
let pendingSource = null;  // while a source change is on its way, the state stream must not undo the click
let policyChosen = false;  // "policy" picked, not yet Run
for (const radio of document.querySelectorAll("input[name=source]")) {
  radio.onchange = () => {
    if (!radio.checked) return;
    policyChosen = radio.value === "policy";  // the policy starts with Run (autonomy.js), not by selecting it
    if (policyChosen) { render(state); return; }
    pendingSource = radio.value;
    api("/api/source", { source: radio.value })
      .catch(() => {})
      .finally(() => { pendingSource = null; render(state); });
  };
}

// ------------------------------------------------------------------- render
function deg(rad) { return (rad * 180 / Math.PI).toFixed(1); }

function buildJointTable() {
  const body = $("joints").tBodies[0];
  for (const name of JOINTS) {
    const row = body.insertRow();
    row.insertCell().textContent = name;
    for (let i = 0; i < 3; i++) row.insertCell().className = "num";
  }
}

let wasRecording = false;  // the last state's: a recording that ends is announced once

function render(s) {
  if (!s) return;
  const mode = s.impedance_mode;
  const badge = $("mode-badge");
  badge.textContent = mode.toUpperCase();
  badge.className = `badge mode-${mode}`;
  badge.dataset.mode = mode;
  $("mode-soft").classList.toggle("active", s.operator_mode === "soft");
  $("mode-hard").classList.toggle("active", s.operator_mode === "hard");

  const rec = s.recording_state;
  const recBadge = $("rec-badge");
  recBadge.dataset.recording = String(s.recording);
  if (s.recording) {
    recBadge.textContent = `● REC ${rec.steps}${rec.max_steps ? "/" + rec.max_steps : ""}`;
    recBadge.className = "badge rec-on";
  } else {
    recBadge.textContent = "not recording";
    recBadge.className = "badge rec-off";
  }
  if (wasRecording && !s.recording && rec.last_episode_id && rec.last_end_reason !== "stopped") {
    // ended by something else than Stop (the bed, a reset, another source, its own end): say so
    const why = { finished: "its steps are done", reset: "the scene was reset", "source changed": "the source changed" };
    toast(`recording ended — ${why[rec.last_end_reason] || rec.last_end_reason}: saved ${rec.last_episode_id} ` +
      `(${rec.steps} steps)`, rec.last_end_reason === "write failed" ? "error" : "info");
  }
  wasRecording = s.recording;
  $("rec-detail").textContent = rec.last_error ? `error: ${rec.last_error}`
    : rec.last_episode_id ? `last: ${rec.last_episode_id}` : "";
  $("rec-detail").dataset.lastEpisode = rec.last_episode_id || "";

  $("source-badge").textContent = `source: ${s.source}${s.source_done ? " (done)" : ""}`;
  const shownSource = pendingSource || (policyChosen ? "policy" : s.source);
  for (const radio of document.querySelectorAll("input[name=source]")) radio.checked = radio.value === shownSource;

  const holder = s.control.holder;
  const mine = holder === clientId;
  $("control-status").textContent = holder === null ? "control: free"
    : mine ? "control: you drive" : `control: ${s.control.holder_label || holder} drives — you watch`;
  $("control-status").dataset.state = holder === null ? "free" : mine ? "mine" : "other";
  $("control-status").dataset.refused = String(s.control.refused_actions);
  $("control-status").title = s.control.last_refusal ? `${s.control.refused_actions} action(s) refused while ` +
    `another browser held control; last: ${s.control.last_refusal}` : "";
  $("take-control").hidden = mine;
  $("take-control").textContent = holder === null ? "Take control" : "Take over";
  $("release-control").hidden = !mine;
  document.body.classList.toggle("watching", holder !== null && !mine);

  if (document.activeElement !== $("bed-height")) {
    $("bed-height").value = s.bed_height_cm;
    $("bed-height-value").textContent = `${s.bed_height_cm.toFixed(1)} cm`;
  }

  const ps = s.pose_stream;
  const st = ps.status || {};
  $("pose-status").textContent = `${ps.connections} sender(s) · ` +
    (st.sender ? `driven by ${st.sender} · ` : "") +
    (st.calibrated ? "calibrated" : "not calibrated") + (st.stale === false ? " · live" : " · holding") +
    (st.frames !== undefined ? ` · ${st.frames} frames` : "") +
    (st.calibrated ? (st.torso_relative ? " · arms vs torso" : " · arms vs world (no torso segment)") : "") +
    (st.clipped_fraction ? Object.entries(st.clipped_fraction).filter(([, f]) => f >= 0.5)
      .map(([joint, f]) => ` · ${joint} at its limit ${Math.round(100 * f)}%`).join("") : "");

  const rows = $("joints").tBodies[0].rows;
  for (let i = 0; i < rows.length && i < s.joint_angles_rad.length; i++) {
    rows[i].cells[1].textContent = deg(s.joint_angles_rad[i]);
    rows[i].cells[2].textContent = deg(s.joint_targets_rad[i]);
    rows[i].cells[3].textContent = s.joint_torques_nm[i].toFixed(2);
  }

  const l = s.loop;
  const f = (v, d = 1) => (v === null || v === undefined ? "–" : v.toFixed(d));
  $("loop-stats").textContent = `step ${s.step} · t ${s.time_s.toFixed(1)} s · period p99 ${f(l.control_period_ms_p99)} ms · ` +
    `missed ${l.missed_deadlines} · pose latency p50 ${f(l.pose_latency_ms_p50)} / p99 ${f(l.pose_latency_ms_p99)} ms · ` +
    `3D ${f(l.scene_updates_per_s, 0)} fps · ${s.viewers.pages} page(s), ${s.viewers.views_3d} 3D view(s)`;
  if (s.last_error) $("loop-stats").textContent += ` · ${s.last_error}`;

  const review = s.review || { active: false };
  $("review-banner").hidden = !review.active;
  document.body.dataset.review = review.active ? review.episode_id : "";
  if (review.active) {
    $("review-banner-text").textContent = `episode ${review.episode_id} · step ${review.step} / ${review.steps - 1}` +
      (review.client_id === clientId ? "" : " (replayed by another browser)");
  }
  if (typeof onStateForEpisodes === "function") onStateForEpisodes(s);
  if (typeof onStateForAutonomy === "function") onStateForAutonomy(s);
}

function renderImages(images) {
  if (!images) return;
  if (images.left) $("eye-left").src = images.left;
  if (images.right) $("eye-right").src = images.right;
}

// ---------------------------------------------------------------- streaming
let backoffMs = 250;
let stateSocket = null;
function sendOnState(message) {  // small messages to the server on the state socket (the replay's row)
  if (stateSocket && stateSocket.readyState === WebSocket.OPEN) stateSocket.send(JSON.stringify(message));
}
function connectState() {
  const ws = new WebSocket(wsUrl("/ws/state", { client_id: clientId }));
  stateSocket = ws;
  ws.onopen = () => {
    backoffMs = 250;
    $("conn-status").textContent = "live";
    $("conn-status").className = "conn-up";
  };
  ws.onmessage = (event) => {
    const message = JSON.parse(event.data);
    if (message.type === "state") {
      state = message;
      render(message);
      renderImages(message.images);
    } else if (message.type === "key") {  // a 3D-view hotkey of the Episodes view, relayed by the server
      const binding = (config ? config.keys : []).find((k) => k.action === message.code);
      if (binding && (binding.view === "any" || binding.view === currentView)) runAction(message.code);
    } else if (message.type === "error") {
      toast(message.error);
    }
  };
  ws.onclose = () => {
    $("conn-status").textContent = "disconnected — retrying";
    $("conn-status").className = "conn-down";
    setTimeout(connectState, backoffMs);
    backoffMs = Math.min(backoffMs * 2, 5000);
  };
}

function viserSrc(cfg) {
  // The websocket path names this tab's client id, so the server can pair the 3D view
  // with the control lock (see studio/server/scene.py).
  if (cfg.viser_via_proxy) {
    const ws = wsUrl(`/viser/ws/${clientId}`);
    return `/viser/?websocket=${encodeURIComponent(ws)}` + (token ? `&token=${encodeURIComponent(token)}` : "");
  }
  const host = location.hostname.includes(":") ? `[${location.hostname}]` : location.hostname;
  const base = `${host}:${cfg.viser_port}`;
  return `http://${base}/?websocket=${encodeURIComponent(`ws://${base}/c/${clientId}`)}`;
}

function fillHelp(cfg) {
  const body = $("help-keys").tBodies[0];
  for (const k of cfg.keys) {
    const row = body.insertRow();
    const names = { " ": "Space", ArrowLeft: "←", ArrowRight: "→" };
    row.insertCell().innerHTML = `<kbd>${names[k.key] || k.key}</kbd>`;
    row.insertCell().textContent = k.description;
    row.insertCell().textContent = k.also_in_3d_view ? "page + 3D" : "page";
    row.insertCell().textContent = k.view === "any" ? "" : k.view === "episodes" ? "Episodes view" : "Live view";
  }
}

async function main() {
  buildJointTable();
  config = await api("/api/config");
  fillHelp(config);
  $("bed-height").min = config.bed_height_range_cm[0];
  $("bed-height").max = config.bed_height_range_cm[1];
  $("record-steps").value = config.default_episode_steps;
  const phone = new URL("/phone", location.href);
  phone.searchParams.set("client_id", clientId);
  if (token) phone.searchParams.set("token", token);
  $("phone-link").href = phone.toString();
  $("viser-frame").src = viserSrc(config);
  connectState();
}

main().catch((err) => toast(`could not start: ${err.message}`));
