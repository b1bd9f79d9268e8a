// pinnbot console: plain JS, no build step, no network beyond the gateway that served it.
// Streams: the camera (MJPEG read with fetch, so that frames can be counted), the top view (SSE),
// a training job's progress (SSE); the rest is polled (latency, readiness, models).
"use strict";

const REACHED_M = 0.002;          // an object counts as reached with the end effector this close
const TOKEN_KEY = "pinnbot.token"; // the token lives in this tab's sessionStorage, never in a URL
const $ = (sel) => document.querySelector(sel);
const BLOCKED_M = 0.02;           // the loop marks where its camera saw the object, mm from it; 2 cm keeps neighbours apart
const emptyScene = () => ({ objects: [], link_lengths: [], obstacles: [], target: null, blocked: [], path: [] });

const app = {
  robot: "arm0", tokenRequired: false, view: null,
  scene: emptyScene(),
  frames: 0, updates: 0, camera: null, events: null, job: null, loss: [], jobEvents: null,
};
window.pinnbot = app;  // for the RPA task and for a curious person at the browser's console

// ---------------------------------------------------------------- HTTP

function token() { return sessionStorage.getItem(TOKEN_KEY) || ""; }

function askToken() {
  const dialog = $("#token-dialog");
  return new Promise((resolve) => {
    $("#token-input").value = "";
    dialog.onclose = () => {
      const value = $("#token-input").value.trim();
      if (value) sessionStorage.setItem(TOKEN_KEY, value);
      resolve(value);
    };
    if (!dialog.open) dialog.showModal();
  });
}

// A mutating request carries the bearer token; a 401 asks for it (again) and retries once.
async function api(method, path, body, retried = false) {
  const headers = { Accept: "application/json" };
  if (body !== undefined) headers["Content-Type"] = "application/json";
  if (method !== "GET" && token()) headers.Authorization = `Bearer ${token()}`;
  const response = await fetch(path, { method, headers, body: body === undefined ? undefined : JSON.stringify(body) });
  let data = null;
  try { data = await response.json(); } catch (_) { data = null; }
  if (response.status === 401 && method !== "GET" && !retried) {
    await askToken();
    return api(method, path, body, true);
  }
  return { status: response.status, ok: response.ok, data };
}

// The API's 4xx body: {"detail": str | [pydantic errors], "field", "message"?}.
function errorText(data) {
  if (!data) return "no answer";
  if (data.message) return data.message;
  if (typeof data.detail === "string") return data.detail;
  if (Array.isArray(data.detail) && data.detail.length) return data.detail[0].msg;
  return JSON.stringify(data).slice(0, 200);
}

const robotPath = (rest) => `/robots/${encodeURIComponent(app.robot)}${rest}`;

// ---------------------------------------------------------------- camera (MJPEG via fetch)

function indexOf(buf, pattern, from) {
  outer: for (let i = from; i <= buf.length - pattern.length; i++) {
    for (let j = 0; j < pattern.length; j++) if (buf[i + j] !== pattern[j]) continue outer;
    return i;
  }
  return -1;
}

async function runCamera(robot) {
  const canvas = $("#camera"), ctx = canvas.getContext("2d");
  const headerEnd = new TextEncoder().encode("\r\n\r\n"), decoder = new TextDecoder();
  const controller = new AbortController();
  app.camera = controller;
  try {
    const response = await fetch(robotPath("/camera.mjpeg"), { signal: controller.signal });
    const reader = response.body.getReader();
    let buf = new Uint8Array(0);
    for (;;) {
      const { value, done } = await reader.read();
      if (done) break;
      const joined = new Uint8Array(buf.length + value.length);
      joined.set(buf); joined.set(value, buf.length); buf = joined;
      for (;;) {  // every complete part in the buffer
        const end = indexOf(buf, headerEnd, 0);
        if (end < 0) break;
        const match = /Content-Length:\s*(\d+)/i.exec(decoder.decode(buf.subarray(0, end)));
        const length = match ? Number(match[1]) : -1;
        if (length < 0 || buf.length < end + 4 + length) break;
        const jpeg = buf.slice(end + 4, end + 4 + length);
        buf = buf.slice(end + 4 + length);
        const bitmap = await createImageBitmap(new Blob([jpeg], { type: "image/jpeg" }));
        ctx.drawImage(bitmap, 0, 0, canvas.width, canvas.height);
        bitmap.close();
        app.frames += 1;
        canvas.dataset.frames = String(app.frames);
      }
    }
  } catch (err) {
    if (controller.signal.aborted) return;
  }
  if (app.robot === robot && app.camera === controller) setTimeout(() => runCamera(robot), 1000);
}

// ---------------------------------------------------------------- top view (SSE)

function startEvents() {
  if (app.events) app.events.close();
  const source = new EventSource(robotPath("/events"));
  source.addEventListener("state", (e) => {
    app.view = JSON.parse(e.data);
    app.updates += 1;
    $("#table").dataset.updates = String(app.updates);
    requestAnimationFrame(drawTable);
  });
  source.addEventListener("scene", (e) => { app.scene = JSON.parse(e.data); renderScene(); });
  app.events = source;
}

// table.js draws the table; these are for the RPA task and for a curious person at the console.
app.worldToCanvas = worldToCanvas;
app.canvasToWorld = canvasToWorld;
app.colours = COLOURS;

function distanceTo(obj) {
  const ee = app.view && app.view.ee;
  return ee ? Math.hypot(ee[0] - obj.position[0], ee[1] - obj.position[1]) : Infinity;
}
const reached = (obj) => distanceTo(obj) <= REACHED_M;
const blocked = (obj) => (app.scene.blocked || []).some(([x, y]) => Math.hypot(x - obj.position[0], y - obj.position[1]) <= BLOCKED_M);

function renderObjects() {
  const body = $("#objects tbody");
  body.replaceChildren(...(app.scene.objects || []).map((obj) => {
    const row = document.createElement("tr"), d = distanceTo(obj);
    row.dataset.objectId = obj.object_id;
    row.dataset.reached = String(reached(obj));
    row.dataset.blocked = String(blocked(obj));
    row.className = reached(obj) ? "reached" : blocked(obj) ? "blocked" : "";
    row.innerHTML = `<td>${obj.object_id}</td><td>${obj.position[0].toFixed(3)}, ${obj.position[1].toFixed(3)}</td>` +
      `<td>${Number.isFinite(d) ? (d * 1000).toFixed(1) + " mm" : "–"}${reached(obj) ? " reached" : blocked(obj) ? " blocked" : ""}</td>` +
      `<td><button class="remove">remove</button></td>`;
    row.querySelector("button").onclick = () => removeObject(obj.object_id);
    return row;
  }));
  drawTable();
}

const metres = (v) => `${(v * 1000).toFixed(0)} mm`;
function dimensions(o) {
  if (o.shape === "box") return o.size.map(metres).join(" × ");
  return o.shape === "sphere" ? `r ${metres(o.radius)}` : `r ${metres(o.radius)}, h ${metres(o.height)}`;
}

function renderObstacles() {
  const obstacles = app.scene.obstacles || [];
  $("#obstacles").hidden = obstacles.length === 0;
  $("#obstacles tbody").replaceChildren(...obstacles.map((o) => {
    const row = document.createElement("tr"), [x, y] = o.position;
    row.dataset.obstacleId = o.obstacle_id;
    row.innerHTML = `<td>${o.obstacle_id}</td><td>${o.shape} ${dimensions(o)}</td>` +
      `<td>${x.toFixed(3)}, ${y.toFixed(3)}</td><td>${o.z[0].toFixed(3)} – ${o.z[1].toFixed(3)}</td>` +
      `<td><button class="remove">remove</button></td>`;
    row.querySelector("button").onclick = () => removeObstacle(o.obstacle_id);
    return row;
  }));
}

// Counts, not lists: the table already shows where each of them is.
function renderLoopState() {
  const sc = app.scene, panel = $("#robot-state");
  const counts = { done: (sc.done || []).length, unreachable: (sc.unreachable || []).length,
    blocked: (sc.blocked || []).length, obstacles: (sc.obstacles || []).length, contacts: sc.arm_contacts || 0 };
  for (const [key, n] of Object.entries(counts)) panel.dataset[key] = String(n);
  panel.dataset.loop = String(Boolean(sc.loop_available));
  panel.textContent = (sc.loop_available ? `loop: ${counts.done} reached, ${counts.unreachable} unreachable, ` +
    `${counts.blocked} blocked` : "loop: not answering") + ` · ${counts.obstacles} obstacles, ${counts.contacts} arm contacts`;
}

function renderScene() { renderObstacles(); renderLoopState(); renderObjects(); }

async function removeObstacle(obstacleId) {
  const answer = await api("DELETE", robotPath(`/obstacles/${encodeURIComponent(obstacleId)}`));
  $("#place-error").textContent = answer.ok ? "" : errorText(answer.data);
  if (answer.ok) { app.scene.obstacles = app.scene.obstacles.filter((o) => o.obstacle_id !== obstacleId); renderScene(); }
}

async function placeObject(event) {
  const c = $("#table"), rect = c.getBoundingClientRect();
  const px = (event.clientX - rect.left) * (c.width / rect.width), py = (event.clientY - rect.top) * (c.height / rect.height);
  const [x, y] = canvasToWorld(px, py);
  const answer = await api("POST", robotPath("/objects"), { position: [Number(x.toFixed(4)), Number(y.toFixed(4))] });
  $("#place-error").textContent = answer.ok ? "" : errorText(answer.data);
  if (answer.ok) { app.scene.objects = [...(app.scene.objects || []), answer.data]; renderObjects(); }
}

async function removeObject(objectId) {
  const answer = await api("DELETE", robotPath(`/objects/${encodeURIComponent(objectId)}`));
  $("#place-error").textContent = answer.ok ? "" : errorText(answer.data);
  if (answer.ok) { app.scene.objects = app.scene.objects.filter((o) => o.object_id !== objectId); renderObjects(); }
}

// ---------------------------------------------------------------- latency, readiness, models

const ms = (v) => (typeof v === "number" ? v.toFixed(2) : "–");

async function pollLatency() {
  const answer = await api("GET", robotPath("/latency?window_s=5")).catch(() => null);
  if (!answer || !answer.ok) return;
  $("#latency tbody").replaceChildren(...Object.entries(answer.data.stages || {}).map(([stage, v]) => {
    const row = document.createElement("tr");
    row.dataset.stage = stage;
    row.innerHTML = `<td>${stage}</td><td>${ms(v.p50)}</td><td>${ms(v.p99)}</td><td>${v.count}</td>`;
    return row;
  }));
}

async function pollReady() {
  const answer = await api("GET", "/readyz").catch(() => null);
  const badge = $("#ready");
  if (!answer || !answer.data) { badge.textContent = "gateway unreachable"; badge.className = "badge bad"; return; }
  badge.textContent = answer.data.ready ? "ready" : `not ready: ${(answer.data.missing || []).join("; ")}`;
  badge.className = `badge ${answer.data.ready ? "ok" : "bad"}`;
  $("#services").replaceChildren(...Object.entries(answer.data.services || {}).map(([name, alive]) => {
    const span = document.createElement("span");
    span.className = `badge ${alive ? "ok" : "bad"}`; span.dataset.service = name; span.dataset.alive = String(alive);
    span.textContent = name;
    return span;
  }));
}

async function refreshModels() {
  const answer = await api("GET", "/models").catch(() => null);
  if (!answer || !answer.ok) return;
  const deployed = (answer.data.deployed || {})[app.robot];
  const models = [...answer.data.models].sort((a, b) => b.created - a.created);
  $("#models tbody").replaceChildren(...models.map((m) => {
    const row = document.createElement("tr"), metrics = m.metrics || {};
    row.dataset.modelId = m.model_id;
    row.dataset.deployed = String(m.model_id === deployed);
    if (m.model_id === deployed) row.className = "deployed";
    const acc = metrics.accuracy_pct, rmse = metrics.rmse_deg;
    row.innerHTML = `<td>${m.model_id}</td><td>${typeof acc === "number" ? acc.toFixed(1) + " %" : "–"}</td>` +
      `<td>${typeof rmse === "number" ? rmse.toFixed(3) + "°" : "–"}</td>` +
      `<td>${new Date(m.created * 1000).toLocaleTimeString()}</td>` +
      `<td>${m.model_id === deployed ? "deployed" : '<button class="deploy">deploy</button>'}</td>`;
    const button = row.querySelector("button");
    if (button) button.onclick = () => deployModel(m.model_id);
    return row;
  }));
}

async function deployModel(modelId) {
  const answer = await api("POST", `/models/${encodeURIComponent(modelId)}/deploy?robot_id=${encodeURIComponent(app.robot)}`);
  $("#deploy-error").textContent = answer.ok ? "" : errorText(answer.data);
  await refreshModels();
}

// ---------------------------------------------------------------- training

// A number where the field holds one; the text as typed otherwise, so that the API's 422 says why.
function value(form, name) {
  const raw = form.elements[name].value.trim(), n = Number(raw);
  return raw !== "" && Number.isFinite(n) ? n : raw;
}

function showFieldError(field, message) {
  const spans = [...document.querySelectorAll("#train-form [data-error-for]")];
  const span = spans.find((s) => s.dataset.errorFor === field) ||
    spans.filter((s) => field.startsWith(s.dataset.errorFor + ".") || s.dataset.errorFor.startsWith(field + "."))[0] ||
    spans.find((s) => s.dataset.errorFor === "body");
  span.textContent = message;
  const input = document.querySelector(`#train-form [data-field="${span.dataset.errorFor}"]`);
  if (input) input.classList.add("invalid");
}

async function startTraining(event) {
  event.preventDefault();
  const form = $("#train-form");
  form.querySelectorAll("[data-error-for]").forEach((s) => { s.textContent = ""; });
  form.querySelectorAll(".invalid").forEach((i) => i.classList.remove("invalid"));
  const body = {
    robot_id: app.robot,
    robot: { kind: "planar2r", link_lengths: [value(form, "l1"), value(form, "l2")] },
    dataset: { kind: "line", slope: value(form, "slope"), intercept: value(form, "intercept"),
               x_min: value(form, "x_min"), x_max: value(form, "x_max") },
    epochs: value(form, "epochs"),
    physics_weight: value(form, "physics_weight"),
  };
  const answer = await api("POST", "/train", body);
  if (!answer.ok) { showFieldError((answer.data && answer.data.field) || "body", errorText(answer.data)); return; }
  followJob(answer.data);
}

function followJob(job) {
  if (app.jobEvents) app.jobEvents.close();
  app.job = job; app.loss = [];
  $("#job-id").textContent = job.job_id;
  setJobStatus(job);
  const source = new EventSource(`/train/${encodeURIComponent(job.job_id)}/events`);
  source.addEventListener("progress", (e) => {
    const p = JSON.parse(e.data);
    if (typeof p.loss === "number" && p.loss > 0) app.loss.push([p.epoch, p.loss]);
    setJobStatus(p);
    drawLoss();
  });
  source.addEventListener("end", (e) => { setJobStatus(JSON.parse(e.data)); source.close(); refreshModels(); });
  app.jobEvents = source;
}

function setJobStatus(p) {
  const status = $("#job-status");
  status.textContent = p.status; status.dataset.status = p.status;
  if (typeof p.progress === "number") $("#job-progress").textContent = `${Math.round(p.progress * 100)} %, epoch ${p.epoch}` +
    (typeof p.loss === "number" ? `, loss ${p.loss.toPrecision(3)}` : "");
  if (p.error) $("#job-progress").textContent += ` – ${p.error}`;
}

function drawLoss() {
  const c = $("#loss"), ctx = c.getContext("2d"), pts = app.loss;
  c.dataset.points = String(pts.length);
  ctx.clearRect(0, 0, c.width, c.height);
  if (pts.length < 2) return;
  const pad = 40, logs = pts.map(([, l]) => Math.log10(l));
  const lo = Math.floor(Math.min(...logs)), hi = Math.ceil(Math.max(...logs)) || lo + 1;
  const maxEpoch = Math.max(...pts.map(([e]) => e)) || 1;
  const X = (e) => pad + (e / maxEpoch) * (c.width - pad - 10), Y = (l) => 10 + (hi - l) / Math.max(hi - lo, 1) * (c.height - pad - 10);
  ctx.strokeStyle = "#ccc"; ctx.fillStyle = "#6b7480"; ctx.font = "11px sans-serif";
  for (let d = lo; d <= hi; d++) {
    ctx.beginPath(); ctx.moveTo(pad, Y(d)); ctx.lineTo(c.width - 10, Y(d)); ctx.stroke();
    ctx.fillText(`1e${d}`, 4, Y(d) + 4);
  }
  ctx.fillText(`epoch ${maxEpoch}`, c.width - 80, c.height - 8);
  ctx.strokeStyle = "#c0392b"; ctx.lineWidth = 1.5; ctx.beginPath();
  pts.forEach(([e], i) => { i ? ctx.lineTo(X(e), Y(logs[i])) : ctx.moveTo(X(e), Y(logs[i])); });
  ctx.stroke();
}

// ---------------------------------------------------------------- start

function rates() {
  let frames = app.frames, updates = app.updates;
  setInterval(() => {
    const fps = app.frames - frames, ups = app.updates - updates;
    frames = app.frames; updates = app.updates;
    $("#camera-fps").textContent = `${fps} frames/s`; $("#camera-fps").dataset.fps = String(fps);
    $("#events-rate").textContent = `${ups} updates/s`; $("#events-rate").dataset.rate = String(ups);
    renderObjects();
  }, 1000);
}

function selectRobot(robot) {
  app.robot = robot;
  if (app.camera) app.camera.abort();
  app.view = null; app.scene = emptyScene(); renderScene();
  runCamera(robot);
  startEvents();
  pollLatency(); refreshModels();
}

async function start() {
  const info = (await api("GET", "/console/info")).data || { robots: ["arm0"], token_required: false };
  app.tokenRequired = info.token_required;
  $("#robot").replaceChildren(...info.robots.map((r) => new Option(r, r)));
  $("#robot").onchange = (e) => selectRobot(e.target.value);
  $("#table").addEventListener("click", placeObject);
  $("#train-form").addEventListener("submit", startTraining);
  renderLegend();
  selectRobot(info.robots[0]);
  pollReady(); rates();
  setInterval(pollLatency, 1000); setInterval(pollReady, 2000); setInterval(refreshModels, 5000);
  if (app.tokenRequired && !token()) askToken();
  document.body.dataset.ready = "true";
}

// Leaving the page ends its streams at once: a browser holds at most six connections to one host,
// and a page kept in its back/forward cache would otherwise keep two of them open.
window.addEventListener("pagehide", () => {
  if (app.camera) app.camera.abort();
  for (const source of [app.events, app.jobEvents]) if (source) source.close();
  app.camera = app.events = app.jobEvents = null;
});
window.addEventListener("pageshow", (e) => { if (e.persisted) selectRobot(app.robot); });

start();
