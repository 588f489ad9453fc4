// seabench dashboard: plain JS, no build step. Telemetry over a WebSocket drives the charts
// and the big numbers at the frame rate; /api/status (1 s) fills the tables and the buttons.
"use strict";

const $ = (sel) => document.querySelector(sel);
const DOFS = [["surge", "mm"], ["sway", "mm"], ["heave", "mm"], ["roll", "°"], ["pitch", "°"], ["yaw", "°"]];
const POSE_KEYS = ["surge_mm", "sway_mm", "heave_mm", "roll_deg", "pitch_deg", "yaw_deg"];  // a frame's pose fields
const WINDOW_S = 30;
const store = window.sessionStorage;
const ui = {
  token: store.getItem("seabench.token") || "",  // this tab's session only
  leaseId: null,   // the control lease id: in memory only, sent as X-Lease
  active: false,   // the operator touched keyboard or pointer since the last renewal
  role: "viewer", you: null, status: null, kind: "preset", t0: null, lastEvent: 0, events: new Map(),
  frames: 0, limits: { tension: 50.53, compression: 90.6 },
  // The lifting end's lever about the tilt axis and the tilt that raises it, and the similitude
  // length scale C_L: config/arm.toml's values (lifting_end_m + support_offset_m, arm_heading
  // "-x" -> pitch, +1; [prototype] length_scale), replaced by the status's when it carries them.
  arm: { lever_m: 1.13, tilt_dof: "pitch", tilt_sign: 1.0, length_scale: 50.0 },
  motion: null,    // {description, duration_s, taper_s} of the motion this tab last started
  clock: null,     // wall_s - t_s of the latest frame: turns loop times into UTC
  lastT: null,     // t_s of the latest frame
  wasMoving: false, runShown: null,
};
const MOVING = new Set(["running", "tapering_out"]);

// -- API ------------------------------------------------------------------------------------
async function api(path, { method = "GET", body, quiet = false, keepalive = false } = {}) {
  const headers = {};
  if (ui.token) headers["Authorization"] = "Bearer " + ui.token;
  if (ui.leaseId) headers["X-Lease"] = ui.leaseId;
  if (body !== undefined) headers["Content-Type"] = "application/json";
  const res = await fetch(path, { method, headers, keepalive, body: body === undefined ? undefined : JSON.stringify(body) });
  let data = null;
  try { data = await res.json(); } catch (e) { data = null; }
  if (!res.ok) {
    const detail = data && data.detail ? (typeof data.detail === "string" ? data.detail :
      data.detail.map((d) => `${(d.loc || []).slice(1).join(".")}: ${d.msg}`).join("; ")) : res.statusText;
    const err = new Error(detail); err.status = res.status; err.data = data;
    if (res.status === 409 && /^control (lapsed|held by)/.test(detail) && ui.leaseId) lostControl(detail);
    if (!quiet) toast(`${method} ${path}: ${res.status} ${detail}`);
    throw err;
  }
  return data;
}

function toast(text, kind = "bad") {
  const div = document.createElement("div");
  div.className = "msg " + kind; div.textContent = text;
  $("#toast").prepend(div);
  setTimeout(() => div.remove(), kind === "bad" ? 9000 : 3500);
}

// -- access: token, role, control lease -----------------------------------------------------
async function acquire() {
  try {
    const r = await api("/api/control/acquire", { method: "POST", quiet: true });
    ui.leaseId = r.lease_id; ui.active = false;
    toast("operator: you have control", "info");
  } catch (err) { toast(err.status === 409 ? err.message : "acquire control: " + err.message); }
  await refreshStatus();
}

async function login(token) {
  ui.token = token;
  let s;
  try { s = await api("/api/status", { quiet: true }); } catch (err) { s = null; }
  if (!s || s.role === "viewer" && !s.you) {
    ui.token = ""; store.removeItem("seabench.token"); toast("log in failed: unknown token");
  } else {
    store.setItem("seabench.token", token);
    if (s.role === "operator") await acquire();
  }
  await refreshStatus();
}

// The release is sent with the lease still in its headers (``api`` reads them at the call),
// and kept alive should the page be going away; it resolves once the server has answered.
function releaseControl() {
  const done = ui.leaseId
    ? api("/api/control/release", { method: "POST", quiet: true, keepalive: true }).catch(() => {})
    : Promise.resolve();
  ui.leaseId = null;
  return done;
}

// Logged out only once control is released: another screen may take it at once.
async function logout() {
  await releaseControl();
  ui.token = ""; store.removeItem("seabench.token");
  await refreshStatus();
}

function lostControl(why) {
  ui.leaseId = null;
  $("#lease-text").textContent = why.startsWith("control lapsed") ? "control lapsed" : why;
  toast(why.startsWith("control lapsed") ? "control lapsed: take control again" : why);
}

// Renew the lease only when the operator did something since the last renewal: an open,
// idle tab lets it lapse after the server's timeout.
["pointerdown", "keydown", "wheel"].forEach((type) => document.addEventListener(type, () => { ui.active = true; }, { passive: true }));
setInterval(() => {
  if (!ui.leaseId || !ui.active) return;
  ui.active = false;
  api("/api/control/renew", { method: "POST", quiet: true }).catch(() => {});
}, 10000);
window.addEventListener("pagehide", releaseControl);

// The e-stop needs no token and no lease; Escape triggers it from anywhere on the page.
async function estop() {
  $("#btn-estop").classList.add("latched");
  try {
    // the token only names who stopped the bench; the stop never waits for a login
    const res = await fetch("/api/estop", { method: "POST", headers: ui.token ? { Authorization: "Bearer " + ui.token } : {} });
    if (!res.ok) toast(`e-stop refused: ${res.status} ${(await res.json().catch(() => ({}))).detail || res.statusText}`);
  } catch (err) { toast("e-stop: " + err.message); }
  refreshStatus();
}
// one e-stop per press: a held key's auto-repeat sends nothing more (pressing again does)
document.addEventListener("keydown", (ev) => { if (ev.key === "Escape") { ev.preventDefault(); if (!ev.repeat) estop(); } });

// -- motion picker ----------------------------------------------------------------------------
function buildRegularRows() {
  const defaults = { heave: [18, 6], pitch: [2, 10] };
  $("#regular-rows").innerHTML = DOFS.map(([d, u]) => {
    const [a, p] = defaults[d] || [0, 0];
    const unit = u === "mm" ? "mm" : "deg";
    return `<tr><td>${d}</td><td><input type="number" step="0.1" data-key="${d}_${unit}" value="${a}" aria-label="${d} amplitude ${u}"> ${u}</td>
      <td><input type="number" step="0.1" min="0" data-key="${d}_period_s" value="${p}" aria-label="${d} period s"></td>
      <td><input type="number" step="1" data-key="${d}_phase_deg" value="0" aria-label="${d} phase degrees"></td></tr>`;
  }).join("");
}

function motionBody() {
  const body = {};
  const num = (id) => { const v = $(id).value; return v === "" ? null : Number(v); };
  if (ui.kind === "campaign") return { campaign: $("#campaign-select").value };
  if (ui.kind === "preset") body.preset = $("#preset-select").value;
  if (ui.kind === "regular") {
    body.regular = {};
    document.querySelectorAll("#regular-rows input").forEach((el) => {
      const v = Number(el.value);
      if (el.value !== "" && v !== 0) body.regular[el.dataset.key] = v;
    });
  }
  if (ui.kind === "irregular") {
    body.irregular = { hs_m: num("#irr-hs"), tp_s: num("#irr-tp"), gamma: num("#irr-gamma"), seed: num("#irr-seed") };
    body.prototype = $("#irr-prototype").checked;
  }
  if (ui.kind === "profile") body.profile = $("#profile-path").value;
  if (num("#duration") !== null) body.duration_s = num("#duration");
  if (num("#taper") !== null) body.taper_s = num("#taper");
  return body;
}

// A pre-flight result belongs to the motion it checked: any change to the picker clears it.
function clearPreflight(why = "Motion changed: pre-flight again before Start.") {
  const box = $("#preflight-result");
  if (box.classList.contains("empty") && box.textContent === why) return;
  box.className = "preflight empty"; box.textContent = why;
}

function showPreflight(r) {
  const box = $("#preflight-result");
  box.className = "preflight " + (r.accepted ? "ok" : "bad");
  const w = r.worst;
  box.innerHTML = `<div><b>${r.accepted ? "ACCEPTED" : "REJECTED"}</b> · ${esc(r.motion ? r.motion.description : "")}
    · ${r.duration_s.toFixed(1)} s</div>
    <div>worst margin <span class="margin">${w.headroom_pct.toFixed(1)} %</span></div>
    <div>${esc(w.item)} ${esc(w.quantity)} ${w.value.toFixed(2)} ${esc(w.unit)} at t = ${w.time_s.toFixed(2)} s (limit ${w.limit} ${esc(w.unit)})</div>
    ${r.accepted ? "" : `<div>${esc(r.message)}</div>`}`;
}

async function preflight() {
  if (ui.kind === "campaign") { toast("campaigns are checked step by step when they run", "info"); return; }
  try { showPreflight(await api("/api/preflight", { method: "POST", body: motionBody(), quiet: true })); }
  catch (err) {
    const box = $("#preflight-result");
    if (err.data && err.data.preflight) { showPreflight({ ...err.data.preflight, motion: null }); return; }
    box.className = "preflight bad"; box.textContent = err.message;
  }
}

async function command(cmd) {
  try {
    const body = cmd === "start" ? motionBody() : undefined;
    const res = await api("/api/" + cmd, { method: "POST", body });
    if (cmd === "start" && res.detail && res.detail.preflight) {
      showPreflight({ ...res.detail.preflight, motion: res.detail.motion });
      const m = res.detail.motion || {};
      ui.motion = { description: m.description || "", duration_s: m.duration_s ?? res.detail.preflight.duration_s,
                    taper_s: m.taper_s ?? null };
    }
  } catch (err) {
    if (cmd === "start" && err.data && err.data.preflight) showPreflight({ ...err.data.preflight, motion: null });
  }
  refreshStatus();
}

// -- charts ---------------------------------------------------------------------------------
const DARK = { paper_bgcolor: "rgba(0,0,0,0)", plot_bgcolor: "#0e141a", font: { color: "#c9d4de", size: 11 },
  margin: { l: 50, r: 10, t: 18, b: 40 }, showlegend: false };
const AX = { gridcolor: "#25303a", zerolinecolor: "#3a4756", linecolor: "#3a4756" };

// Frames are buffered as they arrive; the charts are redrawn from the buffers every
// RENDER_MS with one Plotly.react per chart (one redraw each, window and data together).
const RENDER_MS = 100;
const buf = { t: [], cmd: DOFS.map(() => []), meas: DOFS.map(() => []), lift: [], deform: [], sa: [], sb: [], rev: 0, drawn: 0 };
const ORDER = [0, 3, 1, 4, 2, 5];  // subplot order: surge|roll, sway|pitch, heave|yaw
const PLOT_CFG = { displayModeBar: false, responsive: true, staticPlot: true };

function bufferFrame(f) {
  if (ui.t0 === null) ui.t0 = f.t_s;
  buf.t.push(f.t_s - ui.t0);
  POSE_KEYS.forEach((key, d) => { buf.cmd[d].push(f.pose_cmd[key]); buf.meas[d].push(f.pose_meas[key]); });
  buf.lift.push(f.lifting_end_mm);
  buf.deform.push(deformationNow(f));
  buf.sa.push(f.stress_mpa ? f.stress_mpa.A : null);
  buf.sb.push(f.stress_mpa ? f.stress_mpa.B : null);
  buf.rev++;
}

function trim() {
  const tmax = buf.t[buf.t.length - 1];
  let k = 0;
  while (k < buf.t.length && buf.t[k] < tmax - WINDOW_S) k++;
  if (k === 0) return;
  for (const key of ["t", "lift", "deform", "sa", "sb"]) buf[key].splice(0, k);
  for (const arr of [...buf.cmd, ...buf.meas]) arr.splice(0, k);
}

function render() {
  if (!window.Plotly || buf.rev === buf.drawn || buf.t.length === 0) return;
  buf.drawn = buf.rev;
  trim();
  const tmax = buf.t[buf.t.length - 1];
  const range = [Math.max(0, tmax - WINDOW_S), Math.max(WINDOW_S, tmax)];
  const traces = [], layout = { ...DARK, datarevision: buf.rev,
    grid: { rows: 3, columns: 2, pattern: "independent", roworder: "top to bottom" } };
  ORDER.forEach((d, k) => {
    const ax = k === 0 ? "" : String(k + 1);
    traces.push({ x: buf.t, y: buf.meas[d], name: DOFS[d][0] + " meas", mode: "lines", line: { color: "#4aa3ff", width: 2 }, xaxis: "x" + ax, yaxis: "y" + ax });
    traces.push({ x: buf.t, y: buf.cmd[d], name: DOFS[d][0] + " cmd", mode: "lines", line: { color: "#f5a524", width: 2, dash: "dot" }, xaxis: "x" + ax, yaxis: "y" + ax });
    layout["xaxis" + ax] = { ...AX, range, showticklabels: k >= 4, title: k >= 4 ? { text: "time s", font: { size: 11 } } : undefined };
    layout["yaxis" + ax] = { ...AX, autorange: true, title: { text: `${DOFS[d][0]} ${DOFS[d][1]}`, font: { size: 11 } } };
  });
  Plotly.react("chart-dof", traces, layout, PLOT_CFG);
  const tx = { ...AX, range, title: { text: "time s" } };
  Plotly.react("chart-lift", [
      { x: buf.t, y: buf.lift, name: "laser (displacement)", mode: "lines", line: { color: "#2ecc71", width: 2 } },
      { x: buf.t, y: buf.deform, name: "deformation", mode: "lines", line: { color: "#ff7eb6", width: 2 } }],
    { ...DARK, datarevision: buf.rev, showlegend: true, legend: { orientation: "h", x: 0.5, xanchor: "center", y: 1.18 },
      yaxis: { ...AX, autorange: true, title: { text: "lifting end mm" } }, xaxis: tx }, PLOT_CFG);
  const { tension, compression } = ui.limits;
  // Autoscaled on the signal (a ±1 MPa swing is not a flat line); an allowable is drawn only
  // when the signal comes within reach of it, else named in the axis title.
  const yr = span([...buf.sa, ...buf.sb], 1.0);
  const near = (y) => y >= yr[0] - (yr[1] - yr[0]) && y <= yr[1] + (yr[1] - yr[0]);
  const shown = [[tension, `allowable tension ${tension} MPa`], [-compression, `allowable compression −${compression} MPa`]].filter(([y]) => near(y));
  const lim = (y) => ({ type: "line", xref: "paper", x0: 0, x1: 1, y0: y, y1: y, line: { color: "#ff4d4f", width: 1.5, dash: "dash" } });
  const lab = (y, text) => ({ xref: "paper", x: 0.01, y, text, showarrow: false, font: { color: "#ff8a8c", size: 10 }, yshift: y > 0 ? -9 : 9, xanchor: "left" });
  const lo = Math.min(yr[0], ...shown.map(([y]) => y)), hi = Math.max(yr[1], ...shown.map(([y]) => y));
  const pad = 0.08 * (hi - lo);
  Plotly.react("chart-strain", [
      { x: buf.t, y: buf.sa, name: "A (support)", mode: "lines", line: { color: "#f5a524", width: 2 } },
      { x: buf.t, y: buf.sb, name: "B (contact)", mode: "lines", line: { color: "#c678dd", width: 2 } }],
    { ...DARK, datarevision: buf.rev, showlegend: true, legend: { orientation: "h", x: 0.5, xanchor: "center", y: 1.18 },
      yaxis: { ...AX, title: { text: shown.length === 2 ? "stress MPa" : `stress MPa (allowable +${tension} / −${compression})`, font: { size: 10 } },
               range: [lo - pad, hi + pad] }, xaxis: tx,
      shapes: shown.map(([y]) => lim(y)), annotations: shown.map(([y, t]) => lab(y, t)) },
    PLOT_CFG);
}

// [min, max] of the finite values, at least min_span wide, centred on the data.
function span(values, minSpan) {
  let lo = Infinity, hi = -Infinity;
  for (const v of values) if (v !== null && Number.isFinite(v)) { lo = Math.min(lo, v); hi = Math.max(hi, v); }
  if (lo === Infinity) return [-minSpan / 2, minSpan / 2];
  if (hi - lo < minSpan) { const c = (hi + lo) / 2; lo = c - minSpan / 2; hi = c + minSpan / 2; }
  return [lo, hi];
}
// Redraw at most every RENDER_MS, and back off when a redraw is slow (a weak or busy PC):
// the charts never take more than about a quarter of the page's main thread, so the buttons,
// above all the e-stop, stay responsive.
function renderLoop() {
  const t0 = performance.now();
  try { render(); } finally {
    setTimeout(renderLoop, Math.max(RENDER_MS, 3 * (performance.now() - t0)));
  }
}
renderLoop();

// -- telemetry ------------------------------------------------------------------------------
function fmt(v, digits = 2) { return v === null || v === undefined || Number.isNaN(v) ? "—" : Number(v).toFixed(digits); }
function esc(s) { return String(s ?? "").replace(/[&<>"']/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" }[c])); }

// The lifting end's deformation now (mm, model): the laser's displacement minus the rigid
// motion the deck gives the lifting end (heave + lever·tilt), as bench.store.strain reads it.
function deformationNow(f) {
  if (f.lifting_end_mm === null || f.lifting_end_mm === undefined) return null;
  const { lever_m, tilt_dof, tilt_sign } = ui.arm;
  const rigid = f.pose_meas.heave_mm + tilt_sign * lever_m * 1e3 * f.pose_meas[tilt_dof + "_deg"] * Math.PI / 180;
  return f.lifting_end_mm - rigid;
}

// Half the peak-to-peak of the deformation over the last DEFORM_WINDOW_S: the reading the
// paper compares (section 5.3), shown at model scale and at prototype scale (× C_L).
const DEFORM_WINDOW_S = 10;
function deformationTile() {
  const n = buf.t.length;
  if (!n) return;
  const t1 = buf.t[n - 1];
  let lo = Infinity, hi = -Infinity, first = t1;
  for (let i = n - 1; i >= 0 && buf.t[i] >= t1 - DEFORM_WINDOW_S; i--) {
    const v = buf.deform[i];
    if (v !== null && Number.isFinite(v)) { lo = Math.min(lo, v); hi = Math.max(hi, v); first = buf.t[i]; }
  }
  const half = lo === Infinity || t1 - first < 2 ? null : (hi - lo) / 2;  // 2 s at least
  $("#val-deform").textContent = fmt(half, 2);
  $("#val-deform-proto").textContent = half === null ? "—" : fmt(half * ui.arm.length_scale, 0);
}

// Progress of the running motion: its start is the history's last "→ running" transition
// (loop time, the frames' clock); its length the status's motion, else this tab's own start.
function progress() {
  const s = ui.status, box = $("#progress");
  const moving = s && MOVING.has(s.state);
  const motion = (s && s.motion) || ui.motion;
  const startT = s && s.motion && s.motion.started_t_s !== undefined ? s.motion.started_t_s : lastEntry(s, "running");
  if (!moving || !motion || !motion.duration_s || startT === null || ui.lastT === null) { box.hidden = true; return; }
  const elapsed = Math.max(0, ui.lastT - startT), total = motion.duration_s;
  const pct = Math.min(100, 100 * elapsed / total);
  box.hidden = false;
  $("#progress-fill").style.width = pct.toFixed(1) + "%";
  box.querySelector(".bar").setAttribute("aria-valuenow", pct.toFixed(0));
  $("#progress-text").textContent = s.state === "tapering_out" ? `tapering out · ${fmt(elapsed, 0)} s` :
    `${fmt(pct, 0)} % · ${clock(elapsed)} of ${clock(total)} · ${clock(Math.max(0, total - elapsed))} left`;
}

function lastEntry(s, to) {
  const h = (s && s.history) || [];
  for (let i = h.length - 1; i >= 0; i--) if (h[i].to === to) return h[i].t_s;
  return null;
}

function clock(sec) {
  const m = Math.floor(sec / 60), r = Math.floor(sec % 60);
  return `${m}:${String(r).padStart(2, "0")}`;
}

function onFrame(f) {
  ui.frames++;
  ui.lastT = f.t_s;
  if (f.wall_s !== undefined) ui.clock = f.wall_s - f.t_s;
  $("#val-heave-cmd").textContent = fmt(f.pose_cmd.heave_mm);
  $("#val-heave-meas").textContent = fmt(f.pose_meas.heave_mm);
  $("#val-pitch-meas").textContent = fmt(f.pose_meas.pitch_deg);
  $("#val-lift").textContent = fmt(f.lifting_end_mm, 1);
  if (f.stress_mpa) {
    $("#val-stress-a").textContent = fmt(f.stress_mpa.A);
    $("#val-stress-b").textContent = fmt(f.stress_mpa.B);
    $("#val-stress-a").parentElement.classList.toggle("alarm", f.stress_mpa.A > ui.limits.tension);
    $("#val-stress-b").parentElement.classList.toggle("alarm", -f.stress_mpa.B > ui.limits.compression);
  }
  if (f.attitude) ["roll", "pitch", "yaw"].forEach((k) => { $("#att-" + k).textContent = fmt(f.attitude[k + "_deg"]); });
  setState(f.state, f.fault);
  const rows = document.querySelectorAll("#legs-table tbody tr");
  rows.forEach((tr, i) => {
    tr.querySelector(".position").textContent = fmt(f.legs.position_mm[i], 2);
    tr.querySelector(".target").textContent = fmt(f.legs.target_mm[i], 2);
    tr.querySelector(".ferr").textContent = fmt(f.legs.following_error_mm[i], 3);
    tr.querySelector(".speed-cmd").textContent = fmt(f.legs.speed_cmd_mm_s[i], 2);
    tr.querySelector(".speed").textContent = fmt(f.legs.speed_mm_s[i], 2);
  });
  bufferFrame(f);
  deformationTile();
  progress();
}

function connect() {
  const ws = new WebSocket((location.protocol === "https:" ? "wss://" : "ws://") + location.host + "/ws/telemetry");
  const note = $("#telemetry-note");
  // hidden at the first frame, not at open: a refused connection is opened, then closed
  ws.onmessage = (ev) => { note.hidden = true; onFrame(JSON.parse(ev.data)); };
  ws.onclose = (ev) => {
    // 1013: the server serves as many telemetry clients as it allows; say so (in a line of its
    // own: the status poll rewrites the state and fault lines), and ask less often
    const busy = ev.code === 1013;
    const text = busy ? `telemetry ${ev.reason || "busy"}: retrying in 5 s` : "telemetry disconnected: reconnecting…";
    note.textContent = text;
    note.hidden = false;
    setState("unknown", text);
    setTimeout(connect, busy ? 5000 : 1000);
  };
}

function setState(state, fault) {
  const badge = $("#state-badge");
  if (badge.dataset.state !== state) {
    badge.dataset.state = state;
    badge.className = "state state-" + state;
    badge.textContent = state === "unknown" ? "NO LINK" : state.replace("_", " ");
  }
  $("#fault-text").textContent = fault || "";
  $("#btn-estop").classList.toggle("latched", state === "fault" && /emergency stop/.test(fault || ""));
  estopInfo(state);
}

// Who stopped the bench, when (UTC), and how fast every drive reached zero speed.
function estopInfo(state) {
  const box = $("#estop-info"), s = ui.status, e = s && s.last_estop;
  if (state !== "fault" || !e) { box.hidden = true; return; }
  const ms = Object.values(e.zeroed_after_ms || {});
  const zeroed = e.zeroed_monotonic_s === null ? `zeroing the drives (${e.drives_zeroed}/${e.drives})…` :
    `${e.drives_zeroed}/${e.drives} drives at zero speed within ${fmt(Math.max(0, ...ms), 0)} ms`;
  const when = ui.clock === null ? "" : " at " + new Date(1000 * (e.requested_monotonic_s + ui.clock)).toISOString().slice(11, 19) + " UTC";
  const text = `E-STOP by ${e.who || "anonymous"}${when} · ${zeroed}`;
  if (box.textContent !== text) box.textContent = text;
  box.hidden = false;
}

// -- status, events, runs -------------------------------------------------------------------
async function refreshStatus() {
  let s;
  try { s = await api("/api/status", { quiet: true }); } catch (err) { return; }
  ui.status = s; ui.role = s.role; ui.you = s.you;
  adoptArm(s);
  const moving = MOVING.has(s.state);
  if (ui.wasMoving && !moving) runEnded(s.run_id);
  if (moving && !ui.wasMoving) ui.runShown = null;
  ui.wasMoving = moving;
  $("#bench-name").textContent = s.name + " · " + s.operator;
  $("#sim-badge").hidden = !s.simulated;
  setState(s.state, s.fault);
  ui.limits = { tension: s.strain.allowable_tension_mpa, compression: s.strain.allowable_compression_mpa };
  $("#lim-a").textContent = `≤ ${ui.limits.tension}`; $("#lim-b").textContent = `≥ −${ui.limits.compression}`;
  const holder = s.control.holder;
  const mine = Boolean(holder && ui.leaseId && holder.client === ui.you);
  if (ui.leaseId && !holder) lostControl("control lapsed");
  const role = $("#role-badge");
  role.textContent = s.role === "operator" ? (mine ? "OPERATOR · IN CONTROL" : "OPERATOR") : "VIEWER";
  role.className = "role " + (s.role === "operator" ? (mine ? "control" : "operator") : "viewer");
  if (!(ui.leaseId && !holder))
    $("#lease-text").textContent = holder ? (mine ? "" : `control: ${holder.client} since ${holder.since_utc.slice(11, 19)} UTC`) : "control free";
  $("#login-form").hidden = Boolean(s.you);
  $("#btn-logout").hidden = !s.you;
  $("#btn-acquire").hidden = !(s.role === "operator" && !mine);
  $("#btn-acquire").disabled = Boolean(holder);
  document.querySelectorAll("button.cmd").forEach((b) => { b.disabled = !(mine && s.allowed.includes(b.dataset.cmd)); });
  $("#run-text").textContent = s.run_id ? ` · recording run ${s.run_id}` : "";
  legsTable(s.legs); loopStats(s.loop); devicesTable(s.devices); history(s.history);
  progress();
}

// Geometry and scale from the status when the engine publishes them (see ui.arm).
function adoptArm(s) {
  const g = s.lifting_end || {};
  for (const k of ["lever_m", "tilt_sign", "length_scale"]) if (typeof g[k] === "number") ui.arm[k] = g[k];
  if (["roll", "pitch"].includes(g.tilt_dof)) ui.arm.tilt_dof = g.tilt_dof;  // the tilt axis's name
}

// A run's row is written by a worker after the motion ends: refresh the table a few times,
// then show the run's fidelity metrics when the API serves them.
let endedRun = null;
function runEnded(runId) {
  endedRun = runId || endedRun;
  [300, 1500, 4000].forEach((ms) => setTimeout(async () => { await refreshRuns(); showRunMetrics(); }, ms));
}

function legsTable(legs) {
  const body = $("#legs-table tbody");
  if (body.children.length !== legs.length)
    body.innerHTML = legs.map((l) => `<tr data-leg="${esc(l.name)}"><td>${esc(l.name)}</td><td class="position"></td><td class="target"></td>
      <td class="ferr"></td><td class="speed-cmd"></td><td class="speed"></td><td class="load"></td><td class="alarm"></td></tr>`).join("");
  legs.forEach((l, i) => {
    const tr = body.children[i];
    tr.querySelector(".position").textContent = fmt(l.position_mm);
    tr.querySelector(".target").textContent = fmt(l.target_mm);
    tr.querySelector(".ferr").textContent = fmt(l.following_error_mm, 3);
    tr.querySelector(".speed-cmd").textContent = fmt(l.speed_cmd_mm_s);
    tr.querySelector(".speed").textContent = fmt(l.speed_mm_s);
    tr.querySelector(".load").textContent = fmt(l.load_pct, 1);
    const a = tr.querySelector(".alarm");
    a.textContent = l.alarm_code ? `AL${String(l.alarm_code).padStart(3, "0")} ${l.alarm}` : (l.alarm_code === 0 ? "none" : "—");
    a.className = "alarm" + (l.alarm_code ? " alarm-on" : "");
  });
}

function loopStats(lp) {
  const rows = [["rate", `${fmt(lp.rate_hz, 1)} Hz`], ["cycles", lp.cycles], ["overruns", lp.overruns],
    ["period p50", `${fmt(lp.period_p50_ms)} ms`], ["period p99", `${fmt(lp.period_p99_ms)} ms`],
    ["period error p99", `${fmt(lp.period_error_p99_ms, 3)} ms`], ["cycle p99", `${fmt(lp.cycle_p99_ms)} ms`],
    ["compute p99", `${fmt(lp.compute_p99_ms, 3)} ms`], ["alarm polls put off", lp.alarm_polls_deferred]];
  $("#loop-stats").innerHTML = rows.map(([k, v]) => `<dt>${k}</dt><dd>${v}</dd>`).join("");
}

function devicesTable(buses) {
  const now = Date.now() / 1000, out = [];
  for (const [bus, b] of Object.entries(buses)) {
    out.push(`<tr><td colspan="8"><b>${esc(bus)}</b> <span class="muted">${esc(b.port)} · ${fmt(100 * b.utilisation, 0)} % busy</span></td></tr>`);
    for (const [name, d] of Object.entries(b.devices)) {
      const age = d.last_seen_wall ? now - d.last_seen_wall : null;
      out.push(`<tr class="${d.healthy ? "" : "bad"}"><td><span class="dot ${d.healthy ? "ok" : "bad"}"></span>${esc(name)}</td>
        <td>${fmt(d.latency_p50_ms)}</td><td>${fmt(d.latency_p99_ms)}</td><td>${d.ok}</td><td>${d.timeouts}</td><td>${d.bad_frames}</td>
        <td>${age === null ? "never" : fmt(Math.max(0, age), 1) + " s ago"}</td><td>${esc(d.last_error || "")}</td></tr>`);
    }
  }
  $("#devices-table tbody").innerHTML = out.join("");
}

function history(h) {
  $("#state-history").innerHTML = h.slice(-30).reverse().map((tr) =>
    `<li><b>${esc(tr.from)} → ${esc(tr.to)}</b> <span class="muted">t=${fmt(tr.t_s, 2)} s${tr.who ? " · " + esc(tr.who) : ""}</span><br>${esc(tr.cause)}</li>`).join("");
}

async function refreshEvents() {
  let list;
  try { list = await api(`/api/events?since_id=0&limit=300`, { quiet: true }); } catch (err) { return; }
  const body = $("#events-table tbody");
  const canAck = ui.role === "operator";
  const onlyAlarms = $("#events-filter").value === "alarms";
  body.innerHTML = list.slice().reverse().filter((e) => !onlyAlarms || e.severity !== "info").map((e) => {
    const cls = e.acked_by ? "acked" : (e.severity === "alarm" ? "bad" : e.severity === "warning" ? "warn" : "");
    const ack = e.needs_ack ? (e.acked_by ? `<span class="muted">✓ ${esc(e.acked_by)}</span>` :
      `<button class="ack" data-id="${e.id}" aria-label="acknowledge event ${e.id}" ${canAck ? "" : "disabled"}>Ack</button>`) : "";
    return `<tr class="${cls}" data-id="${e.id}"><td>${esc(e.utc.slice(11, 23))}</td><td>${esc(e.severity || "")}</td><td>${esc(e.kind)}</td><td>${esc(e.who)}</td><td>${esc(e.text)}${e.repeats ? ` <span class="muted">×${e.repeats + 1}, last ${esc((e.last_utc || "").slice(11, 19))}${e.last_who ? " by " + esc(e.last_who) : ""}</span>` : ""}</td><td>${ack}</td></tr>`;
  }).join("");
  const n = list.filter((e) => e.needs_ack && !e.acked_by).length;
  $("#unacked").hidden = n === 0; $("#unacked").textContent = n;
}

async function refreshRuns() {
  let runs;
  try { runs = await api("/api/runs?limit=50", { quiet: true }); } catch (err) { return; }
  $("#runs-table tbody").innerHTML = runs.map((r) => `<tr><td title="${esc(r.run_id)}">${esc(r.run_id)}</td>
    <td>${esc((r.started_utc || "").slice(0, 19).replace("T", " "))}</td><td>${esc(r.sea_state || "")}</td><td>${esc(r.outcome)}</td>
    <td>${fmt(r.duration_s, 1)}</td><td>${r.sample_count ?? ""}</td>
    <td><a href="${r.links.csv}" download>CSV</a>${r.links.report ? ` · <a href="${r.links.report}" target="_blank">report</a>` : ""}</td></tr>`).join("") ||
    `<tr><td colspan="7" class="muted">no runs recorded yet</td></tr>`;
  ui.latestRun = runs.length ? runs[0] : null;
}

// Tracking fidelity of the latest finished run (its metrics.json), when /api/runs/{id} has it.
async function showRunMetrics() {
  const r = ui.latestRun;
  if (!r || r.outcome === "running" || ui.runShown === r.run_id) return;
  let run;
  try { run = await api(r.links.self, { quiet: true }); } catch (err) { return; }
  const m = run.metrics || (run.summary && run.summary.metrics);
  const box = $("#run-metrics");
  if (!m || !m.dof) { box.hidden = true; return; }
  ui.runShown = r.run_id;
  const rows = Object.entries(m.dof).filter(([, d]) => d.amplitude_cmd).map(([name, d]) =>
    `<tr><td>${esc(name)}</td><td>${fmt(d.amplitude_cmd)} ${esc(d.unit)}</td><td>${fmt(d.amplitude_meas)} ${esc(d.unit)}</td>
     <td>${fmt(d.amplitude_error_pct)} %</td><td>${fmt(d.phase_lag_deg)} °</td><td>${fmt(d.rms_error, 3)} ${esc(d.unit)}</td></tr>`).join("");
  box.innerHTML = `<b>Fidelity of run ${esc(r.run_id)}</b> (${esc(r.outcome)})
    <table aria-label="tracking fidelity of the last run"><thead><tr><th>DOF</th><th>amplitude cmd</th><th>amplitude meas</th>
    <th>amplitude error</th><th>phase lag</th><th>RMS error</th></tr></thead><tbody>${rows || '<tr><td colspan="6">no moving DOF</td></tr>'}</tbody></table>`;
  box.hidden = false;
}

async function loadCampaigns() {
  try {
    const names = await api("/api/campaigns", { quiet: true });
    if (names.length) $("#campaign-select").innerHTML = names.map((n) => `<option>${esc(n)}</option>`).join("");
  } catch (err) { /* the picker keeps its placeholder */ }
}

// -- wiring -----------------------------------------------------------------------------------
function wire() {
  buildRegularRows();
  const tabs = [...document.querySelectorAll(".tab")];
  const select = (tab) => {
    if (ui.kind !== tab.dataset.kind) clearPreflight();
    ui.kind = tab.dataset.kind;
    tabs.forEach((t) => {
      const on = t === tab;
      t.classList.toggle("active", on); t.setAttribute("aria-selected", String(on)); t.tabIndex = on ? 0 : -1;
    });
    document.querySelectorAll(".pane").forEach((p) => { p.hidden = p.dataset.kind !== ui.kind; });
  };
  tabs.forEach((tab, i) => {
    tab.addEventListener("click", () => select(tab));
    tab.addEventListener("keydown", (ev) => {  // the ARIA tabs pattern: arrows, Home, End
      const to = { ArrowRight: i + 1, ArrowLeft: i - 1, Home: 0, End: tabs.length - 1 }[ev.key];
      if (to === undefined) return;
      ev.preventDefault();
      const next = tabs[(to + tabs.length) % tabs.length];
      select(next); next.focus();
    });
  });
  document.querySelector(".card.motion").addEventListener("input", (ev) => { if (ev.target.closest(".pane, .timing")) clearPreflight(); });
  document.querySelector(".card.motion").addEventListener("change", (ev) => { if (ev.target.closest(".pane, .timing")) clearPreflight(); });
  $("#events-filter").addEventListener("change", refreshEvents);
  document.querySelectorAll("button.cmd").forEach((b) => b.addEventListener("click", () => command(b.dataset.cmd)));
  $("#btn-estop").addEventListener("click", estop);
  $("#btn-acquire").addEventListener("click", acquire);
  $("#btn-preflight").addEventListener("click", preflight);
  $("#login-form").addEventListener("submit", (ev) => { ev.preventDefault(); login($("#token-input").value.trim()); $("#token-input").value = ""; });
  $("#btn-logout").addEventListener("click", logout);
  $("#events-table").addEventListener("click", async (ev) => {
    const b = ev.target.closest("button.ack");
    if (!b) return;
    try { await api(`/api/events/${b.dataset.id}/ack`, { method: "POST" }); } catch (err) { /* toasted */ }
    refreshEvents();
  });
  connect();
  refreshStatus(); refreshEvents(); refreshRuns().then(showRunMetrics); loadCampaigns();
  setInterval(refreshStatus, 1000);
  setInterval(refreshEvents, 2000);
  setInterval(refreshRuns, 10000);
}

document.addEventListener("DOMContentLoaded", wire);
