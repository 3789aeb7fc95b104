// The plain page at /: upload bundles, list and download models and recordings, training history, the scene.
// Plain DOM and fetch only: nothing is loaded from a CDN or the internet.
"use strict";

const $ = (sel) => document.querySelector(sel);
const tokenInput = $("#token");
tokenInput.value = new URLSearchParams(location.search).get("token") || sessionStorage.getItem("embody-token") || "";
tokenInput.addEventListener("change", () => { sessionStorage.setItem("embody-token", tokenInput.value); tokenChecked = false; });
let tokenChecked = false;

// Beyond loopback every route but /api/health needs the token: ask for it once, check it with one read (which
// also leaves the server's HttpOnly cookie, so the scene at /scene/ and the download links work), keep it for
// this tab.
async function ensureToken(required) {
  if (!required || tokenChecked) return;
  let token = tokenInput.value;
  for (let tries = 0; tries < 3; tries++) {
    if (!token) token = window.prompt("This service needs its API token (the one given to embody serve --token):") || "";
    if (!token) return;
    const r = await fetch(`/api/robot/state?token=${encodeURIComponent(token)}`);
    if (r.ok) {
      tokenInput.value = token;
      sessionStorage.setItem("embody-token", token);
      tokenChecked = true;
      return;
    }
    token = "";
    toast("wrong API token", true);
  }
}

function headers(extra = {}) {
  const h = { ...extra };
  if (tokenInput.value) h.Authorization = `Bearer ${tokenInput.value}`;
  return h;
}

function toast(text, isError = false) {
  const el = $("#toast");
  el.textContent = text;
  el.className = "show" + (isError ? " error" : "");
  clearTimeout(toast.timer);
  toast.timer = setTimeout(() => { el.className = ""; }, 4000);
}

async function api(method, path, body, isForm = false) {
  const init = { method, headers: headers(isForm || body === undefined ? {} : { "Content-Type": "application/json" }) };
  if (body !== undefined) init.body = isForm ? body : JSON.stringify(body);
  const r = await fetch(path, init);
  const text = await r.text();
  let data = null;
  try { data = text ? JSON.parse(text) : null; } catch { data = text; }
  if (!r.ok) {
    const detail = data && data.detail ? (typeof data.detail === "string" ? data.detail : JSON.stringify(data.detail)) : r.statusText;
    throw new Error(`${r.status}: ${detail}`);
  }
  return data;
}

function cell(tr, content) {
  const td = document.createElement("td");
  if (content instanceof Node) td.appendChild(content); else td.textContent = content ?? "";
  tr.appendChild(td);
  return td;
}

function button(label, onClick, cls = "small") {
  const b = document.createElement("button");
  b.textContent = label;
  b.className = cls;
  b.addEventListener("click", onClick);
  return b;
}

function link(label, href) {
  const a = document.createElement("a");
  a.textContent = label;
  a.href = href;
  a.setAttribute("download", "");
  return a;
}

function mae(metrics) {
  if (!metrics) return "";
  const after = metrics.retrain && metrics.retrain.after;
  const v = after ? after.joint_mae_deg : metrics.pipeline_joint_mae_deg;
  return typeof v === "number" ? `${v.toFixed(2)} deg` : "";
}

async function refreshHealth() {
  try {
    const h = await api("GET", "/api/health");
    await ensureToken(h.token_required);
    showHealth(h);
  } catch (e) { $("#status").textContent = "server unreachable"; $("#status").className = "pill bad"; }
}

function showHealth(h) {
  const s = $("#status");
  const src = h.operator || {};
  if (h.estopped) { s.textContent = "E-STOP latched"; s.className = "pill bad"; }
  else if (!h.model) { s.textContent = "no model active"; s.className = "pill warn"; }
  else if (!src.connected) { s.textContent = `model ${h.model} - no operator`; s.className = "pill warn"; }
  else { s.textContent = `model ${h.model} - operator ${src.rate_hz} frames/s`; s.className = "pill ok"; }
  setScene(h.scene_path);
}

let sceneUrl = null;
function setScene(path) {
  if (!path) { $("#scene").hidden = true; $("#scene-missing").hidden = false; return; }
  const url = path;  // the scene through this port (the token's cookie authorises it beyond loopback)
  if (url === sceneUrl) return;
  sceneUrl = url;
  $("#scene").hidden = false; $("#scene-missing").hidden = true;
  $("#scene").src = url;
  $("#scene-link").href = url;
}

async function refreshModels() { showModels(await api("GET", "/api/models")); }

function showModels(models) {
  const tbody = $("#models tbody");
  tbody.replaceChildren();
  for (const m of models) {
    const tr = document.createElement("tr");
    if (m.active) tr.className = "active";
    const code = document.createElement("code"); code.textContent = m.id;
    cell(tr, code);
    cell(tr, m.created || "");
    cell(tr, mae(m.metrics));
    cell(tr, m.parent || "");
    const actions = document.createElement("span");
    if (!m.active) actions.appendChild(button("Activate", () => act(`activate ${m.id}`, () => api("POST", `/api/models/${m.id}/activate`))));
    else actions.appendChild(document.createTextNode("active "));
    actions.appendChild(document.createTextNode(" "));
    actions.appendChild(link("download", `/api/models/${m.id}/download`));
    cell(tr, actions);
    tbody.appendChild(tr);
  }
}

async function refreshRecordings() { showRecordings(await api("GET", "/api/recordings")); }

function showRecordings(recs) {
  const tbody = $("#recordings tbody");
  tbody.replaceChildren();
  for (const r of recs) {
    const tr = document.createElement("tr");
    if (r.recording) tr.className = "active";
    const code = document.createElement("code"); code.textContent = r.id;
    cell(tr, code);
    cell(tr, r.kind || "");
    cell(tr, `${(r.duration_s || 0).toFixed(1)} s`);
    const n = Object.values(r.messages || {}).reduce((a, b) => a + b, 0);
    const pairs = (r.messages || {})["/demo/pair"];
    cell(tr, `${n}${pairs ? ` (${pairs} pairs)` : ""}${r.complete ? "" : " - open"}`);
    const actions = document.createElement("span");
    if (r.recording) actions.appendChild(button("Stop", () => act(`stop ${r.id}`, () => api("POST", `/api/recordings/${r.id}/stop`))));
    else {
      actions.appendChild(link("download", `/api/recordings/${r.id}`));
      actions.appendChild(document.createTextNode(" "));
      actions.appendChild(button("Delete", () => { if (confirm(`Delete ${r.id}?`)) act(`delete ${r.id}`, () => api("DELETE", `/api/recordings/${r.id}`)); }));
    }
    cell(tr, actions);
    tbody.appendChild(tr);
  }
}

async function refreshJobs() { showJobs(await api("GET", "/api/training")); }

function showJobs(jobs) {
  const tbody = $("#jobs tbody");
  tbody.replaceChildren();
  for (const j of jobs) {
    const tr = document.createElement("tr");
    cell(tr, j.id);
    cell(tr, j.kind);
    cell(tr, j.error ? `${j.state}: ${j.error}` : j.state);
    const bar = document.createElement("span"); bar.className = "bar";
    const fill = document.createElement("i"); fill.style.width = `${Math.round((j.progress || 0) * 100)}%`;
    bar.appendChild(fill);
    cell(tr, bar);
    const r = j.metrics && j.metrics.retrain;
    cell(tr, r && r.after ? `${r.before ? r.before.joint_mae_deg.toFixed(2) + " -> " : ""}${r.after.joint_mae_deg.toFixed(2)} deg` : "");
    cell(tr, j.bundle_id || "");
    tbody.appendChild(tr);
  }
}

async function act(what, fn) {
  try { await fn(); toast(`${what}: done`); } catch (e) { toast(`${what}: ${e.message}`, true); }
  refreshAll();
}

// The status comes pushed on /ws/status (one message every 2 s: health, and each list when it changed); while
// that socket is down the page polls the four routes every 2 s and tries the socket again every 5 s.
let statusSocket = null;
let pollTimer = null;

async function refreshAll() {
  if (statusSocket && statusSocket.readyState === WebSocket.OPEN) {
    statusSocket.send(JSON.stringify({ type: "refresh" }));
    return;
  }
  await Promise.allSettled([refreshHealth(), refreshModels(), refreshRecordings(), refreshJobs()]);
}

function showStatus(m) {
  showHealth(m.health);
  if (m.models) showModels(m.models);
  if (m.recordings) showRecordings(m.recordings);
  if (m.training) showJobs(m.training);
}

function poll(on) {
  if (on && pollTimer === null) pollTimer = setInterval(refreshAll, 2000);
  if (!on && pollTimer !== null) { clearInterval(pollTimer); pollTimer = null; }
}

function openStatus() {
  const query = tokenInput.value ? `?token=${encodeURIComponent(tokenInput.value)}` : "";
  const ws = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws/status${query}`);
  ws.onopen = () => { statusSocket = ws; poll(false); };
  ws.onmessage = (ev) => {
    const m = JSON.parse(ev.data);
    if (m.type === "status") showStatus(m);
    else if (m.type === "error") toast(`status: ${m.detail}`, true);
  };
  ws.onclose = () => {
    if (statusSocket === ws) statusSocket = null;
    poll(true);
    setTimeout(openStatus, 5000);
  };
}

$("#estop").addEventListener("click", () => act("e-stop", () => api("POST", "/api/robot/estop")));
$("#reset").addEventListener("click", () => act("reset", () => api("POST", "/api/robot/reset")));
$("#rollback").addEventListener("click", () => act("rollback", () => api("POST", "/api/models/rollback")));
$("#upload").addEventListener("submit", async (ev) => {
  ev.preventDefault();
  const form = new FormData();
  form.append("file", $("#bundle").files[0]);
  try {
    const m = await api("POST", "/api/models", form, true);
    $("#upload-result").textContent = `stored ${m.id}`;
    toast(`uploaded ${m.id}`);
  } catch (e) { $("#upload-result").textContent = e.message; toast(`upload refused: ${e.message}`, true); }
  refreshAll();
});
$("#record").addEventListener("submit", (ev) => {
  ev.preventDefault();
  act("start recording", () => api("POST", "/api/recordings", { name: $("#rec-name").value, kind: $("#rec-kind").value }));
});

refreshHealth().finally(() => { refreshAll(); openStatus(); });  // the token first, once
