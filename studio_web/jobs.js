// Train & evaluate: the train form (its plan: episodes, validation, epochs, an estimate, or why it
// cannot run), the jobs with live progress and loss curves (/ws/jobs events), the policies list and
// an evaluation's table. Uses app.js's and episodes.js's globals: $, api, toast, wsUrl, ep, viewShown.
"use strict";

const jobs = { list: new Map(), selected: null, rows: [], lossPlot: null, evalPlot: null, policies: [],
  planTimer: null, planSerial: 0, socket: null, backoffMs: 500 };
const LOSS_SERIES = [
  ["train_loss", "train", "#4e79a7"], ["validation_loss", "validation", "#f28e2b"],
  ["train_image_loss", "image", "#59a14f"], ["train_angle_loss", "angle", "#e15759"],
  ["train_torque_loss", "torque", "#76b7b2"], ["train_attention_loss", "attention", "#b07aa1"],
];

function fmtSeconds(s) {
  if (s === null || s === undefined) return "–";
  s = Math.round(s);
  return s >= 3600 ? `${Math.floor(s / 3600)} h ${Math.round((s % 3600) / 60)} min`
    : s >= 60 ? `${Math.floor(s / 60)} min ${s % 60} s` : `${s} s`;
}

// ------------------------------------------------------------------ the train form
function trainForm() {
  const recipe = document.querySelector("input[name=recipe]:checked").value;
  const query = {};
  for (const [k, v] of Object.entries(ep.query)) {
    if (v === "" || v === null || v === undefined || ["offset", "limit", "sort", "order"].includes(k)) continue;
    query[k] = k.startsWith("bed_height") ? parseFloat(v) : v;
  }
  const form = { query, recipe };
  const number = (id, parse = parseInt) => { const v = parse($(id).value, 10); return Number.isFinite(v) ? v : null; };
  if (recipe === "scratch") form.model = $("train-model").value;
  else if ($("train-start").value) form.start_policy = $("train-start").value;
  const epochs = number("train-epochs"), seed = number("train-seed"), lr = number("train-lr", parseFloat);
  if (epochs !== null) form.epochs = epochs;
  if (seed !== null) form.seed = seed;
  if (lr !== null) form.learning_rate = lr;
  if (recipe === "improve") form.rounds = number("train-rounds") || 1;
  return form;
}

function describeFilter() {
  const parts = Object.entries(trainForm().query).map(([k, v]) => `${k}=${v}`);
  $("train-filter").textContent = parts.length ? parts.join(", ") : "every live episode";
}

function renderPlan(plan) {
  const box = $("train-plan");
  box.dataset.episodes = String(plan.episodes);
  box.dataset.epochs = String(plan.epochs);
  box.dataset.refused = plan.refusal ? "true" : "false";
  box.classList.toggle("refused", !!plan.refusal);
  const validation = { labelled: "labelled validation", held_out: "held out", none: "no validation" }[plan.validation];
  box.textContent = plan.refusal ? `cannot start: ${plan.refusal}` :
    `${plan.episodes} episode${plan.episodes === 1 ? "" : "s"} (train ${plan.train_episodes}, validation ${plan.validation_episodes}: ${validation}) · ` +
    `${plan.epochs} epochs · about ${fmtSeconds(plan.estimate_s)} here (${plan.estimate_basis})` +
    (plan.notes.length ? ` · ${plan.notes.join(" · ")}` : "");
  $("train-start-button").disabled = !!plan.refusal;
}

function renderPlanError(message) {  // the form itself was refused (422): no plan to show, nothing to start
  const box = $("train-plan");
  box.dataset.refused = "true";
  box.classList.add("refused");
  box.textContent = `cannot start: ${message}`;
  $("train-start-button").disabled = true;
}

function refreshPlan() {
  clearTimeout(jobs.planTimer);
  jobs.planTimer = setTimeout(() => {
    describeFilter();
    const serial = ++jobs.planSerial;
    api("/api/jobs/train/plan", trainForm()).then((plan) => { if (serial === jobs.planSerial) renderPlan(plan); })
      .catch((error) => { if (serial === jobs.planSerial) renderPlanError(error.message); });
  }, 200);
}

for (const el of document.querySelectorAll("#train-card input, #train-card select")) el.addEventListener("change", () => {
  const recipe = document.querySelector("input[name=recipe]:checked").value;
  $("model-box").hidden = recipe !== "scratch";
  $("start-box").hidden = recipe === "scratch";
  refreshPlan();
});

$("train-start-button").onclick = async () => {
  const started = await api("/api/jobs/train", trainForm()).catch(() => null);
  if (!started) return;
  toast(`training ${started.job.id} queued`, "info");
  upsertJob(started.job);
  selectJob(started.job.id);
};

// ------------------------------------------------------------------ jobs
function actionButton(cell, label, fn) {  // a row's button: its own click, not the row's
  const b = document.createElement("button");
  b.textContent = label;
  b.dataset.action = label.toLowerCase();
  b.onclick = (e) => { e.stopPropagation(); fn(); };
  cell.appendChild(b);
}

function progressOf(job) {
  const p = job.progress || {};
  if (job.kind === "train" && p.epochs) {
    const frac = ((p.epoch || 0) + (p.steps ? (p.step || 0) / p.steps : 0)) / p.epochs;
    return { frac: Math.min(1, frac), text: `epoch ${p.epoch || 0}/${p.epochs}` + (p.steps ? ` · step ${p.step}/${p.steps}` : "") };
  }
  if (p.steps) {
    const unit = job.kind === "eval" ? "trial" : job.kind === "dagger" ? "scene" : "step";
    return { frac: (p.step || 0) / p.steps, text: `${unit} ${p.step || 0}/${p.steps}` };
  }
  return { frac: job.state === "done" ? 1 : 0, text: "" };
}

const STATE_RANK = { queued: 0, running: 1, done: 2, failed: 2, cancelled: 2, interrupted: 2 };

function upsertJob(job) {
  // a request's answer can arrive after the socket's newer event: a job's state only moves forward
  const known = jobs.list.get(job.id);
  if (known && STATE_RANK[job.state] < STATE_RANK[known.state]) job = { ...job, state: known.state };
  jobs.list.set(job.id, { ...(known || {}), ...job });
  renderJobs();
}

function renderJobs() {
  const body = $("jobs-table").tBodies[0];
  body.textContent = "";
  const sorted = [...jobs.list.values()].sort((a, b) => (a.created < b.created ? 1 : -1));
  for (const job of sorted) {
    const row = body.insertRow();
    row.dataset.id = job.id;
    row.dataset.state = job.state;
    row.classList.toggle("selected", job.id === jobs.selected);
    row.insertCell().textContent = job.id;
    row.insertCell().textContent = job.kind + (job.params && job.params.recipe ? ` (${job.params.recipe})` : "");
    const state = row.insertCell();
    state.textContent = job.state;
    state.className = `state-${job.state}`;
    const progress = progressOf(job);
    const cell = row.insertCell();
    const bar = document.createElement("progress");
    bar.max = 1;
    bar.value = progress.frac;
    cell.appendChild(bar);
    cell.appendChild(document.createTextNode(` ${progress.text}`));
    const p = job.progress || {};
    row.insertCell().textContent = job.state === "running" ? `${fmtSeconds(p.elapsed_s)} · ETA ${fmtSeconds(p.eta_s)}` :
      job.ended && job.started ? fmtSeconds((new Date(job.ended) - new Date(job.started)) / 1000) : "";
    const actions = row.insertCell();
    const button = (label, fn) => actionButton(actions, label, fn);
    if (job.state === "queued" || job.state === "running") button("Cancel", () => api(`/api/jobs/${job.id}/cancel`, {}).catch(() => {}));
    // a training cancelled while queued never ran: nothing to resume from
    if (job.kind === "train" && job.started && ["failed", "cancelled", "interrupted"].includes(job.state)) {
      button("Resume", () => api(`/api/jobs/${job.id}/resume`, {}).then((j) => { upsertJob(j); selectJob(j.id); }).catch(() => {}));
    }
    row.onclick = () => selectJob(job.id);
  }
}

async function selectJob(id) {
  jobs.selected = id;
  renderJobs();
  const job = jobs.list.get(id) || await api(`/api/jobs/${id}`);
  $("job-card").hidden = false;
  $("job-card").dataset.job = id;
  $("job-id").textContent = id;
  renderJobDetail(job);
  const curves = await api(`/api/jobs/${id}/curves`).catch(() => ({ rows: [] }));
  if (jobs.selected !== id) return;
  jobs.rows = curves.rows;
  drawLoss();
  loadLog(id);
}

function renderJobDetail(job) {
  $("job-state").textContent = job.state;
  $("job-card").dataset.state = job.state;
  $("job-error").textContent = job.last_error_line && job.state !== "done" ? `last error: ${job.last_error_line}` : "";
  $("plot-loss").hidden = job.kind === "eval";
  $("eval-box").hidden = job.kind !== "eval";
  if (job.kind === "eval") renderEvaluation(job);
}

function loadLog(id) {
  api(`/api/jobs/${id}/log?lines=200`).then((log) => { if (jobs.selected === id) $("job-log").textContent = log.lines.join("\n"); })
    .catch(() => {});
}

function drawLoss() {
  const rows = jobs.rows;
  const box = $("plot-loss");
  box.dataset.points = String(rows.length);
  if (jobs.lossPlot) { jobs.lossPlot.destroy(); jobs.lossPlot = null; }
  if (!rows.length) { box.textContent = "no epoch has finished yet"; return; }
  box.textContent = "";
  const x = rows.map((r) => r.epoch);
  const series = [{ label: "epoch" }];
  const data = [x];
  // without validation episodes the run measures its clean training sequences instead: named so
  const onTrain = rows.some((r) => r.validation_source === "train");
  for (const [key, name, color] of LOSS_SERIES) {
    if (!rows.some((r) => r[key] !== null && r[key] !== undefined)) continue;
    const label = key === "validation_loss" && onTrain ? "train, un-augmented (no validation)" : name;
    series.push({ label, stroke: color, width: key === "train_loss" || key === "validation_loss" ? 2 : 1,
      points: { show: rows.length < 40 } });
    data.push(rows.map((r) => (r[key] === undefined ? null : r[key])));
  }
  jobs.lossPlot = new uPlot({ title: "loss per epoch (train terms and validation)", width: Math.max(300, $("job-card").clientWidth - 24),
    height: 200, series, scales: { x: { time: false }, y: { distr: 3 } }, legend: { live: false } }, data, box);
}

function onJobEvent(event) {
  const job = jobs.list.get(event.job_id);
  if (event.type === "state") upsertJob(event.payload);
  else if (event.type === "progress" && job) upsertJob({ ...job, progress: event.payload });
  else if (event.type === "epoch" && event.job_id === jobs.selected) { jobs.rows.push(event.payload); drawLoss(); }
  if (event.job_id === jobs.selected) {
    const current = jobs.list.get(event.job_id);
    if (current && event.type === "state") { renderJobDetail(current); loadLog(event.job_id); }
  }
  if (event.type === "state" && ["done", "failed", "cancelled", "interrupted"].includes(event.payload.state)) {
    loadPolicies().catch(() => {});
  }
}

function connectJobs() {
  const ws = new WebSocket(wsUrl("/ws/jobs"));
  jobs.socket = ws;
  ws.onopen = () => { jobs.backoffMs = 500; $("jobs-table").dataset.live = "true"; };
  ws.onmessage = (message) => {
    const data = JSON.parse(message.data);
    if (data.type === "jobs") { for (const job of data.jobs) upsertJob(job); }
    else if (data.type === "job_event") onJobEvent(data.event);
  };
  ws.onclose = () => {
    $("jobs-table").dataset.live = "false";
    setTimeout(connectJobs, jobs.backoffMs);
    jobs.backoffMs = Math.min(jobs.backoffMs * 2, 5000);
  };
}

// ------------------------------------------------------------------ evaluation
function renderEvaluation(job) {
  const body = $("eval-table").tBodies[0];
  body.textContent = "";
  const rows = (job.result && job.result.results) || [];
  $("eval-table").dataset.rows = String(rows.length);
  const sums = { true: [0, 0, 0], false: [0, 0, 0] };
  for (const r of rows) {
    const row = body.insertRow();
    for (const text of [r.bed_height_cm.toFixed(1), r.known ? "known" : "unknown", `${r.reaching_success}/${r.trials}`,
      `${r.lifting_success}/${r.trials}`]) row.insertCell().textContent = text;
    const s = sums[r.known];
    s[0] += r.reaching_success; s[1] += r.lifting_success; s[2] += r.trials;
  }
  $("eval-summary").textContent = rows.length ? ["true", "false"].filter((k) => sums[k][2])
    .map((k) => `${k === "true" ? "known" : "unknown"}: reaching ${sums[k][0]}/${sums[k][2]}, lifting ${sums[k][1]}/${sums[k][2]}`)
    .join(" · ") : (job.state === "done" ? "no table in the result" : "the table appears when the evaluation ends");
  if (jobs.evalPlot) { jobs.evalPlot.destroy(); jobs.evalPlot = null; }
  if (rows.length) {
    const bars = uPlot.paths.bars({ size: [0.35, 40] });
    jobs.evalPlot = new uPlot({
      title: "success rate per bed height", width: Math.max(300, $("job-card").clientWidth - 24), height: 160,
      scales: { x: { time: false }, y: { range: [0, 1] } },
      series: [{ label: "bed cm" },
        { label: "reaching", stroke: "#4e79a7", fill: "rgba(78,121,167,0.6)", paths: bars },
        { label: "lifting", stroke: "#59a14f", fill: "rgba(89,161,79,0.6)", paths: bars }],
      legend: { live: false },
    }, [rows.map((r) => r.bed_height_cm), rows.map((r) => r.reaching_success / r.trials),
      rows.map((r) => r.lifting_success / r.trials)], $("plot-eval"));
  }
  const plots = $("eval-plots");
  plots.textContent = "";
  for (const path of (job.result && job.result.plots) || []) {
    const img = document.createElement("img");
    img.src = `/api/jobs/${job.id}/plots/${path.split("/").pop()}`;
    img.alt = path.split("/").pop();
    plots.appendChild(img);
  }
}

// ------------------------------------------------------------------ policies
async function loadPolicies() {
  const list = await api("/api/policies");
  jobs.policies = list.policies;
  const start = $("train-start");
  const chosen = start.value;
  start.textContent = "";
  for (const p of list.policies) {
    if (p.error) continue;
    const option = document.createElement("option");
    option.value = p.path;
    option.textContent = p.name + (p.origin === "shipped" ? " (shipped)" : "");
    start.appendChild(option);
  }
  if (chosen) start.value = chosen;
  else {  // the default start: the shipped sknet_dagger.pt
    const shipped = list.policies.find((p) => p.origin === "shipped" && p.path.endsWith("sknet_dagger.pt"));
    if (shipped) start.value = shipped.path;
  }
  const body = $("policies-table").tBodies[0];
  body.textContent = "";
  for (const p of list.policies) {
    const row = body.insertRow();
    row.dataset.path = p.path;
    const evaluation = p.last_evaluation && p.last_evaluation.results ? p.last_evaluation.results : null;
    const lastEval = evaluation ? ["known", "unknown"].map((k) => {
      const rs = evaluation.filter((r) => r.known === (k === "known"));
      const n = rs.reduce((a, r) => a + r.trials, 0);
      return n ? `${k} ${rs.reduce((a, r) => a + r.lifting_success, 0)}/${n}` : null;
    }).filter((t) => t).join(", ") : "–";
    const loss = p.best_validation_loss === null || p.best_validation_loss === undefined ? "–"
      : `${p.best_validation_loss.toFixed(4)}${p.validation_source === "train" ? " (train)" : ""}`;
    for (const text of [p.name, p.model || "?", p.episodes ?? "–", p.epochs ?? "–", loss, lastEval]) {
      row.insertCell().textContent = String(text);
    }
    if (p.error) row.cells[1].textContent = p.error;
    const actions = row.insertCell();
    const button = (label, fn) => actionButton(actions, label, fn);
    button("Evaluate", () => {
      const trials = wholeNumberField("eval-trials", "trials per height", 1, 1000);
      if (trials === null) return;
      api("/api/jobs/eval", { policy: p.path, trials }).then((job) => { upsertJob(job); selectJob(job.id); }).catch(() => {});
    });
    button("Rename", () => {
      const name = prompt("New name", p.name);
      if (name) api("/api/policies/rename", { path: p.path, name }).then(() => loadPolicies()).catch(() => {});
    });
    if (p.origin !== "shipped") {
      button("Trash", () => api("/api/policies/trash", { path: p.path }).then(() => loadPolicies()).catch(() => {}));
    }
  }
  $("policies-table").dataset.count = String(list.policies.length);
  return list;
}

viewShown.push((view) => {
  if (view !== "jobs") return;
  if (!jobs.socket) connectJobs();
  loadPolicies().then(refreshPlan).catch(() => {});
});
