// The /ui page: replay an episode at 15 Hz, ask POST /v1/forecast at every step for a few candidate
// robot goals, and draw the person, the robot and each candidate's forecast in two orthographic views.
// With "arm" ticked (or ?arm=1), an episode that carries the arm's joint angles is sent as joints: the
// page then draws the arm's links (its description's capsules, from GET /v1/robots) and colours each
// candidate by the arm's clearance where the server knows it.
// Plain browser JavaScript: no build step, no libraries.
"use strict";

const HISTORY = 15;          // frames of history the model takes (1 s at 15 Hz)
const HORIZON = 15;          // frames it forecasts
const RATE_HZ = 15;
const RECORDED_HZ = 120;     // CoMaD's motion capture rate
const COMAD_HUMAN = [0, 1, 2, 3, 4, 5, 6, 9, 10];  // Person_1's 11 points -> the 9 joints
const COMAD_ROBOT = [10, 11];                      // Robot's 12 points -> the 2 keypoints
const BONES = [[0, 1], [0, 2], [1, 3], [3, 5], [5, 7], [2, 4], [4, 6], [6, 8]];
const HANDS = [5, 6, 7, 8];
const VIEWS = [{ name: "top (x-y)", a: 0, b: 1 }, { name: "side (x-z)", a: 0, b: 2 }];
const OFFSET_M = 0.3;        // how far the alternative goals sit from the robot's current position
const RED_M = 0.2, GREEN_M = 0.5;
const RED = [219, 38, 31], YELLOW = [242, 191, 26], GREEN = [38, 173, 64];

const $ = (id) => document.getElementById(id);
const canvas = $("scene");
const ctx = canvas.getContext("2d");
const params = new URLSearchParams(location.search);
// A bearer token for servers with authentication on: typed into the page, kept for this tab only
// (sessionStorage), sent as the Authorization header of every API call, never put in a URL.
const TOKEN_KEY = "interact-token";

function authorized(options = {}) {
  const token = sessionStorage.getItem(TOKEN_KEY);
  if (!token) return options;
  return { ...options, headers: { ...(options.headers || {}), Authorization: `Bearer ${token}` } };
}

function unauthorized(url) {
  return new Error(`${url}: HTTP 401, this server needs a bearer token: enter it in the Token field`);
}

const state = {
  episode: null, step: HISTORY - 1, playing: params.get("autoplay") !== "0", busy: false,
  requests: 0, responses: 0, timer: null, generation: 0, robots: {},
};

// --- episodes --------------------------------------------------------------------------------------

function rows(flat, points) {
  // one flat row [x0, y0, z0, x1, ...] -> [[x0, y0, z0], ...]
  const out = [];
  for (let p = 0; p < points; p++) out.push([flat[3 * p], flat[3 * p + 1], flat[3 * p + 2]]);
  return out;
}

function fromCompact(doc) {
  return {
    name: doc.name || "episode", title: doc.title || doc.name,
    human: doc.human.map((r) => rows(r, 9)), robot: doc.robot.map((r) => rows(r, 2)),
    // optional: the arm's joint angles per frame, which robot description they are for, its base
    joints: doc.robot_joint_positions || null, robotName: doc.robot_name || null, base: doc.robot_base_pose || null,
  };
}

function fromComad(doc, name) {
  if (!doc.Person_1 || !doc.Robot) throw new Error("not a CoMaD H-R data.json (needs Person_1 and Robot)");
  const step = RECORDED_HZ / RATE_HZ, human = [], robot = [];
  const n = Math.min(doc.Person_1.length, doc.Robot.length);
  for (let i = 0; i < n; i += step) {
    human.push(COMAD_HUMAN.map((j) => doc.Person_1[i][j]));
    robot.push(COMAD_ROBOT.map((j) => doc.Robot[i][j]));
  }
  return { name, title: `${name} (${human.length} frames at ${RATE_HZ} Hz)`, human, robot };
}

function setEpisode(episode) {
  if (episode.human.length < HISTORY) throw new Error(`the episode has ${episode.human.length} frames; ${HISTORY} needed`);
  state.episode = episode;
  state.bounds = bounds(episode);
  state.step = HISTORY - 1;
  state.generation += 1;
  status(`${episode.title}: ${episode.human.length} frames`);
  schedule(0);
}

// --- candidates ------------------------------------------------------------------------------------

const add = (p, d, s) => [p[0] + s * d[0], p[1] + s * d[1], p[2] + s * d[2]];
const armMode = (episode) => Boolean(episode.joints) && $("arm").checked;

function candidatesAt(episode, i) {
  // The recorded goal (where the robot really was 1 s later), holding still, and four goals around
  // the current position: toward the person, away, and to either side (horizontal plane).
  const T = episode.human.length, now = episode.robot[i], person = episode.human[i][0];
  let d = [person[0] - now[1][0], person[1] - now[1][1], 0];
  const norm = Math.hypot(d[0], d[1]) || 1;
  d = [d[0] / norm, d[1] / norm, 0];
  const side = [-d[1], d[0], 0];
  const shift = (dir, s) => now.map((p) => add(p, dir, s));
  const later = Math.min(T - 1, i + HORIZON);
  if (armMode(episode)) {  // the arm's joints are known: the recorded goal and holding still as joints
    return [
      { id: "recorded", joint_positions: episode.joints[later], draw: episode.robot[later] },
      { id: "hold", joint_positions: episode.joints[i], draw: now },
      { id: "toward", keypoints: shift(d, OFFSET_M) },
      { id: "away", keypoints: shift(d, -OFFSET_M) },
      { id: "left", keypoints: shift(side, OFFSET_M) },
      { id: "right", keypoints: shift(side, -OFFSET_M) },
    ];
  }
  return [
    { id: "recorded", keypoints: episode.robot[later] },
    { id: "hold", keypoints: now },
    { id: "toward", keypoints: shift(d, OFFSET_M) },
    { id: "away", keypoints: shift(d, -OFFSET_M) },
    { id: "left", keypoints: shift(side, OFFSET_M) },
    { id: "right", keypoints: shift(side, -OFFSET_M) },
  ];
}

// --- the service -----------------------------------------------------------------------------------

function counters() {
  $("request-count").textContent = state.requests;
  $("response-count").textContent = state.responses;
  canvas.dataset.requests = state.requests;
  canvas.dataset.responses = state.responses;
}

async function requestForecast(i, candidates) {
  const ep = state.episode;
  const body = {
    human_history: ep.human.slice(i - HISTORY + 1, i + 1),
    robot_history: { keypoints: ep.robot.slice(i - HISTORY + 1, i + 1) },
    candidates: candidates.map(({ draw, ...candidate }) => candidate),
  };
  if (armMode(ep)) {
    body.robot_history = { joint_positions: ep.joints.slice(i - HISTORY + 1, i + 1) };
    if (ep.base) body.robot_base_pose = ep.base;
    if (ep.robotName) body.robot = ep.robotName;
  }
  const model = $("model").value;
  if (model) body.model = model;
  for (let attempt = 1; ; attempt++) {
    state.requests += 1;
    counters();
    const started = performance.now();
    const response = await fetch("/v1/forecast", authorized({
      method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify(body),
    }));
    if (response.status === 401) throw unauthorized("/v1/forecast");
    const answer = await response.json().catch(() => ({}));
    if (response.ok) {
      state.responses += 1;
      counters();
      $("latency").textContent = (performance.now() - started).toFixed(1);
      return answer;
    }
    if (response.status === 503 && attempt < 5) {  // busy: wait as the server asks, then again
      const wait = answer.retry_after_ms ?? 1000 * Number(response.headers.get("Retry-After") || 0.1);
      await new Promise((r) => setTimeout(r, wait));
      continue;
    }
    throw new Error(`HTTP ${response.status}: ${answer.error || response.statusText}`);
  }
}

// --- the loop --------------------------------------------------------------------------------------

function schedule(delayMs) {
  clearTimeout(state.timer);
  state.timer = setTimeout(tick, delayMs);
}

async function tick(single = false) {
  if (!state.episode || state.busy || (!state.playing && !single)) return;
  state.busy = true;
  const generation = state.generation, i = state.step, started = performance.now();
  try {
    const candidates = candidatesAt(state.episode, i);
    const result = await requestForecast(i, candidates);
    if (generation === state.generation) {  // else the episode changed meanwhile: drop the answer
      draw(i, candidates, result);
      table(result);
      const filled = result.filled_points ? `, ${result.filled_points} lost marker points filled` : "";
      status(`${state.episode.title}: t = ${(i / RATE_HZ).toFixed(2)} s, model ${result.model} v${result.version}${filled}`);
      advance();
    }
  } catch (error) {
    status(String(error.message || error), true);
    state.playing = false;
    $("play").textContent = "Play";
  } finally {
    state.busy = false;
  }
  if (state.playing && !single) {
    const period = 1000 / RATE_HZ / Number($("speed").value);
    schedule(Math.max(0, period - (performance.now() - started)));
  }
}

function advance() {
  state.step += 1;
  if (state.step >= state.episode.human.length) {
    state.step = HISTORY - 1;
    if (!$("loop").checked) {
      state.playing = false;
      $("play").textContent = "Play";
    }
  }
}

// --- drawing ---------------------------------------------------------------------------------------

// The clearance a candidate is ranked by: the whole arm's where the server knows it, else the keypoints'.
const clearanceOf = (f) => f.arm_min_clearance_m ?? f.min_clearance_m;

function clearanceColour(c) {
  const f = Math.min(1, Math.max(0, (c - RED_M) / (GREEN_M - RED_M)));
  const [from, to, g] = f < 0.5 ? [RED, YELLOW, 2 * f] : [YELLOW, GREEN, 2 * f - 1];
  const rgb = from.map((v, k) => Math.round(v + (to[k] - v) * g));
  return `rgb(${rgb[0]},${rgb[1]},${rgb[2]})`;
}

function bounds(episode) {
  const lo = [Infinity, Infinity, Infinity], hi = [-Infinity, -Infinity, -Infinity];
  for (const frame of [...episode.human, ...episode.robot]) {
    for (const p of frame) {
      if (p[0] === 0 && p[1] === 0 && p[2] === 0) continue;  // untracked marker
      for (let k = 0; k < 3; k++) { lo[k] = Math.min(lo[k], p[k]); hi[k] = Math.max(hi[k], p[k]); }
    }
  }
  const pad = OFFSET_M + 0.2;
  return { lo: lo.map((v) => v - pad), hi: hi.map((v) => v + pad) };
}

function panel(k) {
  // The canvas holds the views side by side, each with the same metres-per-pixel scale.
  const margin = 34, width = canvas.width / VIEWS.length;
  const view = VIEWS[k], { lo, hi } = state.bounds;
  const w = width - 2 * margin, h = canvas.height - 2 * margin;
  const scale = Math.min(w / (hi[view.a] - lo[view.a]), h / (hi[view.b] - lo[view.b]));
  const ox = k * width + margin + (w - scale * (hi[view.a] - lo[view.a])) / 2;
  const oy = margin + h - (h - scale * (hi[view.b] - lo[view.b])) / 2;
  return {
    view, x0: k * width, width, scale,
    map: (p) => [ox + scale * (p[view.a] - lo[view.a]), oy - scale * (p[view.b] - lo[view.b])],
  };
}

function line(pv, points, style) {
  ctx.save();
  ctx.strokeStyle = style.color; ctx.lineWidth = style.width || 1; ctx.globalAlpha = style.alpha ?? 1;
  ctx.setLineDash(style.dash || []);
  ctx.beginPath();
  points.forEach((p, n) => { const [x, y] = pv.map(p); n ? ctx.lineTo(x, y) : ctx.moveTo(x, y); });
  ctx.stroke();
  ctx.restore();
  return 1;
}

function skeleton(pv, pose, style) {
  BONES.forEach(([a, b]) => line(pv, [pose[a], pose[b]], style));
}

// --- the arm: forward kinematics of its description's chain, in the world frame ----------------------

const matmul = (a, b) => {  // 4 x 4, row-major flat arrays
  const out = new Array(16).fill(0);
  for (let r = 0; r < 4; r++) for (let c = 0; c < 4; c++) for (let k = 0; k < 4; k++) out[4 * r + c] += a[4 * r + k] * b[4 * k + c];
  return out;
};
const apply = (m, p) => [0, 1, 2].map((r) => m[4 * r] * p[0] + m[4 * r + 1] * p[1] + m[4 * r + 2] * p[2] + m[4 * r + 3]);

function baseMatrix(base) {
  const [x, y, z, w] = base ? base.quaternion : [0, 0, 0, 1], n = Math.hypot(x, y, z, w) || 1;
  const [qx, qy, qz, qw] = [x / n, y / n, z / n, w / n], t = base ? base.position : [0, 0, 0];
  return [
    1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qw * qz), 2 * (qx * qz + qw * qy), t[0],
    2 * (qx * qy + qw * qz), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qw * qx), t[1],
    2 * (qx * qz - qw * qy), 2 * (qy * qz + qw * qx), 1 - 2 * (qx * qx + qy * qy), t[2],
    0, 0, 0, 1,
  ];
}

function armSegments(chain, q, base) {
  // Each joint: its parent's frame, then its constant placement, then a turn about z by its angle.
  const frames = [baseMatrix(base)];
  chain.parents.forEach((parent, j) => {
    const c = Math.cos(q[j]), s = Math.sin(q[j]);
    const turn = [c, -s, 0, 0, s, c, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1];
    frames.push(matmul(matmul(frames[parent], chain.placements[j]), turn));
  });
  return chain.capsules.map((cap) => ({
    link: cap.link, radius: cap.radius_m, ends: [apply(frames[cap.joint], cap.from), apply(frames[cap.joint], cap.to)],
  }));
}

function drawArm(pv, segments, style) {
  let drawn = 0;
  for (const seg of segments) {
    drawn += line(pv, seg.ends, { ...style, width: Math.max(2, 2 * seg.radius * pv.scale * (style.thickness ?? 1)) });
  }
  return drawn;
}

function draw(i, candidates, result) {
  const ep = state.episode, T = ep.human.length;
  const goals = Object.fromEntries(candidates.map((c) => [c.id, c.keypoints || c.draw]));
  const chain = armMode(ep) && (state.robots[result.robot || ep.robotName] || {}).chain;
  const arm = chain ? armSegments(chain, ep.joints[i], ep.base) : null;
  const armGoals = chain ? Object.fromEntries(candidates.filter((c) => c.joint_positions)
    .map((c) => [c.id, armSegments(chain, c.joint_positions, ep.base)])) : {};
  let links = 0;
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  let forecastsDrawn = 0, polylines = 0;
  VIEWS.forEach((_, k) => {
    const pv = panel(k);
    ctx.fillStyle = "#333"; ctx.font = "13px system-ui, sans-serif";
    ctx.fillText(pv.view.name, pv.x0 + 12, 18);
    ctx.strokeStyle = "#ddd"; ctx.strokeRect(pv.x0 + 4, 26, pv.width - 8, canvas.height - 30);
    ctx.save();  // a wild forecast stays inside its own view
    ctx.beginPath(); ctx.rect(pv.x0 + 4, 26, pv.width - 8, canvas.height - 30); ctx.clip();
    const history = ep.human.slice(i - HISTORY + 1, i + 1), robot = ep.robot.slice(i - HISTORY + 1, i + 1);
    skeleton(pv, history[0], { color: "#999", alpha: 0.35 });
    skeleton(pv, history[7], { color: "#999", alpha: 0.6 });
    HANDS.forEach((j) => line(pv, history.map((f) => f[j]), { color: "#999", width: 1 }));
    if (i + HORIZON < T) skeleton(pv, ep.human[i + HORIZON], { color: "#777", width: 1.5, dash: [5, 4] });
    if (arm) links += drawArm(pv, arm, { color: "#8fa8c8", alpha: 0.55, thickness: 0.5 });
    for (const forecast of result.forecasts) {
      const colour = clearanceColour(clearanceOf(forecast));
      if (armGoals[forecast.id]) drawArm(pv, armGoals[forecast.id], { color: colour, alpha: 0.35, thickness: 0.3 });
      const future = forecast.human_future;
      skeleton(pv, future[future.length - 1], { color: colour, width: 2, alpha: 0.9 });
      HANDS.forEach((j) => { polylines += line(pv, [history[HISTORY - 1][j], ...future.map((f) => f[j])], { color: colour, width: 1.5 }); });
      const goal = goals[forecast.id];
      if (goal) {
        line(pv, [robot[HISTORY - 1][1], goal[1]], { color: colour, dash: [2, 3] });
        line(pv, goal, { color: colour, width: 5 });
        const [x, y] = pv.map(goal[1]);
        ctx.fillStyle = "#333"; ctx.font = "11px system-ui, sans-serif"; ctx.fillText(forecast.id, x + 5, y - 5);
      }
      if (k === 0) forecastsDrawn += 1;
    }
    line(pv, robot.map((f) => f[1]), { color: "#1f77b4", width: 1.5 });
    line(pv, robot[HISTORY - 1], { color: "#1f77b4", width: 6 });
    skeleton(pv, history[HISTORY - 1], { color: "#222", width: 2.5 });
    ctx.restore();
  });
  canvas.dataset.drawnForecasts = forecastsDrawn;
  canvas.dataset.drawnLinks = links;
  canvas.dataset.drawnPolylines = polylines;
  canvas.dataset.step = i;
  canvas.dataset.model = result.model;
  $("step-count").textContent = i;
}

function table(result) {
  const byId = Object.fromEntries(result.forecasts.map((f) => [f.id, f]));
  const body = document.querySelector("#candidates tbody");
  body.replaceChildren(...result.ranking.map((id, n) => {
    const f = byId[id], tr = document.createElement("tr");
    const arm = f.arm_min_clearance_m == null ? "<td>-</td><td>-</td>"
      : `<td>${f.arm_min_clearance_m.toFixed(3)}</td><td>${f.arm_closest_link}</td>`;
    tr.innerHTML = `<td>${n + 1}</td><td><span class="swatch" style="background:${clearanceColour(clearanceOf(f))}"></span>${id}</td>` +
      `<td>${f.min_clearance_m.toFixed(3)}</td><td>${f.min_clearance_time_s.toFixed(2)}</td>` + arm;
    return tr;
  }));
}

function status(text, error = false) {
  const el = $("status");
  el.textContent = text;
  el.classList.toggle("error", error);
}

// --- setup -----------------------------------------------------------------------------------------

async function getJSON(url) {
  const response = await fetch(url, authorized());
  if (response.status === 401) throw unauthorized(url);
  if (!response.ok) throw new Error(`${url}: HTTP ${response.status}`);
  return response.json();
}

async function loadModels() {
  const select = $("model");
  try {
    const listing = await getJSON("/v1/models");
    for (const m of listing.models) select.add(new Option(m.name, m.name));
    select.value = params.get("model") || listing.default_model || select.options[0]?.value || "";
  } catch (error) {
    if (!select.options.length) select.add(new Option("(server default)", ""));
  }
}

async function loadRobots() {
  try {
    const listing = await getJSON("/v1/robots");
    state.robots = Object.fromEntries(listing.robots.map((r) => [r.name, r]));
  } catch (error) {
    state.robots = {};  // the arm is then not drawn; the forecasts still are
  }
}

async function loadExamples() {
  const select = $("episode");
  const listing = await getJSON("/ui/examples/");
  for (const e of listing.examples) select.add(new Option(e.name, e.url));
  if (listing.examples.length) setEpisode(fromCompact(await getJSON(select.value)));
  else status("no example episodes: upload a CoMaD data.json");
}

function wire() {
  $("play").addEventListener("click", () => {
    state.playing = !state.playing;
    $("play").textContent = state.playing ? "Pause" : "Play";
    if (state.playing) schedule(0);
  });
  $("step").addEventListener("click", () => { state.playing = false; $("play").textContent = "Play"; tick(true); });
  $("episode").addEventListener("change", async (e) => setEpisode(fromCompact(await getJSON(e.target.value))));
  $("model").addEventListener("change", () => schedule(0));
  $("arm").checked = params.get("arm") === "1";
  $("arm").addEventListener("change", () => schedule(0));
  $("upload").addEventListener("change", (e) => {
    const file = e.target.files[0];
    if (!file) return;
    const reader = new FileReader();
    reader.onload = () => {
      try {
        const doc = JSON.parse(reader.result);
        setEpisode(doc.Person_1 ? fromComad(doc, file.name) : fromCompact(doc));
      } catch (error) {
        status(`${file.name}: ${error.message}`, true);
      }
    };
    reader.readAsText(file);
  });
  $("token").value = sessionStorage.getItem(TOKEN_KEY) || "";
  $("token").addEventListener("change", (e) => {
    const token = e.target.value.trim();
    if (token) sessionStorage.setItem(TOKEN_KEY, token);
    else sessionStorage.removeItem(TOKEN_KEY);
    status("token set");
    state.playing = true;
    $("play").textContent = "Pause";
    start();
  });
  if (params.get("speed")) $("speed").value = params.get("speed");
  $("play").textContent = state.playing ? "Pause" : "Play";
}

function start() {
  $("model").replaceChildren();
  $("episode").replaceChildren();
  return loadModels().then(loadRobots).then(loadExamples).then(() => schedule(0))
    .catch((error) => status(String(error.message || error), true));
}

wire();
start();
