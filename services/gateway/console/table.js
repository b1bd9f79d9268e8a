// pinnbot console: the table seen from above, drawn from the newest `state` and `scene` events
// (app.view, app.scene; console.js receives them). Loaded before console.js, whose `app` and `$`
// it reads only when it draws.
"use strict";

// One colour per kind of thing on the table: the canvas and the legend read them from here, so
// that they cannot disagree. The obstacles' violet is far from every other colour drawn, which
// lets a test find them by their pixels.
const COLOURS = {
  object: "#f59e0b", reached: "#1f8a4c", target: "#c0392b", obstacle: "#a78bfa",
  obstacleEdge: "#6d28d9", blocked: "#e11d48", path: "#3b82f6", arm: "#1d2430",
};
const LEGEND = [
  ["object", "object"], ["reached", "object reached"], ["target", "the loop's target (+)"],
  ["obstacle", "obstacle, seen from above"], ["blocked", "blocked: every way there collides (×)"],
  ["path", "end effector and its path"], ["arm", "arm"],
];

function extent() {
  const sum = (app.scene.link_lengths || []).reduce((a, b) => a + b, 0);
  return (sum > 0 ? sum : 1.0) * 1.15;
}

// World (x, y) in m ↔ canvas pixels; the base sits at the canvas centre, +y up.
function worldToCanvas(x, y) {
  const c = $("#table"), s = c.width / 2 / extent();
  return [c.width / 2 + x * s, c.height / 2 - y * s];
}
function canvasToWorld(px, py) {
  const c = $("#table"), s = c.width / 2 / extent();
  return [(px - c.width / 2) / s, (c.height / 2 - py) / s];
}

// The footprint comes computed from the gateway (services/gateway/live/topview.py): a circle, or
// the polygon of a box's (or a tilted cylinder's) outline.
function drawObstacle(ctx, footprint, s) {
  ctx.beginPath();
  if (footprint.kind === "circle") {
    const [px, py] = worldToCanvas(footprint.centre[0], footprint.centre[1]);
    ctx.arc(px, py, footprint.radius * s, 0, 2 * Math.PI);
  } else {
    footprint.points.forEach(([x, y], i) => { const [px, py] = worldToCanvas(x, y); i ? ctx.lineTo(px, py) : ctx.moveTo(px, py); });
    ctx.closePath();
  }
  ctx.fillStyle = COLOURS.obstacle; ctx.fill();
  ctx.strokeStyle = COLOURS.obstacleEdge; ctx.lineWidth = 1.5; ctx.stroke();
}

function drawBlocked(ctx, [x, y]) {
  const [px, py] = worldToCanvas(x, y);
  ctx.strokeStyle = COLOURS.blocked; ctx.lineWidth = 3; ctx.lineCap = "round"; ctx.beginPath();
  ctx.moveTo(px - 8, py - 8); ctx.lineTo(px + 8, py + 8); ctx.moveTo(px + 8, py - 8); ctx.lineTo(px - 8, py + 8);
  ctx.stroke();
}

function drawTable() {
  const c = $("#table"), ctx = c.getContext("2d");
  ctx.clearRect(0, 0, c.width, c.height);
  const s = c.width / 2 / extent(), [ox, oy] = worldToCanvas(0, 0);
  ctx.strokeStyle = "#e4e4e4"; ctx.lineWidth = 1;
  for (let g = -Math.floor(extent() * 10); g <= extent() * 10; g++) {  // a 0.1 m grid
    ctx.beginPath(); ctx.moveTo(ox + g * 0.1 * s, 0); ctx.lineTo(ox + g * 0.1 * s, c.height); ctx.stroke();
    ctx.beginPath(); ctx.moveTo(0, oy - g * 0.1 * s); ctx.lineTo(c.width, oy - g * 0.1 * s); ctx.stroke();
  }
  const sum = (app.scene.link_lengths || []).reduce((a, b) => a + b, 0);
  if (sum > 0) { ctx.strokeStyle = "#bbb"; ctx.setLineDash([4, 4]); ctx.beginPath(); ctx.arc(ox, oy, sum * s, 0, 2 * Math.PI); ctx.stroke(); ctx.setLineDash([]); }
  // Under everything else: the arm and the objects stay visible where they pass over an obstacle.
  const obstacles = app.scene.obstacles || [];
  for (const footprint of obstacles) drawObstacle(ctx, footprint, s);
  c.dataset.obstacles = obstacles.map((o) => o.obstacle_id).join(" ");
  const path = app.scene.path || [];
  if (path.length > 1) {
    ctx.strokeStyle = COLOURS.path; ctx.lineWidth = 1.5; ctx.beginPath();
    path.forEach(([x, y], i) => { const [px, py] = worldToCanvas(x, y); i ? ctx.lineTo(px, py) : ctx.moveTo(px, py); });
    ctx.stroke();
  }
  for (const obj of app.scene.objects || []) {
    const [px, py] = worldToCanvas(obj.position[0], obj.position[1]);
    ctx.fillStyle = reached(obj) ? COLOURS.reached : COLOURS.object;
    ctx.beginPath(); ctx.arc(px, py, 7, 0, 2 * Math.PI); ctx.fill();
  }
  if (app.scene.target) {
    const [tx, ty] = worldToCanvas(app.scene.target[0], app.scene.target[1]);
    ctx.strokeStyle = COLOURS.target; ctx.lineWidth = 2; ctx.beginPath();
    ctx.moveTo(tx - 9, ty); ctx.lineTo(tx + 9, ty); ctx.moveTo(tx, ty - 9); ctx.lineTo(tx, ty + 9); ctx.stroke();
  }
  const arm = app.view && app.view.arm;
  if (arm && arm.length > 1) {
    ctx.strokeStyle = COLOURS.arm; ctx.lineWidth = 6; ctx.lineCap = "round"; ctx.beginPath();
    arm.forEach(([x, y], i) => { const [px, py] = worldToCanvas(x, y); i ? ctx.lineTo(px, py) : ctx.moveTo(px, py); });
    ctx.stroke();
    ctx.fillStyle = "#6b7480";
    for (const [x, y] of arm) { const [px, py] = worldToCanvas(x, y); ctx.beginPath(); ctx.arc(px, py, 4, 0, 2 * Math.PI); ctx.fill(); }
  }
  if (app.view && app.view.ee) {
    const [ex, ey] = worldToCanvas(app.view.ee[0], app.view.ee[1]);
    ctx.strokeStyle = COLOURS.path; ctx.lineWidth = 2; ctx.beginPath(); ctx.arc(ex, ey, 5, 0, 2 * Math.PI); ctx.stroke();
  }
  // Last: a blocked object is what a person must act on (move it, or the obstacle), so nothing
  // may hide its mark.
  const blocked = app.scene.blocked || [];
  for (const point of blocked) drawBlocked(ctx, point);
  c.dataset.blocked = String(blocked.length);
}

function renderLegend() {
  $("#legend").replaceChildren(...LEGEND.map(([key, text]) => {
    const item = document.createElement("li"), swatch = document.createElement("span");
    item.dataset.legend = key;
    swatch.className = "swatch"; swatch.style.background = COLOURS[key];
    item.append(swatch, text);
    return item;
  }));
}
