// The policy driving the live robot: pick a checkpoint, Run, watch what it sees and thinks (its
// attention points over the eye images, SKNet's a / b per modality, the checker's live reading),
// take over and hand back (key O). Uses app.js's globals: $, api, toast, state, policyChosen.
"use strict";

const auto = { plot: null, rows: null, ab: null, runKey: null, choicesLoaded: false, jointsPlot: null, joints: null };
const LEFT_COLORS = ["#4e79a7", "#59a14f", "#9c755f", "#f28e2b", "#edc948", "#e15759", "#76b7b2"];
const SVG = "http://www.w3.org/2000/svg";

async function loadPolicyChoices() {
  const list = await api("/api/policies");
  const select = $("policy-choice");
  const chosen = select.value;
  select.textContent = "";
  for (const p of list.policies) {
    if (p.error) continue;
    const option = document.createElement("option");
    option.value = p.path;
    option.textContent = p.name + (p.origin === "shipped" ? " (shipped)" : "");
    if (!chosen && p.name === "sknet_dagger") option.selected = true;
    select.appendChild(option);
  }
  if (chosen) select.value = chosen;
  select.dataset.count = String(select.options.length);
  auto.choicesLoaded = true;
}

$("policy-run").onclick = () => {
  const loop = $("policy-loop").checked;
  const steps = parseInt($("policy-run").dataset.steps || "260", 10);  // a longer run: set data-steps
  const body = { policy: $("policy-choice").value || null, record: $("policy-record").checked, loop, steps,
    bed_height_cm: loop ? null : parseFloat($("bed-height").value) };
  api("/api/autonomy/run", body).then((r) => toast(r.episode_id ? `policy running, recording ${r.episode_id}` : "policy running", "info"))
    .catch(() => {});
};
$("policy-predicted").onchange = () => {
  const show = $("policy-predicted").checked;
  $("predicted-figure").hidden = !show;
  api("/api/autonomy/predicted_image", { show }).catch(() => {});
};
$("policy-improve").onclick = () => {
  api("/api/jobs/train", { recipe: "interventions", start_policy: $("policy-choice").value || null })
    .then((r) => toast(`fine-tuning on your takeovers: job ${r.job.id} (Train & evaluate shows it)`, "info")).catch(() => {});
};
$("policy-stop").onclick = () => api("/api/autonomy/stop", {}).catch(() => {});
$("policy-takeover").onclick = () => actions.takeover().catch(() => {});

function drawPoints(svg, now, next) {
  svg.textContent = "";
  const dot = (p, cls, r) => {
    const c = document.createElementNS(SVG, "circle");
    c.setAttribute("cx", p[0]); c.setAttribute("cy", p[1]); c.setAttribute("r", r); c.setAttribute("class", cls);
    svg.appendChild(c);
  };
  for (const p of next || []) dot(p, "next", 2.2);
  for (const p of now || []) dot(p, "now", 1.3);
  svg.dataset.points = String((now || []).length);
}

// SKNet's a per branch channel (b = 1 - a): what moves, if anything, is a channel, not a modality's mean
const AB_COLOURS = { angle: "#4e79a7", torque: "#e15759" };

function abSeries(run) {
  const channels = run.sk_a_channels;
  if (!channels) {  // a policy that reports only the modality means
    return { title: "SKNet a (3×1) / b (5×1) per modality",
      series: [{ label: "angle a", stroke: AB_COLOURS.angle }, { label: "angle b", stroke: AB_COLOURS.angle, dash: [4, 3] },
        { label: "torque a", stroke: AB_COLOURS.torque }, { label: "torque b", stroke: AB_COLOURS.torque, dash: [4, 3] }],
      values: (r) => [r.sk_a.angle, r.sk_b.angle, r.sk_a.torque, r.sk_b.torque] };
  }
  const series = [];
  for (const modality of ["angle", "torque"]) {
    channels[modality].forEach((_, k) => series.push({ label: `${modality}${k} a`, stroke: AB_COLOURS[modality],
      dash: k % 2 ? [4, 3] : undefined }));
  }
  return { title: "SKNet a (3×1) per channel; b = 1 − a", series,
    values: (r) => [...r.sk_a_channels.angle, ...r.sk_a_channels.torque] };
}

function drawAb(run) {
  const key = `${run.checkpoint}|${run.steps}`;
  if (auto.runKey !== key || (auto.rows && run.step < auto.rows[0].length)) {  // a new run: a new plot
    auto.runKey = key;
    auto.rows = null;
    if (auto.plot) { auto.plot.destroy(); auto.plot = null; }
  }
  if (!run.sk_a) return;
  if (!auto.rows) {
    auto.ab = abSeries(run);
    auto.rows = [[], ...auto.ab.series.map(() => [])];
  }
  if (auto.rows[0][auto.rows[0].length - 1] === run.step) return;
  auto.rows[0].push(run.step);
  auto.ab.values(run).forEach((v, k) => auto.rows[k + 1].push(v));
  $("plot-ab").dataset.points = String(auto.rows[0].length);
  $("plot-ab").dataset.series = String(auto.ab.series.length);
  if (!auto.plot) {
    auto.plot = new uPlot({ title: auto.ab.title, width: 340, height: 150,
      scales: { x: { time: false }, y: { range: [0, 1] } }, legend: { live: false },
      series: [{ label: "step" }, ...auto.ab.series] },
    auto.rows, $("plot-ab"));
  } else if (auto.rows[0].length % 10 === 0) {  // redraw twice a second: a plot per frame starves a slow page
    auto.plot.setData(auto.rows);
  }
}

function drawJoints(run, s) {  // the left arm's commanded (dashed) against measured (solid) angles
  if (!auto.joints || run.step < auto.joints[0].length || auto.jointsKey !== auto.runKey) {
    auto.joints = Array.from({ length: 15 }, () => []);
    auto.jointsKey = auto.runKey;
    if (auto.jointsPlot) { auto.jointsPlot.destroy(); auto.jointsPlot = null; }
  }
  const x = auto.joints[0];
  if (x.length && x[x.length - 1] === run.step) return;
  x.push(run.step);
  for (let j = 0; j < 7; j++) {
    auto.joints[1 + j].push(s.joint_angles_rad[j]);
    auto.joints[8 + j].push(s.joint_targets_rad[j]);
  }
  $("plot-joints-live").dataset.points = String(x.length);
  if (!auto.jointsPlot) {
    const series = [{ label: "step" }];
    for (let j = 0; j < 7; j++) series.push({ label: `L j${j + 1}`, stroke: LEFT_COLORS[j] });
    for (let j = 0; j < 7; j++) series.push({ label: `L j${j + 1} cmd`, stroke: LEFT_COLORS[j], dash: [4, 3] });
    auto.jointsPlot = new uPlot({ title: "left arm: commanded (dashed) vs measured, rad", width: 340, height: 150,
      scales: { x: { time: false } }, legend: { show: false }, series }, auto.joints, $("plot-joints-live"));
  } else if (x.length % 10 === 0) {
    auto.jointsPlot.setData(auto.joints);
  }
}

function onStateForAutonomy(s) {
  const run = s.autonomy;
  const show = policyChosen || s.source === "policy";
  $("policy-card").hidden = !show;
  if (show && !auto.choicesLoaded) loadPolicyChoices().catch(() => {});
  if (!run) {
    $("policy-status").textContent = "pick a policy and press Run: it drives from a reset scene (hard mode, 260 steps)";
    $("policy-status").dataset.driver = "";
    $("policy-verdict").textContent = "";  // the last run's verdict belongs to that run
    $("policy-verdict").dataset.verdict = "";
    return;
  }
  const status = $("policy-status");
  status.dataset.driver = run.driver;
  status.dataset.step = String(run.step);
  status.dataset.ended = s.source_done ? "1" : "";
  const who = s.source_done ? "the run has ended (Run starts another)"
    : run.driver === "policy" ? "the policy drives" : "you drive";
  status.textContent = `step ${Math.min(run.step, run.steps)}/${run.steps} · ${who} · ` +
    `phase ${run.phase} · left wrist ${run.wrist_torque_nm.toFixed(2)} N·m (1 N·m) · torso ${run.torso_pitch_deg.toFixed(1)}° ` +
    `(20°) · infer ${run.infer_ms === null ? "–" : run.infer_ms.toFixed(1)} ms` + (run.engine ? ` (${run.engine})` : "");
  $("policy-takeover").textContent = run.driver === "operator" ? "Hand back (O)" : "Take over (O)";
  $("policy-takeover").disabled = s.source_done;
  if (s.images) {
    if (s.images.left) $("policy-eye-left").src = s.images.left;
    if (s.images.right) $("policy-eye-right").src = s.images.right;
  }
  drawPoints($("points-left"), run.points_current_px, run.points_predicted_px);
  drawPoints($("points-right"), run.points_right_px, null);
  drawAb(run);
  drawJoints(run, s);
  if (run.predicted_image) $("policy-predicted-left").src = run.predicted_image;
  const t = run.loop;
  $("policy-tally").textContent = t ? `loop: ${t.runs} runs · reaching ${t.reaching}/${t.runs} · lifting ${t.lifting}/${t.runs}` : "";
  $("policy-tally").dataset.runs = t ? String(t.runs) : "";
  const v = run.verdict;
  $("policy-verdict").dataset.verdict = v ? (v.lifting_success ? "lifted" : v.reaching_success ? "reached" : "failed") : "";
  $("policy-verdict").textContent = v ? `reaching ${v.reaching_success ? "✓" : "✗"} · lifting ${v.lifting_success ? "✓" : "✗"}` +
    (v.reasons.length ? ` — ${v.reasons.join("; ")}` : "") : "";
}
