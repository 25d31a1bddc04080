// The live map: the floor plan of the chosen map and every session on it,
// live from /api/events (server-sent events, read with fetch so that the
// page's bearer token, from ?token=, goes in a header: every session first,
// then only what changed), and the selected session's particle cloud,
// pushed by its own event stream while it is selected.
"use strict";
const token = new URLSearchParams(location.search).get("token") || "";
const auth = { headers: { Authorization: "Bearer " + token } };
const plan = document.getElementById("plan");
const ctx = plan.getContext("2d");
const mapSelect = document.getElementById("map");
let maps = {}, image = null, sessions = [], selected = null, cloud = [];
const byKey = new Map();  // "user/id" -> session, with its tail of steps
const kTailSteps = 64;
const keyOf = s => JSON.stringify([s.user, s.id]);  // ids may hold "/"
const labelColours = ["#1e5ac8", "#2a9d3c", "#d9822b", "#8e44ad", "#c0392b"];

async function get(path, as) {
  const r = await fetch(path, auth);
  if (!r.ok) throw new Error(path + ": " + r.status);
  return as === "blob" ? r.blob() : r.json();
}

// Map metres -> canvas pixels (the image's lower-left corner is origin_m).
function toCanvas(m, x, y) {
  const s = plan.width / m.width_px;
  return [(x - m.origin_m[0]) / m.resolution_m * s,
          plan.height - (y - m.origin_m[1]) / m.resolution_m * s];
}

async function chooseMap(id) {
  const m = maps[id];
  plan.height = Math.round(plan.width * m.height_px / m.width_px);
  const blob = await get("/api/maps/" + encodeURIComponent(id) + ".png", "blob");
  image = await createImageBitmap(blob);
  draw();
}

function draw() {
  const m = maps[mapSelect.value];
  if (!m) return;
  ctx.clearRect(0, 0, plan.width, plan.height);
  if (image) ctx.drawImage(image, 0, 0, plan.width, plan.height);
  const scale = plan.width / m.width_px / m.resolution_m;  // px per metre
  if (selected && selected.map === mapSelect.value) {
    for (const [x, y, w, label] of cloud) {  // coloured by label, alpha by weight
      const [px, py] = toCanvas(m, x, y);
      ctx.globalAlpha = 0.15 + 0.85 * w;
      ctx.fillStyle = labelColours[label % labelColours.length];
      ctx.fillRect(px - 1, py - 1, 2, 2);
    }
    ctx.globalAlpha = 1;
  }
  const here = sessions.filter(s => s.map === mapSelect.value && s.x_m !== undefined);
  for (const s of here) {
    ctx.strokeStyle = "rgba(30, 90, 200, 0.35)";
    ctx.beginPath();
    s.tail.forEach(([x, y], i) => {
      const [px, py] = toCanvas(m, x, y);
      i ? ctx.lineTo(px, py) : ctx.moveTo(px, py);
    });
    ctx.stroke();
    const [px, py] = toCanvas(m, s.x_m, s.y_m);
    ctx.fillStyle = "rgba(30, 90, 200, 0.15)";
    ctx.beginPath();
    ctx.arc(px, py, Math.max(3, s.radius67_m * scale), 0, 2 * Math.PI);
    ctx.fill();
    ctx.fillStyle = s === selected ? "#d33" : "#1e5ac8";
    ctx.beginPath();
    ctx.arc(px, py, 5, 0, 2 * Math.PI);
    ctx.fill();
    ctx.strokeStyle = ctx.fillStyle;
    ctx.beginPath();
    ctx.moveTo(px, py);
    ctx.lineTo(px + 14 * Math.cos(s.heading_rad), py - 14 * Math.sin(s.heading_rad));
    ctx.stroke();
    ctx.fillText(s.mode, px + 8, py - 8);
  }
  document.getElementById("count").textContent = here.length + " on this map";
}

function showDetails(s) {
  const mag = s.mag.stale ? "stale" : s.mag.trusted ? "trusted" : "learning";
  const fix = s.last_fix ? "at " + s.last_fix.t_s.toFixed(1) + " s, \u00b1" +
                               s.last_fix.accuracy_m + " m" : "none";
  const rows = [["user", s.user], ["session", s.id], ["map", s.map], ["floor", s.floor],
                ["steps", s.steps], ["mode", s.mode], ["67% radius", s.radius67_m + " m"],
                ["recoveries", s.recoveries],
                ["magnetometer", mag + " (" + s.mag.residual_ut + " uT residual, coverage " +
                                 s.mag.coverage + ")"],
                ["fixes", s.fixes], ["last fix", fix], ["streaming", s.streaming]];
  document.getElementById("details").innerHTML = "<dl>" +
      rows.map(([k, v]) => "<dt>" + k + "</dt><dd>" + String(v).replace(/[<&]/g, "") + "</dd>")
          .join("") + "</dl>";
}

plan.addEventListener("click", ev => {
  const m = maps[mapSelect.value];
  let best = null, bestD = 15;
  for (const s of sessions) {
    if (s.map !== mapSelect.value || s.x_m === undefined) continue;
    const [px, py] = toCanvas(m, s.x_m, s.y_m);
    const d = Math.hypot(px - ev.offsetX, py - ev.offsetY);
    if (d < bestD) { best = s; bestD = d; }
  }
  const changed = (best && keyOf(best)) !== (selected && keyOf(selected));
  selected = best;
  if (best) showDetails(best);
  if (changed) watchCloud(best);
  draw();
});

// From a batch's ack on the server to its dot drawn here (ms; same machine
// clock only), for the page's cost figures (live_map_browser_test).
const ackToDotMs = [];

function onSessions(r) {
  if (r.full) byKey.clear();
  for (const [user, id] of r.gone) byKey.delete(keyOf({ user, id }));
  const now = Date.now();
  for (const s of r.sessions) {
    const was = byKey.get(keyOf(s));
    s.tail = (was ? was.tail : []).concat(s.recent).slice(-kTailSteps);
    byKey.set(keyOf(s), s);
    if (was && s.steps !== was.steps && s.acked_unix_ms > 0 && ackToDotMs.length < 10000)
      ackToDotMs.push(now - s.acked_unix_ms);
  }
  sessions = [...byKey.values()];
  document.getElementById("replica").textContent = "replica " + r.replica;
  document.getElementById("status").textContent = "";
  if (selected) {
    const still = byKey.get(keyOf(selected)) || null;
    if (still) {
      showDetails(still);
      // The server restarted (full), or the session was opened again under
      // its id (gone and back): its cloud's stream has ended; open it again.
      const reopened = r.gone.some(([user, id]) => keyOf({ user, id }) === keyOf(still));
      if (r.full || reopened) watchCloud(still);
    } else {
      document.getElementById("details").innerHTML = "<p>The session ended.</p>";
      watchCloud(null);
    }
    selected = still;
  }
  draw();
}

// Reads server-sent events from `path` into onEvent(name, data) until the
// stream ends, `signal` aborts it, or nothing (not even the server's 5 s
// keep-alive) came for 20 s: a connection that died without closing.
async function readEvents(path, signal, onEvent) {
  const mine = new AbortController();
  if (signal) signal.addEventListener("abort", () => mine.abort(), { once: true });
  let idle = setTimeout(() => mine.abort(), 20000);
  try {
    const r = await fetch(path, { headers: auth.headers, signal: mine.signal });
    if (!r.ok) throw new Error(path + ": " + r.status);
    await readStream(r.body.getReader(), onEvent, () => {
      clearTimeout(idle);
      idle = setTimeout(() => mine.abort(), 20000);
    });
  } finally {
    clearTimeout(idle);
    mine.abort();  // whatever ended it (an event that failed to parse too): the connection goes
  }
}

async function readStream(reader, onEvent, onData) {
  const text = new TextDecoder();
  let buffer = "";
  for (;;) {
    const { value, done } = await reader.read();
    if (done) return;
    onData();
    buffer += text.decode(value, { stream: true });
    let end;
    while ((end = buffer.indexOf("\n\n")) >= 0) {
      const lines = buffer.slice(0, end).split("\n");
      buffer = buffer.slice(end + 2);
      const name = (lines.find(l => l.startsWith("event: ")) || "event: message").slice(7);
      const data = lines.find(l => l.startsWith("data: "));
      if (data) onEvent(name, JSON.parse(data.slice(6)));
    }
  }
}

// The sessions' stream; reconnects a second after it ends or fails (a new
// stream starts with every session again).
async function listen() {
  try {
    await readEvents("/api/events", undefined, (name, r) => onSessions(r));
  } catch (e) {
    document.getElementById("status").textContent = String(e);
  }
  setTimeout(listen, 1000);
}

// The selected session's particle cloud, while it is selected.
let cloudStream = null;
function watchCloud(s) {
  if (cloudStream) cloudStream.abort();
  cloudStream = null;
  cloud = [];
  if (!s) return;
  const mine = new AbortController();
  cloudStream = mine;
  const path = "/api/sessions/" + encodeURIComponent(s.user) + "/" +
               encodeURIComponent(s.id) + "/particles/events";
  let gone = false;
  readEvents(path, mine.signal, (name, r) => {
    if (cloudStream !== mine) return;
    gone = name === "gone";
    cloud = gone ? [] : r.particles;
    draw();
  }).catch(() => {}).then(() => {
    // Ended or failed (a 503, a restart) while still selected: again in 1 s.
    if (cloudStream !== mine || gone) return;
    cloud = [];
    setTimeout(() => { if (cloudStream === mine) watchCloud(s); }, 1000);
  });
}

(async () => {
  const r = await get("/api/maps");
  for (const m of r.maps) {
    maps[m.id] = m;
    mapSelect.add(new Option(m.id + (m.venue ? " (" + m.venue + " " + m.floor + ")" : ""), m.id));
  }
  mapSelect.onchange = () => chooseMap(mapSelect.value);
  await chooseMap(mapSelect.value);
  listen();
})();
