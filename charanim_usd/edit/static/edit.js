// charanim edit: the page. Talks only to the server it came from (relative URLs under /s/TOKEN/).
// 2D view: the drawing, the contour C, the deformed mesh (front-facing triangles, wireframe), the
// silhouette points S, the turned-over triangles and the IoU problem cells, the pairs as handles.
// 3D view: the full fit of the current pairs, textured by projecting the drawing, refreshed on release.
import * as THREE from "three";
import { OrbitControls } from "./vendor/three/OrbitControls.js";

const $ = (id) => document.getElementById(id);
const stats = { fitVersion: null, marks: {}, phases: [], latencies: [], dropped: 0, readyAt: null, solves: [], refits: 0, errors: [] };
window.editStats = stats;

// ------------------------------------------------------------------------------------ transport
function unpack(buffer) {
  const view = new DataView(buffer);
  const len = view.getUint32(0, true);
  const header = JSON.parse(new TextDecoder().decode(new Uint8Array(buffer, 4, len)));
  const base = 4 + len;
  const arrays = {};
  for (const [name, spec] of Object.entries(header.arrays)) {
    const count = spec.shape.reduce((a, b) => a * b, 1);
    const Type = { f4: Float32Array, u4: Uint32Array, u1: Uint8Array }[spec.dtype];
    arrays[name] = new Type(buffer, base + spec.offset, count);
  }
  return { meta: header.meta, arrays };
}

let tab = null;
function request(name, body = {}) {
  const payload = name === "claim" ? {} : { tab, ...body };
  return fetch(`api/${name}`, {
    method: "POST",
    headers: { "Content-Type": "application/json" },
    body: JSON.stringify(payload),
  });
}

async function post(name, body = {}, binary = true) {
  return answer(await request(name, body), binary);
}

// the early request boot.js made for `name`, when it made one and it answered, else a new one
async function early(name, body = {}, binary = true) {
  const made = window.editEarly && window.editEarly[name];
  window.editEarly && (window.editEarly[name] = null); // each is taken once
  const res = made ? await made.catch(() => null) : null;
  return answer(res || (await request(name, body)), binary);
}

async function answer(res, binary) {
  if (!res.ok) {
    let msg = `${res.status}`;
    try { msg = (await res.json()).error; } catch (e) { /* not JSON */ }
    const err = new Error(msg);
    err.status = res.status;
    throw err;
  }
  return binary ? unpack(await res.arrayBuffer()) : res.json();
}

// the drag channel: slides over one WebSocket (api/live), one at a time; HTTP until it is open
let live = null, liveWaiting = null, liveSeq = 0, httpOnly = false;
function openLive() {
  const url = new URL("api/live", location.href);
  url.protocol = "ws:";
  const ws = new WebSocket(url);
  ws.binaryType = "arraybuffer";
  ws.onopen = () => { live = ws; stats.live = true; };
  ws.onclose = () => {
    if (live === ws) live = null;
    stats.live = false;
    if (liveWaiting) { liveWaiting.reject(new Error("the live channel closed")); liveWaiting = null; }
  };
  ws.onmessage = (ev) => {
    const waiting = liveWaiting;
    liveWaiting = null;
    if (!waiting) return;
    if (typeof ev.data === "string") {
      const e = JSON.parse(ev.data), err = new Error(e.error);
      err.status = e.status;
      waiting.reject(err);
    } else waiting.resolve(unpack(ev.data));
  };
}

function slideRequest(body) {
  if (httpOnly || !live || live.readyState !== WebSocket.OPEN || liveWaiting) return post("slide", body);
  return new Promise((resolve, reject) => {
    liveWaiting = { resolve, reject };
    live.send(JSON.stringify({ tab, ...body, seq: ++liveSeq }));
  });
}

function say(text, bad = false) {
  $("status").textContent = text;
  $("status").style.color = bad ? "#f77" : "#9c9";
  if (bad) stats.errors.push(text);
}

// ------------------------------------------------------------------------------------ state
let scene = null;           // the /api/scene answer
let pairs = [];             // [{silhouette, contour, source, name}]
let version = 0;
let selected = -1;
let addMode = false;
let xyPx = null;            // Float32Array (N*2) of the last live solve

// ------------------------------------------------------------------------------------ 2D view
const c2d = $("c2d");
const r2d = new THREE.WebGLRenderer({ canvas: c2d, antialias: false });
r2d.setClearColor(0xffffff);
const s2d = new THREE.Scene();
let cam2d = null;
let meshPos = null, meshGeom = null, foldGeom = null, silGeom = null, handleGeom = null, probTex = null;

function layout2d() {
  const W = scene.meta.width, H = scene.meta.height;
  const box = $("view2d").getBoundingClientRect();
  const k = Math.min((box.width - 8) / W, (box.height - 8) / H);
  const w = Math.max(64, Math.floor(W * k)), h = Math.max(64, Math.floor(H * k));
  r2d.setSize(w, h, true);
  render2d();
}

function build2d() {
  const W = scene.meta.width, H = scene.meta.height, a = scene.arrays;
  cam2d = new THREE.OrthographicCamera(0, W, 0, H, -10, 10); // pixels, y down
  const tex = new THREE.TextureLoader().load("api/image", () => render2d());
  tex.colorSpace = THREE.SRGBColorSpace;
  tex.generateMipmaps = false; // a software GL makes mipmaps on the CPU; the view never minifies much
  tex.minFilter = THREE.LinearFilter;
  const quad = new THREE.BufferGeometry();
  quad.setAttribute("position", new THREE.Float32BufferAttribute([0, 0, -1, W, 0, -1, W, H, -1, 0, H, -1], 3));
  quad.setAttribute("uv", new THREE.Float32BufferAttribute([0, 1, 1, 1, 1, 0, 0, 0], 2));
  quad.setIndex([0, 1, 2, 0, 2, 3]);
  s2d.add(new THREE.Mesh(quad, new THREE.MeshBasicMaterial({ map: tex, side: THREE.DoubleSide, transparent: true })));

  const [gw, gh] = scene.meta.grid, cell = scene.meta.cell;
  probTex = new THREE.DataTexture(new Uint8Array(gw * gh * 4), gw, gh);
  probTex.magFilter = THREE.NearestFilter;
  const pq = new THREE.BufferGeometry();
  pq.setAttribute("position", new THREE.Float32BufferAttribute(
    [0, 0, -0.5, gw * cell, 0, -0.5, gw * cell, gh * cell, -0.5, 0, gh * cell, -0.5], 3));
  pq.setAttribute("uv", new THREE.Float32BufferAttribute([0, 0, 1, 0, 1, 1, 0, 1], 2));
  pq.setIndex([0, 1, 2, 0, 2, 3]);
  s2d.add(new THREE.Mesh(pq, new THREE.MeshBasicMaterial({ map: probTex, transparent: true, side: THREE.DoubleSide })));

  const n = a.rest.length / 2;
  meshPos = new THREE.BufferAttribute(new Float32Array(n * 3), 3);
  meshPos.setUsage(THREE.DynamicDrawUsage);
  setPositions(a.rest);
  meshGeom = new THREE.BufferGeometry();
  meshGeom.setAttribute("position", meshPos);
  meshGeom.setIndex(new THREE.BufferAttribute(a.frontFaces, 1));
  s2d.add(new THREE.Mesh(meshGeom, new THREE.MeshBasicMaterial({
    color: 0x2255aa, wireframe: true, transparent: true, opacity: 0.35 })));
  foldGeom = new THREE.BufferGeometry();
  foldGeom.setAttribute("position", meshPos);
  foldGeom.setIndex(new THREE.BufferAttribute(new Uint32Array(0), 1));
  s2d.add(new THREE.Mesh(foldGeom, new THREE.MeshBasicMaterial({ color: 0xff2020, side: THREE.DoubleSide })));

  const cpts = [];
  for (let i = 0; i < a.contour.length; i += 2) cpts.push(a.contour[i], a.contour[i + 1], 0.5);
  const cg = new THREE.BufferGeometry();
  cg.setAttribute("position", new THREE.Float32BufferAttribute(cpts, 3));
  s2d.add(new THREE.LineLoop(cg, new THREE.LineBasicMaterial({ color: 0xff7a1a })));

  silGeom = new THREE.BufferGeometry();
  silGeom.setAttribute("position", new THREE.BufferAttribute(new Float32Array(a.loop.length * 3), 3));
  s2d.add(new THREE.Points(silGeom, new THREE.PointsMaterial({ color: 0x1a66ff, size: 3, sizeAttenuation: false })));
  handleGeom = new THREE.BufferGeometry();
  handleGeom.setAttribute("position", new THREE.BufferAttribute(new Float32Array(0), 3));
  handleGeom.setAttribute("color", new THREE.BufferAttribute(new Float32Array(0), 3));
  s2d.add(new THREE.Points(handleGeom, new THREE.PointsMaterial({ size: 11, vertexColors: true, sizeAttenuation: false })));
}

function setPositions(px) {
  const p = meshPos.array;
  for (let i = 0, j = 0; i < px.length; i += 2, j += 3) { p[j] = px[i]; p[j + 1] = px[i + 1]; p[j + 2] = 0; }
  meshPos.needsUpdate = true;
  xyPx = px;
}

function render2d() { if (cam2d) r2d.render(s2d, cam2d); }

// contour point at arc-length parameter u (pixels)
function contourAt(u) {
  const c = scene.arrays.contour, cu = scene.arrays.contourU, K = cu.length;
  let lo = 0, hi = K - 1;
  while (lo < hi) { const mid = (lo + hi + 1) >> 1; if (cu[mid] <= u) lo = mid; else hi = mid - 1; }
  const i = lo, j = (i + 1) % K;
  const u1 = j === 0 ? 1.0 : cu[j];
  const t = u1 > cu[i] ? (u - cu[i]) / (u1 - cu[i]) : 0;
  return [c[2 * i] + t * (c[2 * j] - c[2 * i]), c[2 * i + 1] + t * (c[2 * j + 1] - c[2 * i + 1])];
}

// nearest contour parameter to a pixel position
function nearestU(x, y) {
  const c = scene.arrays.contour, cu = scene.arrays.contourU, K = cu.length;
  let best = Infinity, bu = 0;
  for (let i = 0; i < K; i++) {
    const j = (i + 1) % K;
    const ax = c[2 * i], ay = c[2 * i + 1], dx = c[2 * j] - ax, dy = c[2 * j + 1] - ay;
    const L = dx * dx + dy * dy;
    const t = L > 0 ? Math.max(0, Math.min(1, ((x - ax) * dx + (y - ay) * dy) / L)) : 0;
    const ex = ax + t * dx - x, ey = ay + t * dy - y, d = ex * ex + ey * ey;
    if (d < best) { best = d; const u1 = j === 0 ? 1.0 : cu[j]; bu = cu[i] + t * (u1 - cu[i]); }
  }
  return bu % 1.0;
}

function drawHandles() {
  const m = pairs.length;
  const pos = new Float32Array(m * 3), col = new Float32Array(m * 3);
  pairs.forEach((p, k) => {
    const [x, y] = contourAt(p.contour);
    pos.set([x, y, 0.8], 3 * k);
    const c = k === selected ? [1, 1, 0] : p.source === "user" ? [0.1, 0.85, 0.3] : [0.95, 0.25, 0.85];
    col.set(c, 3 * k);
  });
  handleGeom.setAttribute("position", new THREE.BufferAttribute(pos, 3));
  handleGeom.setAttribute("color", new THREE.BufferAttribute(col, 3));
  const loop = scene.arrays.loop, sp = silGeom.attributes.position.array;
  if (xyPx) for (let i = 0; i < loop.length; i++) sp.set([xyPx[2 * loop[i]], xyPx[2 * loop[i] + 1], 0.6], 3 * i);
  silGeom.attributes.position.needsUpdate = true;
  const list = $("pairs");
  list.replaceChildren(...pairs.map((p, k) => {
    const li = document.createElement("li");
    li.textContent = `${p.name || "pair"}: S ${p.silhouette}, C ${p.contour.toFixed(4)} (${p.source})`;
    if (k === selected) li.className = "sel";
    return li;
  }));
  $("undo").disabled = !scene.meta.canUndo;
  $("redo").disabled = !scene.meta.canRedo;
  $("remove").disabled = selected < 0 || pairs.length < 2;
}

// screen position (client px) of contour parameter u, and of handle k: for scripts and tests
function handleClient(k) { return clientAt(pairs[k].contour); }
function clientAt(u) {
  const [x, y] = contourAt(u);
  const r = c2d.getBoundingClientRect();
  return [r.left + (x / scene.meta.width) * r.width, r.top + (y / scene.meta.height) * r.height];
}

function toPixel(ev) {
  const r = c2d.getBoundingClientRect();
  return [((ev.clientX - r.left) / r.width) * scene.meta.width, ((ev.clientY - r.top) / r.height) * scene.meta.height];
}

function applyState(meta) {
  version = meta.version;
  pairs = meta.pairs;
  scene.meta.canUndo = meta.canUndo;
  scene.meta.canRedo = meta.canRedo;
  if (selected >= pairs.length) selected = -1;
}

function applyLive(res) {
  applyState(res.meta);
  setPositions(res.arrays.xy);
  foldGeom.setIndex(new THREE.BufferAttribute(res.arrays.folded, 1));
  $("liveFolds").textContent = res.meta.folds;
  $("solveMs").textContent = `${res.meta.solveMs.toFixed(1)} ms`;
  stats.solves.push(res.meta.solveMs);
  drawHandles();
}

// ------------------------------------------------------------------------------------ drags
let drag = null;      // {pair, id, lo, hi}
let dragCount = 0;
let inFlight = false;
let pending = null;   // {u, t0}

const mod1 = (v) => ((v % 1) + 1) % 1;

// keep pair k strictly between its neighbours on C (the pairs must stay in cyclic order)
function clampU(k, u) {
  const m = pairs.length;
  if (m < 2) return u;
  const lo = pairs[(k - 1 + m) % m].contour, hi = pairs[(k + 1) % m].contour;
  const span = mod1(hi - lo) || 1;
  const eps = Math.min(1e-4, span / 4);
  let d = mod1(u - lo);
  if (d > span) d = d - span < 1 - d ? span - eps : eps; // outside the arc: the nearer end
  return mod1(lo + Math.max(eps, Math.min(span - eps, d)));
}

async function sendSlide() {
  if (inFlight || !pending || !drag) return;
  const { u, t0 } = pending;
  pending = null;
  inFlight = true;
  try {
    const tSend = performance.now();
    const res = await slideRequest({ pair: drag.pair, u, drag: drag.id });
    const t1 = performance.now();
    applyLive(res);
    const tApply = performance.now();
    render2d();
    const tRender = performance.now();
    r2d.getContext().finish(); // the mesh is drawn: the latency includes the GPU's work
    const t2 = performance.now();
    stats.latencies.push(t2 - t0);
    stats.phases.push({
      ws: res.meta.seq !== undefined ? 1 : 0,
      wait: tSend - t0, request: t1 - tSend, server: res.meta.serverMs, solve: res.meta.solveMs,
      apply: tApply - t1, render: tRender - tApply, finish: t2 - tRender,
    });
    // the figures (coarse IoU, problem cells) follow the drag at most every FIGURES_EVERY ms, so that
    // their request seldom runs beside a slide's on the server (and all of them on release)
    if (t2 - lastFigures > FIGURES_EVERY) requestFigures();
  } catch (e) {
    say(e.message, true);
  } finally {
    inFlight = false;
    if (pending) sendSlide();
  }
}

c2d.addEventListener("pointerdown", async (ev) => {
  if (!scene || !tab) return;
  const [x, y] = toPixel(ev);
  if (addMode) {
    addMode = false;
    $("add").classList.remove("on");
    try { applyLive(await post("add", { u: nearestU(x, y) })); render2d(); requestRefit(); } catch (e) { say(e.message, true); }
    return;
  }
  const scale = c2d.getBoundingClientRect().width / scene.meta.width;
  let best = -1, bd = 14 / scale;
  pairs.forEach((p, k) => {
    const [hx, hy] = contourAt(p.contour);
    const d = Math.hypot(hx - x, hy - y);
    if (d < bd) { bd = d; best = k; }
  });
  selected = best;
  drawHandles();
  render2d();
  if (best >= 0) {
    drag = { pair: best, id: ++dragCount };
    c2d.setPointerCapture(ev.pointerId);
  }
});

c2d.addEventListener("pointermove", (ev) => {
  if (!drag) return;
  const t0 = performance.now();
  const [x, y] = toPixel(ev);
  const u = clampU(drag.pair, nearestU(x, y));
  if (pending) stats.dropped += 1;
  pending = { u, t0 };
  sendSlide();
});

function endDrag() {
  if (!drag) return;
  const wait = () => (inFlight || pending ? setTimeout(wait, 5) : ((drag = null), requestFigures(), requestRefit()));
  wait();
}
c2d.addEventListener("pointerup", endDrag);
c2d.addEventListener("pointercancel", endDrag);

// ------------------------------------------------------------------------------------ figures
const FIGURES_EVERY = 300;
let figBusy = false, figAgain = false, lastFigures = 0;
async function requestFigures() {
  if (figBusy) { figAgain = true; return; }
  figBusy = true;
  lastFigures = performance.now();
  try {
    const res = await post("figures");
    const iou = res.meta.iou;
    $("liveIou").textContent = iou.toFixed(4);
    $("liveIou").className = iou >= 0.95 ? "good" : "bad";
    $("liveFolds").className = res.meta.folds ? "bad" : "good";
    const g = res.arrays.problems, img = probTex.image.data;
    for (let i = 0; i < g.length; i++) {
      const v = g[i];
      img.set(v === 1 ? [255, 40, 40, 110] : v === 2 ? [40, 110, 255, 110] : [0, 0, 0, 0], 4 * i);
    }
    probTex.needsUpdate = true;
    render2d();
  } catch (e) {
    say(e.message, true);
  } finally {
    figBusy = false;
    if (figAgain) { figAgain = false; requestFigures(); }
  }
}

// ------------------------------------------------------------------------------------ 3D view
const c3d = $("c3d");
const s3d = new THREE.Scene();
const cam3d = new THREE.PerspectiveCamera(35, 1, 1, 100000);
let r3d = null, orbit = null; // made with the first fit: the 2D view is usable before

function init3d() {
  r3d = new THREE.WebGLRenderer({ canvas: c3d, antialias: false });
  r3d.setClearColor(0x333333);
  orbit = new OrbitControls(cam3d, c3d);
  orbit.addEventListener("change", () => r3d.render(s3d, cam3d));
  layout3d();
}
let fitMesh = null, fitFolds = null, tex3d = null;

function layout3d() {
  if (!r3d) return;
  const r = $("view3d").getBoundingClientRect();
  r3d.setSize(Math.max(64, r.width), Math.max(64, r.height), false);
  cam3d.aspect = Math.max(64, r.width) / Math.max(64, r.height);
  cam3d.updateProjectionMatrix();
  r3d.render(s3d, cam3d);
}

function show3d(res) {
  const W = scene.meta.width, H = scene.meta.height, p = res.arrays.points, n = p.length / 3;
  const pos = new Float32Array(n * 3), uv = new Float32Array(n * 2);
  for (let i = 0; i < n; i++) {
    pos[3 * i] = p[3 * i] - W / 2; pos[3 * i + 1] = H / 2 - p[3 * i + 1]; pos[3 * i + 2] = p[3 * i + 2];
    uv[2 * i] = p[3 * i] / W; uv[2 * i + 1] = 1 - p[3 * i + 1] / H;
  }
  if (!fitMesh) {
    init3d();
    tex3d = new THREE.TextureLoader().load("api/image", () => r3d.render(s3d, cam3d));
    tex3d.colorSpace = THREE.SRGBColorSpace;
    tex3d.generateMipmaps = false;
    tex3d.minFilter = THREE.LinearFilter;
    const g = new THREE.BufferGeometry();
    g.setIndex(new THREE.BufferAttribute(scene.arrays.faces, 1));
    fitMesh = new THREE.Mesh(g, new THREE.MeshBasicMaterial({ map: tex3d, side: THREE.DoubleSide }));
    s3d.add(fitMesh);
    const fg = new THREE.BufferGeometry();
    fitFolds = new THREE.Mesh(fg, new THREE.MeshBasicMaterial({ color: 0xff2020, side: THREE.DoubleSide }));
    s3d.add(fitFolds);
    // a three-quarter view, so that the depth shows; drag in the view to orbit
    cam3d.position.set(H * 0.8, H * 0.1, H * 1.7);
    orbit.target.set(0, 0, 0);
    orbit.update();
  }
  fitMesh.geometry.setAttribute("position", new THREE.BufferAttribute(pos, 3));
  fitMesh.geometry.setAttribute("uv", new THREE.BufferAttribute(uv, 2));
  fitMesh.geometry.computeBoundingSphere();
  fitFolds.geometry.setAttribute("position", fitMesh.geometry.attributes.position);
  fitFolds.geometry.setIndex(new THREE.BufferAttribute(res.arrays.folded, 1));
  r3d.render(s3d, cam3d);
  const iou = res.meta.iou, folds = res.meta.folds;
  $("fitIou").textContent = iou.toFixed(4);
  $("fitIou").className = iou >= 0.95 ? "good" : "bad";
  $("fitFolds").textContent = folds;
  $("fitFolds").className = folds ? "bad" : "good";
  showGate(res.meta);
}

// the quality gate's verdict and figures of the fit (see edit/figures.py:gate_figures)
function showGate(meta) {
  const box = $("gate");
  if (!meta.verdict) { box.textContent = ""; return; }
  const head = document.createElement("p");
  head.textContent = `quality gate: ${meta.verdict}${meta.worst ? ` (worst: ${meta.worst})` : ""}`;
  head.className = meta.verdict === "pass" ? "good" : "bad";
  const rows = Object.entries(meta.gate).map(([name, f]) => {
    const tr = document.createElement("tr");
    const value = typeof f.value === "number" ? f.value.toPrecision(4) : String(f.value);
    for (const text of [name, value, f.level]) {
      const td = document.createElement("td");
      td.textContent = text;
      tr.appendChild(td);
    }
    if (f.level && f.level !== "pass") tr.className = "bad";
    return tr;
  });
  const table = document.createElement("table");
  table.append(...rows);
  box.replaceChildren(head, table);
}

let refitBusy = false, refitAgain = false;
async function requestRefit() {
  if (refitBusy) { refitAgain = true; return; }
  refitBusy = true;
  say("fitting...");
  try {
    const res = await post("refit");
    if (res.meta.version !== version) {
      refitAgain = true; // edited meanwhile: fit the current pairs
    } else {
      show3d(res);
      if (!drag) {
        // the 2D view shows what Save writes: the fit's mesh, after its fold repair
        const p = res.arrays.points, xy = new Float32Array((p.length / 3) * 2);
        for (let i = 0, j = 0; i < p.length; i += 3, j += 2) { xy[j] = p[i]; xy[j + 1] = p[i + 1]; }
        setPositions(xy);
        foldGeom.setIndex(new THREE.BufferAttribute(res.arrays.folded, 1));
        drawHandles();
        render2d();
        stats.fitVersion = res.meta.version;
      }
      stats.refits += 1;
      say(`fit of edit ${res.meta.version}`);
    }
  } catch (e) {
    say(e.message, true);
  } finally {
    refitBusy = false;
    if (refitAgain) { refitAgain = false; requestRefit(); }
  }
}

// ------------------------------------------------------------------------------------ buttons
async function edit(name, body = {}) {
  try { applyLive(await post(name, body)); render2d(); requestFigures(); requestRefit(); }
  catch (e) { say(e.message, true); }
}
$("undo").onclick = () => edit("undo");
$("redo").onclick = () => edit("redo");
$("remove").onclick = () => { if (selected >= 0) { const k = selected; selected = -1; edit("remove", { pair: k }); } };
$("add").onclick = () => { addMode = !addMode; $("add").classList.toggle("on", addMode); };
$("save").onclick = async () => {
  say("saving...");
  try {
    const res = await post("save", {}, false);
    say(`saved ${res.path} (IoU ${res.iou.toFixed(4)}, ${res.folds} folds)`);
    stats.saved = res.path;
  } catch (e) { say(e.message, true); }
};
document.addEventListener("keydown", (ev) => {
  const key = ev.key.toLowerCase();
  if ((ev.ctrlKey || ev.metaKey) && key === "z") { ev.preventDefault(); edit(ev.shiftKey ? "redo" : "undo"); }
  else if ((ev.ctrlKey || ev.metaKey) && key === "y") { ev.preventDefault(); edit("redo"); }
  else if ((key === "delete" || key === "backspace") && selected >= 0) $("remove").onclick();
});
window.addEventListener("resize", () => { layout2d(); layout3d(); });
window.addEventListener("pagehide", () => {
  if (tab) fetch("api/release", { method: "POST", keepalive: true, headers: { "Content-Type": "application/json" }, body: JSON.stringify({ tab }) });
});

// ------------------------------------------------------------------------------------ start
// the first live solve, of the pairs as they are
async function firstSolve() {
  const res = await early("solve");
  mark("solved");
  applyLive(res);
  render2d();
  r2d.getContext().finish();
  stats.readyAt = performance.now();
  say("ready");
  requestFigures();
  requestRefit();
  setInterval(() => requestFigures(), 10000); // keeps this tab's hold on the session
}

window.editApp = {
  handleClient, clientAt, get pairs() { return pairs; }, get version() { return version; },
  get width() { return scene.meta.width; }, get height() { return scene.meta.height; },
  get positions() { return xyPx; }, nearestU, contourAt, stats,
  set httpOnly(v) { httpOnly = !!v; }, // drag over HTTP posts instead of the WebSocket (to compare them)
};

const mark = (name) => (stats.marks[name] = performance.now());
mark("script");

async function boot() {
  try {
    tab = (await early("claim", {}, false)).tab;
  } catch (e) {
    $("banner").hidden = false;
    $("banner").textContent = e.status === 409 ? `This session is open in another tab: ${e.message}` : e.message;
    say("not editing", true);
    document.querySelectorAll("header button").forEach((b) => (b.disabled = true));
    window.editApp.blocked = true;
    return;
  }
  mark("claimed");
  openLive();
  const made = window.editEarly && window.editEarly.scene;
  const res = (made && (await made.catch(() => null))) || (await fetch("api/scene"));
  scene = unpack(await res.arrayBuffer());
  mark("scene");
  applyState(scene.meta);
  $("stage").textContent = `${scene.meta.stage}: Save writes ${scene.meta.saveTo}`;
  build2d();
  mark("built");
  layout2d();
  mark("laid");
  layout3d();
  drawHandles();
  mark("drawn");
  say("preparing the live solver...");
  await firstSolve();
}
boot();
