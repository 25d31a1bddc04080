// The live map: the floor plan of the chosen map and every session on it,
// live from /api/events (server-sent events, read with fetch so that the
// page's bearer token, from ?token=, goes in a header), and the selected
// session's particle cloud while it is selected.
"use strict";
const token = new URLSearchParams(location.search).get("token") || "";
const auth = { headers: { Authorization: "Bearer " + token } };
const plan = document.getElementById("plan");
const ctx = plan.getContext("2d");
const mapSelect = document.getElementById("map");
let maps = {}, image = null, sessions = [], selected = null, cloud = [];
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
    s.recent.forEach(([x, y], i) => {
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
  const rows = [["user", s.user], ["session", s.id], ["map", s.map], ["floor", s.floor],
                ["steps", s.steps], ["mode", s.mode], ["67% radius", s.radius67_m + " m"],
                ["streaming", s.streaming]];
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
  selected = best;
  if (best) showDetails(best);
  draw();
});

// From a batch's ack on the server to its dot drawn here (ms; same machine
// clock only), for the page's cost figures (live_map_browser_test).
const ackToDotMs = [];

function onSessions(r) {
  const before = new Map(sessions.map(s => [s.user + "/" + s.id, s.steps]));
  sessions = r.sessions;
  document.getElementById("replica").textContent = "replica " + r.replica;
  document.getElementById("status").textContent = "";
  if (selected) {
    selected = sessions.find(s => s.user === selected.user && s.id === selected.id) || null;
    if (selected) showDetails(selected);
    else document.getElementById("details").innerHTML = "<p>The session ended.</p>";
  }
  draw();
  const now = Date.now();
  for (const s of sessions) {
    const was = before.get(s.user + "/" + s.id);
    if (was !== undefined && s.steps !== was && s.acked_unix_ms > 0 && ackToDotMs.length < 10000)
      ackToDotMs.push(now - s.acked_unix_ms);
  }
}

// Reads the event stream; reconnects a second after it ends or fails.
async function listen() {
  try {
    const r = await fetch("/api/events", auth);
    if (!r.ok) throw new Error("/api/events: " + r.status);
    const reader = r.body.getReader(), text = new TextDecoder();
    let buffer = "";
    for (;;) {
      const { value, done } = await reader.read();
      if (done) break;
      buffer += text.decode(value, { stream: true });
      let end;
      while ((end = buffer.indexOf("\n\n")) >= 0) {
        const event = buffer.slice(0, end);
        buffer = buffer.slice(end + 2);
        if (event.startsWith("data: ")) onSessions(JSON.parse(event.slice(6)));
      }
    }
  } catch (e) {
    document.getElementById("status").textContent = String(e);
  }
  setTimeout(listen, 1000);
}

// The selected session's particles, twice a second while it is selected.
async function pollCloud() {
  if (selected) {
    try {
      const r = await get("/api/sessions/" + encodeURIComponent(selected.user) + "/" +
                          encodeURIComponent(selected.id) + "/particles");
      cloud = r.particles;
      draw();
    } catch (e) {
      cloud = [];
    }
  } else {
    cloud = [];
  }
  setTimeout(pollCloud, 500);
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
  pollCloud();
})();
