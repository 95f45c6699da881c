// The Episodes view: the library (filtered, sorted, paged by the server), one episode's review
// (timeline, eye images, plots, labels) and its replay in the 3D view.
// Uses app.js's globals: $, api, toast, state, config, clientId, token, actions, currentView, sendOnState.
"use strict";

const STEP_HZ = 20;
const SEEK_PERIOD_MS = 50;  // the 3D replay follows the slider at most this often
const COLORS = ["#4e79a7", "#59a14f", "#9c755f", "#f28e2b", "#edc948", "#bab0ac", "#e15759",
  "#76b7b2", "#ff9da7", "#af7aa1", "#d37295", "#8cd17d", "#b6992d", "#499894"];

const ep = {
  query: { status: "live", sort: "created", order: "asc", offset: 0, limit: 50 },
  page: null,
  detail: null,
  series: null,
  step: 0,
  playing: false,
  lastTick: null,
  carry: 0,
  replay: "off",  // "starting" | "mine" | "off"
  undo: null,
  plots: [],
  dragBoundary: null,
  seekSent: 0,
  seekTimer: null,
  images: { left: { busy: false, want: null }, right: { busy: false, want: null } },
  loadSerial: 0,
  ending: false,
};

// ------------------------------------------------------------------ view switching
const PANELS = { live: "panel", episodes: "episodes-panel", jobs: "jobs-panel" };
const viewShown = [];  // functions called with the view each time one is shown (jobs.js adds its own)

function showView(view) {
  if (view === currentView) return;
  const left = currentView;
  currentView = view;
  for (const tab of document.querySelectorAll(".tab")) tab.classList.toggle("active", tab.dataset.view === view);
  for (const [name, id] of Object.entries(PANELS)) $(id).hidden = name !== view;
  document.body.dataset.view = view;
  if (view === "episodes") loadPage().catch(() => {});
  if (left === "episodes") {
    pause();
    endReplay();
  }
  for (const fn of viewShown) fn(view);
}
for (const tab of document.querySelectorAll(".tab")) tab.onclick = () => showView(tab.dataset.view);
$("review-leave").onclick = () => {
  if (currentView === "episodes") showView("live"); else endReplay(true);
};

// ------------------------------------------------------------------ the library table
function queryString(extra = {}) {
  const params = new URLSearchParams();
  for (const [k, v] of Object.entries({ ...ep.query, ...extra })) {
    if (v !== "" && v !== null && v !== undefined) params.set(k, v);
  }
  return params.toString();
}

function readFilters() {
  const value = (id) => $(id).value.trim();
  Object.assign(ep.query, {
    source: value("f-source"), success: value("f-success"), split: value("f-split"), tag: value("f-tag"),
    bed_height_min_cm: value("f-bed-min"), bed_height_max_cm: value("f-bed-max"), status: value("f-status"),
    text: value("f-text"), offset: 0,
  });
}

let filterTimer = null;
for (const id of ["f-source", "f-success", "f-split", "f-tag", "f-status", "f-bed-min", "f-bed-max", "f-text"]) {
  const el = $(id);
  const apply = () => { readFilters(); loadPage().catch(() => {}); };
  el.onchange = apply;
  if (el.type === "search" || el.type === "number") {
    el.oninput = () => { clearTimeout(filterTimer); filterTimer = setTimeout(apply, 250); };
  }
}

for (const th of document.querySelectorAll("#episodes-table th[data-sort]")) {
  th.onclick = () => {
    const column = th.dataset.sort;
    ep.query.order = ep.query.sort === column && ep.query.order === "asc" ? "desc" : "asc";
    ep.query.sort = column;
    ep.query.offset = 0;
    loadPage().catch(() => {});
  };
}
$("page-prev").onclick = () => {
  ep.query.offset = Math.max(0, ep.query.offset - ep.query.limit);
  loadPage().catch(() => {});
};
$("page-next").onclick = () => {
  if (ep.page && ep.query.offset + ep.query.limit < ep.page.total) {
    ep.query.offset += ep.query.limit;
    loadPage().catch(() => {});
  }
};

function fillOptions(select, values) {
  const current = select.value;
  const known = new Set(Array.from(select.options, (o) => o.value));
  for (const v of values) {
    if (known.has(v)) continue;
    const option = document.createElement("option");
    option.value = v;
    option.textContent = v;
    select.appendChild(option);
  }
  select.value = current;
}

function successText(success) { return success === true ? "yes" : success === false ? "no" : "–"; }

async function loadPage() {
  const page = await api(`/api/episodes?${queryString()}`);
  ep.page = page;
  fillOptions($("f-source"), page.sources || []);
  fillOptions($("f-tag"), page.tags || []);
  const table = $("episodes-table");
  table.dataset.total = String(page.total);
  const body = table.tBodies[0];
  body.textContent = "";
  for (const s of page.episodes) {
    const row = body.insertRow();
    row.dataset.id = s.id;
    row.classList.toggle("selected", ep.detail !== null && ep.detail.summary.id === s.id);
    row.classList.toggle("trashed", s.deleted);
    const l = s.labels;
    const cells = [s.id, s.created.replace("T", " ").slice(0, 19), s.source, s.bed_height_cm.toFixed(1), s.steps,
      s.duration_s.toFixed(1), s.deleted ? "trashed" : s.status, successText(l.success), l.split || "–",
      (l.tags || []).join(", "), l.notes.slice(0, 40)];
    for (const text of cells) row.insertCell().textContent = String(text);
    row.cells[7].className = l.success === true ? "success-yes" : l.success === false ? "success-no" : "";
    row.onclick = () => selectEpisode(s.id).catch(() => {});
  }
  for (const th of table.tHead.rows[0].cells) {
    th.classList.toggle("sorted-asc", th.dataset.sort === ep.query.sort && ep.query.order === "asc");
    th.classList.toggle("sorted-desc", th.dataset.sort === ep.query.sort && ep.query.order === "desc");
  }
  const first = page.total ? page.offset + 1 : 0;
  $("page-info").textContent = `${first}–${page.offset + page.episodes.length} of ${page.total}`;
  $("episodes-count").textContent = `${page.total} match`;
  table.dataset.loaded = String(++ep.loadSerial);
  return page;
}

// ------------------------------------------------------------------ one episode
async function selectEpisode(id, { step = 0 } = {}) {
  pause();
  const [detail, series] = await Promise.all([
    api(`/api/episodes/${encodeURIComponent(id)}`),
    api(`/api/episodes/${encodeURIComponent(id)}/series?max_points=4000`),
  ]);
  ep.detail = detail;
  ep.series = series;
  ep.undo = null;
  $("label-undo").disabled = true;
  for (const row of $("episodes-table").tBodies[0].rows) row.classList.toggle("selected", row.dataset.id === id);
  $("review-card").hidden = false;
  $("review-card").dataset.episode = id;
  $("review-id").textContent = id;
  const download = new URL(detail.download_url, location.href);
  if (token) download.searchParams.set("token", token);
  $("review-download").href = download.toString();
  $("review-step").max = String(Math.max(0, detail.summary.steps - 1));
  buildPlots();  // first: the labels' lift band is drawn on this episode's plots, not the last one's
  for (const id of ["label-tags", "label-notes"]) $(id).classList.remove("invalid");  // another episode's edit
  renderLabels();
  await startReplay(id, step);
  setStep(step, { force: true });
}

function replayRefusal() {
  if (!state) return "waiting for the studio's state";
  if (state.recording) return "recording: the 3D view stays live until the recording stops";
  const holder = state.control.holder;
  if (holder !== null && holder !== clientId) return "another browser drives: the 3D view stays live (plots and images work)";
  const review = state.review || {};
  if (review.active && review.client_id !== clientId) return "another browser is replaying an episode in the 3D view";
  return null;
}

async function startReplay(id, step) {
  const refusal = replayRefusal();
  if (refusal) {
    ep.replay = "off";
    $("replay-note").textContent = refusal;
    return;
  }
  ep.replay = "starting";
  try {
    await api("/api/review/replay", { episode_id: id, step }, { quiet: true });
    ep.replay = "mine";
    ep.replaySeen = false;
    $("replay-note").textContent = "replayed in the 3D view (the live robot holds still)";
  } catch (err) {
    ep.replay = "off";
    $("replay-note").textContent = `3D view stays live: ${err.message}`;
  }
}

function endReplay(always = false) {
  const review = state && state.review;
  if (ep.replay !== "mine" && !(always && review && review.active)) return;
  ep.replay = "off";
  api("/api/review/end", {}).catch(() => {});
}

// the state frame: a replay ended elsewhere (another browser took control, the scene was left)
function onStateForEpisodes(s) {
  const review = s.review || {};
  if (review.active && review.client_id === clientId && ep.replay === "off" && !ep.ending) {
    ep.ending = true;  // this tab's replay from before a reload: end it
    api("/api/review/end", {}).catch(() => {}).finally(() => { ep.ending = false; });
  }
  const shownMine = review.active && review.client_id === clientId;
  if (ep.replay === "mine" && shownMine) ep.replaySeen = true;
  // ended elsewhere: only once a frame has shown it (a frame sent before it began says nothing)
  if (ep.replay === "mine" && ep.replaySeen && !shownMine) {
    ep.replay = "off";
    if (currentView === "episodes") $("replay-note").textContent = "the 3D replay ended; select the episode to replay it again";
  }
}

// ------------------------------------------------------------------ timeline
function steps() { return ep.detail ? ep.detail.summary.steps : 0; }

function setStep(step, { force = false } = {}) {
  if (!ep.detail) return;
  const n = steps();
  const clamped = Math.min(Math.max(Math.round(step), 0), Math.max(0, n - 1));
  if (clamped === ep.step && !force) return;
  ep.step = clamped;
  const slider = $("review-step");
  slider.value = String(clamped);
  slider.dataset.step = String(clamped);
  const row = ep.series ? ep.series.row.findIndex((r) => r >= clamped) : -1;
  // from the episode's first step (one recorded without a reset starts at the simulation's clock)
  const time = row >= 0 ? ep.series.time_s[row] - ep.series.time_s[0] : 0;
  $("review-step-text").textContent = `step ${clamped} / ${n - 1} · ${time.toFixed(2)} s`;
  loadImage("left", clamped);
  loadImage("right", clamped);
  loadTelemetry(clamped);
  for (const plot of ep.plots) plot.redraw(false, false);
  if (ep.replay === "mine") seekReplay();
}

function seekReplay() {  // latest wins, at most every SEEK_PERIOD_MS
  const now = performance.now();
  const wait = ep.seekSent + SEEK_PERIOD_MS - now;
  if (wait <= 0) {
    ep.seekSent = now;
    sendOnState({ type: "review_seek", step: ep.step });
  } else if (!ep.seekTimer) {
    ep.seekTimer = setTimeout(() => { ep.seekTimer = null; seekReplay(); }, wait);
  }
}

function imageUrl(eye, step) {
  return `/api/episodes/${encodeURIComponent(ep.detail.summary.id)}/image?step=${step}&eye=${eye}`;
}

function loadImage(eye, step) {  // one request per eye in flight; the newest wanted step wins
  const slot = ep.images[eye];
  slot.want = step;
  if (slot.busy) return;
  const img = $(eye === "left" ? "review-left" : "review-right");
  const next = () => {
    if (slot.want === null || !ep.detail) { slot.busy = false; return; }
    const wanted = slot.want;
    slot.want = null;
    slot.busy = true;
    img.onload = () => { img.dataset.step = String(wanted); next(); };
    img.onerror = () => { slot.busy = false; };
    img.src = imageUrl(eye, wanted);
  };
  next();
}

function loadTelemetry(step) {  // a policy run's attention points at the step, drawn over the eyes
  const left = $("review-points-left"), right = $("review-points-right");
  if (!ep.series || !ep.series.policy) { left.textContent = ""; right.textContent = ""; return; }
  const slot = ep.images.telemetry || (ep.images.telemetry = { busy: false, want: null });
  slot.want = step;
  if (slot.busy) return;
  const next = () => {
    if (slot.want === null || !ep.detail) { slot.busy = false; return; }
    const wanted = slot.want;
    slot.want = null;
    slot.busy = true;
    api(`/api/episodes/${encodeURIComponent(ep.detail.summary.id)}/telemetry?step=${wanted}`).then((r) => {
      const t = r.telemetry || {};
      drawPoints(left, t.points_current_px, t.points_predicted_px);
      drawPoints(right, t.points_right_px, null);
      left.dataset.step = String(wanted);
    }).catch(() => {}).finally(next);
  };
  next();
}

function play() {
  if (!ep.detail) return;
  if (ep.step >= steps() - 1) setStep(0);
  ep.playing = true;
  ep.lastTick = null;
  ep.carry = 0;
  $("play").textContent = "⏸ pause";
  $("play").dataset.playing = "true";
  requestAnimationFrame(tick);
}

function pause() {
  ep.playing = false;
  $("play").textContent = "▶ play";
  $("play").dataset.playing = "false";
}

function tick(now) {
  if (!ep.playing) return;
  if (ep.lastTick !== null) {
    ep.carry += ((now - ep.lastTick) / 1000) * STEP_HZ * parseFloat($("review-speed").value);
    const advance = Math.floor(ep.carry);
    if (advance > 0) {
      ep.carry -= advance;
      setStep(ep.step + advance);
      if (ep.step >= steps() - 1) { pause(); return; }
    }
  }
  ep.lastTick = now;
  requestAnimationFrame(tick);
}

$("review-step").oninput = () => { pause(); setStep(parseInt($("review-step").value, 10)); };
$("play").onclick = () => (ep.playing ? pause() : play());
$("step-back").onclick = () => { pause(); setStep(ep.step - 1); };
$("step-forward").onclick = () => { pause(); setStep(ep.step + 1); };

// ------------------------------------------------------------------ plots (uPlot)
function boundaryStep() {
  if (!ep.detail) return null;
  const labelled = ep.detail.summary.labels.phase_boundary_step;
  if (ep.dragBoundary !== null) return ep.dragBoundary;
  return labelled !== null && labelled !== undefined ? labelled : ep.detail.proposal.boundary_step;
}

function markersPlugin(withBoundary) {
  // the step cursor (and on the wrist plot the reach→lift boundary) as vertical lines
  return {
    hooks: {
      draw: [(u) => {
        const ctx = u.ctx;
        const line = (x, color, dash) => {
          const px = u.valToPos(x, "x", true);
          ctx.save();
          ctx.strokeStyle = color;
          ctx.lineWidth = 2 * devicePixelRatio;
          ctx.setLineDash(dash);
          ctx.beginPath();
          ctx.moveTo(px, u.bbox.top);
          ctx.lineTo(px, u.bbox.top + u.bbox.height);
          ctx.stroke();
          ctx.restore();
        };
        const boundary = boundaryStep();
        if (withBoundary && boundary !== null) line(boundary, "#e0742b", [6, 4]);
        line(ep.step, "#ffffff", []);
        if (u.root.parentElement) u.root.parentElement.dataset.cursorStep = String(ep.step);  // null once destroyed
      }],
    },
  };
}

function plotClicks(u, withBoundary) {
  const stepAt = (event) => Math.round(u.posToVal(event.offsetX, "x"));
  u.over.addEventListener("mousedown", (event) => {
    const boundary = boundaryStep();
    if (withBoundary && boundary !== null && Math.abs(u.valToPos(boundary, "x") - event.offsetX) < 8) {
      ep.dragBoundary = boundary;  // drag the boundary; saved on release
      const move = (e) => { ep.dragBoundary = Math.min(Math.max(stepAt(e), 0), steps() - 1); u.redraw(false, false); };
      const up = () => {
        u.over.removeEventListener("mousemove", move);
        window.removeEventListener("mouseup", up);
        const chosen = ep.dragBoundary;
        ep.dragBoundary = null;
        saveLabels({ phase_boundary_step: chosen }).catch(() => {});
      };
      u.over.addEventListener("mousemove", move);
      window.addEventListener("mouseup", up);
      return;
    }
    pause();
    setStep(stepAt(event));
  });
}

function plotWidth() { return Math.max(300, $("review-card").clientWidth - 24); }

function buildPlots() {
  for (const plot of ep.plots) plot.destroy();
  ep.plots = [];
  const s = ep.series;
  const x = s.row;
  const names = s.joint_names;
  const common = (title, height) => ({
    title, width: plotWidth(), height, legend: { show: true, live: false },
    cursor: { drag: { x: false, y: false } }, scales: { x: { time: false } },
  });

  const angleSeries = [{ label: "step" }];
  const angleData = [x];
  names.forEach((name, j) => {
    angleSeries.push({ label: `${name}`, stroke: COLORS[j % 14], width: 1 });
    angleData.push(s.joint_angles_rad[j]);
  });
  names.forEach((name, j) => {
    angleSeries.push({ label: `${name} cmd`, stroke: COLORS[j % 14], width: 1, dash: [4, 3] });
    angleData.push(s.commanded_angles_rad[j]);
  });
  const angles = new uPlot({ ...common("joint angles, rad (solid measured, dashed commanded)", 170),
    series: angleSeries, plugins: [markersPlugin(false)] }, angleData, $("plot-angles"));

  const torqueSeries = [{ label: "step" }];
  const torqueData = [x];
  names.forEach((name, j) => {
    torqueSeries.push({ label: name, stroke: COLORS[j % 14], width: 1 });
    torqueData.push(s.joint_torques_nm[j]);
  });
  const torques = new uPlot({ ...common("joint torques, N·m", 150), series: torqueSeries,
    plugins: [markersPlugin(false)] }, torqueData, $("plot-torques"));

  const threshold = s.wrist_torque_threshold_nm;
  const lift = x.map((r) => { const b = boundaryStep(); return b !== null && r >= b ? 1 : 0; });
  const wrist = new uPlot({
    ...common("left wrist (j6) torque, N·m · hard mode and lift phase as bands", 170),
    scales: { x: { time: false }, band: { range: [0, 1] } },
    axes: [{}, {}, { scale: "band", show: false }],
    series: [
      { label: "step" },
      { label: "left j6 torque", stroke: "#ffd166", width: 2 },
      { label: `+${threshold} N·m`, stroke: "#e23c3c", width: 1, dash: [5, 4] },
      { label: `−${threshold} N·m`, stroke: "#e23c3c", width: 1, dash: [5, 4] },
      { label: "hard mode", scale: "band", stroke: "rgba(224,116,43,0.6)", fill: "rgba(224,116,43,0.15)",
        paths: uPlot.paths.stepped({ align: 1 }), width: 0 },
      { label: "lift phase", scale: "band", stroke: "rgba(60,179,113,0.6)", fill: "rgba(60,179,113,0.12)",
        paths: uPlot.paths.stepped({ align: 1 }), width: 0 },
    ],
    plugins: [markersPlugin(true)],
  }, [x, s.left_wrist_torque_nm, x.map(() => threshold), x.map(() => -threshold),
    s.impedance_hard.map((v) => v * 0.5), lift], $("plot-wrist"));
  ep.plots = [angles, torques, wrist];
  plotClicks(angles, false);
  plotClicks(torques, false);
  plotClicks(wrist, true);
  $("plot-policy").hidden = !s.policy;
  if (s.policy) {  // a policy run: SKNet a per modality, and where the operator drove
    const policy = new uPlot({ ...common("SKNet a per modality (b = 1 − a) · operator-driven steps as a band", 140),
      scales: { x: { time: false }, y: { range: [0, 1] } },
      series: [{ label: "step" }, { label: "angle a", stroke: "#4e79a7" }, { label: "torque a", stroke: "#e15759" },
        { label: "operator", stroke: "rgba(224,116,43,0.6)", fill: "rgba(224,116,43,0.15)",
          paths: uPlot.paths.stepped({ align: 1 }), width: 0 }],
      plugins: [markersPlugin(false)] }, [x, s.policy.sk_a_angle, s.policy.sk_a_torque, s.policy.operator], $("plot-policy"));
    ep.plots.push(policy);
    plotClicks(policy, false);
  }
}

function refreshLiftBand() {
  const wrist = ep.plots[2];
  if (!wrist || !ep.series) return;
  const b = boundaryStep();
  const data = wrist.data.slice();
  data[5] = ep.series.row.map((r) => (b !== null && r >= b ? 1 : 0));
  wrist.setData(data, false);
  wrist.redraw(false, false);
}

window.addEventListener("resize", () => { for (const plot of ep.plots) plot.setSize({ width: plotWidth(), height: plot.height }); });

// ------------------------------------------------------------------ labels
function renderLabels() {
  const d = ep.detail;
  const labels = d.summary.labels;
  const success = labels.success === true ? "yes" : labels.success === false ? "no" : "unknown";
  for (const radio of document.querySelectorAll("input[name=success]")) radio.checked = radio.value === success;
  $("labels").dataset.success = success;
  $("labels").dataset.split = labels.split || "";
  $("labels").dataset.revision = String(d.summary.labels_revision);
  $("labels").dataset.deleted = String(d.summary.deleted);
  $("label-split").value = labels.split || "";
  // a field being typed in, or holding a refused edit, keeps its text
  for (const [id, saved] of [["label-tags", (labels.tags || []).join(", ")], ["label-notes", labels.notes]]) {
    if (document.activeElement !== $(id) && !$(id).classList.contains("invalid")) $(id).value = saved;
  }
  const boundary = labels.phase_boundary_step;
  $("label-boundary").textContent = boundary !== null && boundary !== undefined ? `step ${boundary}` : "not marked";
  $("label-trash").textContent = d.summary.deleted ? "Restore" : "Trash";
  $("label-revision").textContent = `labels revision ${d.summary.labels_revision}`;
  const p = d.proposal;
  const box = $("proposal");
  box.textContent = "";
  if (p.basis === "unavailable") {
    box.textContent = `checker: ${p.reasons.join("; ")}`;
  } else {
    const verdict = p.success ? "success" : "failure";
    const text = document.createElement("span");
    text.textContent = `checker proposes ${verdict} (reaching ${p.reaching_success ? "✓" : "✗"}, lifting ` +
      `${p.lifting_success ? "✓" : "✗"})` + (p.boundary_step !== null ? `, lift from step ${p.boundary_step}` : "") +
      (p.reasons.length ? ` — ${p.reasons.join("; ")}` : "");
    box.appendChild(text);
    const agrees = labels.success === p.success && (p.boundary_step === null || boundary === p.boundary_step);
    if (!agrees) {
      const accept = document.createElement("button");
      accept.id = "proposal-accept";
      accept.textContent = "Accept";
      accept.onclick = () => {
        const changes = { success: p.success };
        if (p.boundary_step !== null) changes.phase_boundary_step = p.boundary_step;
        saveLabels(changes).catch(() => {});
      };
      box.appendChild(accept);
    }
  }
  refreshLiftBand();
}

function labelsSnapshot(labels, keys) {
  const out = {};
  for (const k of keys) out[k] = labels[k] === undefined ? null : labels[k];
  return out;
}

async function saveLabels(changes, { undoable = true } = {}) {
  const d = ep.detail;
  if (!d) return;
  const previous = labelsSnapshot(d.summary.labels, Object.keys(changes));
  try {
    ep.detail = await api(`/api/episodes/${encodeURIComponent(d.summary.id)}/labels`,
      { revision: d.summary.labels_revision, ...changes });
  } catch (err) {
    if (err.status === 409) {  // someone else changed them: show theirs
      ep.detail = await api(`/api/episodes/${encodeURIComponent(d.summary.id)}`);
      renderLabels();
    }
    throw err;
  }
  if (undoable) {
    ep.undo = { kind: "labels", id: d.summary.id, changes: previous };
    $("label-undo").disabled = false;
  }
  renderLabels();
  loadPage().catch(() => {});
}

async function trashOrRestore({ undoable = true } = {}) {
  const d = ep.detail;
  if (!d) return;
  const verb = d.summary.deleted ? "restore" : "trash";
  pause();
  if (verb === "trash") {
    endReplay();
    $("replay-note").textContent = "trashed: the 3D view is live again (Restore or Undo brings the episode back)";
  }
  ep.detail = await api(`/api/episodes/${encodeURIComponent(d.summary.id)}/${verb}`, {});
  if (verb === "restore") await startReplay(d.summary.id, ep.step);  // back in the 3D view where it was
  if (undoable) {
    ep.undo = { kind: "trash", id: d.summary.id };
    $("label-undo").disabled = false;
  }
  renderLabels();
  toast(`${verb === "trash" ? "trashed" : "restored"} ${d.summary.id}`, "info");
  await loadPage();
}

async function undo() {
  const last = ep.undo;
  if (!last || !ep.detail || ep.detail.summary.id !== last.id) return;
  ep.undo = null;
  $("label-undo").disabled = true;
  if (last.kind === "labels") await saveLabels(last.changes, { undoable: false });
  else await trashOrRestore({ undoable: false });
}

for (const radio of document.querySelectorAll("input[name=success]")) {
  radio.onchange = () => {
    if (!radio.checked) return;
    const value = radio.value === "yes" ? true : radio.value === "no" ? false : null;
    saveLabels({ success: value }).catch(() => renderLabels());
  };
}
$("label-split").onchange = () => saveLabels({ split: $("label-split").value || null }).catch(() => renderLabels());
// a refused edit (422) stays in its field, marked, for the user to correct; a conflict shows theirs
function savedOrKept(id, changes) {
  $(id).classList.remove("invalid");
  saveLabels(changes).catch((err) => {
    if (err.status === 422) $(id).classList.add("invalid");
    else renderLabels();
  });
}
$("label-tags").onchange = () => {
  const tags = $("label-tags").value.split(",").map((t) => t.trim()).filter((t) => t);
  savedOrKept("label-tags", { tags });
};
$("label-notes").onchange = () => savedOrKept("label-notes", { notes: $("label-notes").value });
$("boundary-here").onclick = () => saveLabels({ phase_boundary_step: ep.step }).catch(() => {});
$("label-trash").onclick = () => trashOrRestore().catch(() => {});
$("label-undo").onclick = () => undo().catch(() => {});

$("export-npz").onclick = async () => {
  const query = { ...ep.query };
  for (const k of Object.keys(query)) if (query[k] === "") delete query[k];
  for (const k of ["bed_height_min_cm", "bed_height_max_cm"]) if (k in query) query[k] = parseFloat(query[k]);
  const result = await api("/api/episodes/export", { query, name: `export-${Date.now()}` }).catch(() => null);
  if (!result) return;
  const link = $("export-link");
  const url = new URL(result.download_url, location.href);
  if (token) url.searchParams.set("token", token);
  link.href = url.toString();
  link.textContent = `${result.file} (${result.episodes} episodes × ${result.steps} steps)`;
  link.hidden = false;
  toast(`exported ${result.episodes} episode${result.episodes === 1 ? "" : "s"} to ${result.file}` +
    (result.longest_steps > result.steps ? ` — every episode cut to ${result.steps} steps (the shortest; the longest ` +
      `had ${result.longest_steps}): filter to one length to keep them whole` : ""), "info");
};

// ------------------------------------------------------------------ triage keys
async function neighbour(delta) {
  if (!ep.page || !ep.page.episodes.length) return;
  const ids = ep.page.episodes.map((s) => s.id);
  const at = ep.detail ? ids.indexOf(ep.detail.summary.id) : -1;
  let next = at < 0 ? (delta > 0 ? 0 : ids.length - 1) : at + delta;
  if (next >= ids.length && ep.query.offset + ep.query.limit < ep.page.total) {
    ep.query.offset += ep.query.limit;
    await loadPage();
    next = 0;
  } else if (next < 0 && ep.query.offset > 0) {
    ep.query.offset = Math.max(0, ep.query.offset - ep.query.limit);
    await loadPage();
    next = ep.page.episodes.length - 1;
  }
  if (next >= 0 && next < ep.page.episodes.length) await selectEpisode(ep.page.episodes[next].id);
}

Object.assign(actions, {
  review_previous: () => neighbour(-1),
  review_next: () => neighbour(1),
  review_play: () => (ep.playing ? pause() : play()),
  review_step_back: (event) => { pause(); setStep(ep.step - (event && event.shiftKey ? 10 : 1)); },
  review_step_forward: (event) => { pause(); setStep(ep.step + (event && event.shiftKey ? 10 : 1)); },
  review_success: () => saveLabels({ success: true }),
  review_failure: () => saveLabels({ success: false }),
  review_validation: () => saveLabels({ split: "validation" }),
  review_trash: () => trashOrRestore(),
  review_undo: () => undo(),
});
