// ferhal view: the live page. Everything comes over one Server-Sent Events stream (/events);
// each event carries the newest state of one item (a camera, the model, a robot, the nodes...).
"use strict";

const CATEGORIES = ["neutral", "happy", "sad", "surprise", "fear", "disgust", "anger", "contempt"];
// one colour per category for the timeline (the Pepper palette of docs/HARDWARE.md, neutral grey)
const CAT_COLOUR = {neutral: "#bbbbbb", happy: "#00ff00", sad: "#3060ff", surprise: "#ff8000",
                    fear: "#ffff00", disgust: "#ff00ff", anger: "#ff0000", contempt: "#00ffff"};
const SVGNS = "http://www.w3.org/2000/svg";

// what tests and bench/view.py read: DOM update latencies ({robot, ms}: shown_at -> DOM) and counters
const ferhalView = window.ferhalView = {latencies: [], updates: 0, frames: 0, events: 0, allowCommands: false};

const models = {};   // name -> latest model item
const cameras = {};  // name -> latest frame item (without the image)

function el(tag, attrs, parent, ns) {
  const e = ns ? document.createElementNS(SVGNS, tag) : document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) {
    if (k === "text") e.textContent = v; else e.setAttribute(k, v);
  }
  if (parent) parent.appendChild(e);
  return e;
}
const svg = (tag, attrs, parent) => el(tag, attrs, parent, true);

function clearEmpty(container) {
  const p = container.querySelector(".empty");
  if (p) p.remove();
}

// ---------------------------------------------------------------- cameras and the face box

function cameraCard(name) {
  let card = document.getElementById("camera-" + name);
  if (card) return card;
  const box = document.getElementById("cameras");
  clearEmpty(box);
  card = el("div", {id: "camera-" + name, class: "card camera", "data-camera": name}, box);
  el("h3", {text: "camera " + name}, card);
  el("img", {alt: "camera " + name}, card);
  const ov = svg("svg", {class: "overlay", viewBox: "0 0 1 1", preserveAspectRatio: "none"}, card);
  svg("rect", {class: "face-box", visibility: "hidden", "vector-effect": "non-scaling-stroke"}, ov);
  el("div", {class: "label", text: "no expression yet"}, card);
  return card;
}

function onFrame(f) {
  const card = cameraCard(f.camera);
  const img = card.querySelector("img");
  if (f.image) img.src = f.image;
  img.dataset.seq = f.seq;
  card.dataset.width = f.width;
  card.dataset.height = f.height;
  cameras[f.camera] = {width: f.width, height: f.height, seq: f.seq};
  const ov = card.querySelector("svg.overlay");
  ov.style.height = (480 * f.height / f.width) + "px";
  ferhalView.frames++;
  drawBoxes();
}

function drawBoxes() {
  const names = Object.keys(models);
  for (const card of document.querySelectorAll(".camera")) {
    const rect = card.querySelector(".face-box");
    const label = card.querySelector(".label");
    // the model named like this camera, or else the only model there is
    const m = models[card.dataset.camera] || (names.length ? models[names[0]] : null);
    if (!m) continue;
    let b = m.box;
    if (b && !m.box_is_fraction) {
      const w = +card.dataset.width, h = +card.dataset.height;
      b = w && h ? [b[0] / w, b[1] / h, b[2] / w, b[3] / h] : null;
    }
    if (b) {
      rect.setAttribute("x", b[0]); rect.setAttribute("y", b[1]);
      rect.setAttribute("width", b[2]); rect.setAttribute("height", b[3]);
      rect.setAttribute("visibility", "visible");
    } else {
      rect.setAttribute("visibility", "hidden");
    }
    const conf = m.confidence != null ? ` (${Math.round(m.confidence * 100)} %)` : "";
    label.textContent = `${m.name}: smoothed ${m.category}${conf} · raw ${m.raw || "-"}`;
    label.dataset.smoothed = m.category;
    label.dataset.raw = m.raw || "";
    card.dataset.box = b ? b.map(x => x.toFixed(4)).join(",") : "";
  }
}

function onModel(m) {
  models[m.name] = m;
  drawBoxes();
}

// ---------------------------------------------------------------- robots

// iCub face board segments, docs/HARDWARE.md §2 "What the bits light", in a 0..1 box per part.
// Eyebrows are drawn for the robot's right eyebrow (viewer's left; its inner end at x = 1).
const BROW = {
  1: "M0.05,0.35 L0.95,0.8",              // low bar, inner end down (angry)
  2: "M0.05,0.55 L0.95,0.55",             // flat bar (neutral)
  4: "M0.05,0.75 L0.95,0.3",              // slanted, inner end up (worried)
  8: "M0.05,0.45 Q0.5,-0.25 0.95,0.45",   // high arch (surprised)
};
const MOUTH = {
  1: ["M0.03,0.2 L0.2,0.4", "M0.8,0.4 L0.97,0.2"],     // upper outer corners
  2: ["M0.2,0.4 L0.35,0.5", "M0.65,0.5 L0.8,0.4"],     // upper inner corners
  8: ["M0.35,0.5 L0.65,0.5"],                          // straight centre bar
  16: ["M0.2,0.6 L0.35,0.5", "M0.65,0.5 L0.8,0.6"],    // lower inner corners
  32: ["M0.03,0.8 L0.2,0.6", "M0.8,0.6 L0.97,0.8"],    // lower outer corners
};
// part boxes in a 320 x 240 face, seen from the front
const PART_BOX = {R: [30, 20, 110, 50], L: [180, 20, 110, 50], M: [80, 160, 160, 60]};
const EYES = {R: [85, 105, 24], L: [235, 105, 24]};
const EYELID_OPEN = 0x70;

function partGroup(face, part, mirror) {
  const [x, y, w, h] = PART_BOX[part];
  const t = mirror ? `translate(${x + w},${y}) scale(${-w},${h})` : `translate(${x},${y}) scale(${w},${h})`;
  return svg("g", {transform: t, "data-part": part}, face);
}

function icubFace(card) {
  const face = svg("svg", {class: "icub-face", viewBox: "0 0 320 240", width: 320, height: 240}, card);
  for (const [part, mirror] of [["R", false], ["L", true]]) {
    const g = partGroup(face, part, mirror);
    for (const [bit, d] of Object.entries(BROW)) {
      svg("path", {class: "seg", d, "data-part": part, "data-bit": bit, "vector-effect": "non-scaling-stroke"}, g);
    }
  }
  for (const [part, [cx, cy, r]] of Object.entries(EYES)) {
    svg("circle", {class: "eye", cx, cy, r}, face);
    svg("circle", {class: "pupil", cx, cy, r: r / 3}, face);
    svg("rect", {class: "lid", "data-part": "S", x: cx - r - 2, y: cy - r - 2, width: 2 * r + 4, height: 0,
                 "data-eye": part}, face);
  }
  const m = partGroup(face, "M", false);
  svg("ellipse", {class: "seg", cx: 0.5, cy: 0.5, rx: 0.2, ry: 0.35, "data-part": "M", "data-bit": 4,
                  "vector-effect": "non-scaling-stroke"}, m);
  for (const [bit, ds] of Object.entries(MOUTH)) {
    for (const d of ds) {
      svg("path", {class: "seg", d, "data-part": "M", "data-bit": bit, "vector-effect": "non-scaling-stroke"}, m);
    }
  }
  return face;
}

function drawIcub(face, r) {
  const codes = {};
  for (const c of r.commands) {
    const m = /^([LRMS])([0-9A-F]{2})$/.exec(c);
    if (m) codes[m[1]] = parseInt(m[2], 16);
  }
  for (const seg of face.querySelectorAll(".seg")) {
    const code = codes[seg.dataset.part];
    seg.classList.toggle("lit", code !== undefined && (code & +seg.dataset.bit) !== 0);
  }
  if (codes.S !== undefined) {
    const open = Math.max(0, Math.min(1, codes.S / EYELID_OPEN));
    for (const lid of face.querySelectorAll(".lid")) {
      const r0 = EYES[lid.dataset.eye][2];
      lid.setAttribute("height", ((1 - open) * (2 * r0 + 4)).toFixed(1));
    }
  }
  for (const p of ["L", "R", "M", "S"]) {
    if (codes[p] !== undefined) face.dataset["code" + p] = codes[p].toString(16).toUpperCase().padStart(2, "0");
  }
}

function pepperFace(card) {
  const face = svg("svg", {class: "pepper-face", viewBox: "0 0 320 240", width: 320, height: 240}, card);
  svg("ellipse", {cx: 160, cy: 95, rx: 80, ry: 75, fill: "#e8e8e8"}, face);
  svg("rect", {x: 70, y: 175, width: 180, height: 65, rx: 30, fill: "#e8e8e8"}, face);
  for (const cx of [130, 190]) {
    svg("circle", {class: "led", "data-group": "FaceLeds", cx, cy: 90, r: 16, fill: "#000000"}, face);
  }
  for (const cx of [85, 235]) {
    svg("circle", {class: "led", "data-group": "ChestLeds", cx, cy: 195, r: 13, fill: "#000000"}, face);
  }
  return face;
}

function drawPepper(face, r) {
  for (const led of face.querySelectorAll(".led")) {
    const c = r.colours[led.dataset.group] || r.colours.AllLeds;
    if (c) led.setAttribute("fill", c);
  }
}

function robotCard(r) {
  let card = document.getElementById("robot-" + r.name);
  if (card) return card;
  const box = document.getElementById("robots");
  clearEmpty(box);
  card = el("div", {id: "robot-" + r.name, class: "card robot", "data-robot": r.name}, box);
  el("h3", {text: r.name}, card);
  const isIcub = r.commands.some(c => /^[LRMS][0-9A-F]{2}$/.test(c));
  if (isIcub) icubFace(card); else pepperFace(card);
  el("div", {class: "category"}, card);
  el("div", {class: "codes"}, card);
  const buttons = el("div", {class: "commands", hidden: ""}, card);
  for (const c of CATEGORIES) {
    const b = el("button", {type: "button", "data-category": c, text: c}, buttons);
    b.addEventListener("click", () => command(r.name, c));
  }
  return card;
}

function onRobot(r) {
  const card = robotCard(r);
  const face = card.querySelector("svg");
  if (face.classList.contains("icub-face")) drawIcub(face, r); else drawPepper(face, r);
  card.querySelector(".category").textContent = r.category;
  card.dataset.category = r.category;
  card.dataset.seq = r.seq;
  const cols = Object.entries(r.colours).map(([g, c]) => `${g} ${c}`).join(", ");
  card.querySelector(".codes").textContent = r.commands.join(" ") + (cols ? " · " + cols : "");
  card.querySelector(".commands").hidden = !ferhalView.allowCommands;
  if (r.shown_at) {
    const lat = Date.now() - r.shown_at / 1000;  // bus publish (shown_at) -> DOM updated, same clock
    ferhalView.latencies.push({robot: r.name, ms: lat});
    if (ferhalView.latencies.length > 5000) ferhalView.latencies.shift();
  }
  ferhalView.updates++;
}

async function command(robot, category) {
  const resp = await fetch("command", {method: "POST", headers: {"Content-Type": "application/json",
                           "X-Ferhal-View": "1"}, body: JSON.stringify({robot, category})});
  if (!resp.ok) console.warn("command refused", await resp.text());
}

// ---------------------------------------------------------------- timeline, nodes, stats, drops

function onTimeline(t) {
  const tl = document.getElementById("timeline");
  const rows = [];
  for (const [, name, , raw] of t.points) {
    if (!rows.includes(name)) rows.push(name);
    if (raw !== null && !rows.includes(name + " raw")) rows.push(name + " raw");
  }
  rows.sort();
  const W = 720, left = 110, rowH = 16;
  tl.setAttribute("height", Math.max(40, rows.length * rowH + 20));
  tl.replaceChildren();
  rows.forEach((row, i) => svg("text", {x: 0, y: i * rowH + 12, fill: "#ccc", "font-size": 11, text: row}, tl));
  const x = (dt) => left + (W - left) * (1 + dt / t.window);
  const w = Math.max(2, (W - left) / t.window / 10);
  for (const [dt, name, cat, raw] of t.points) {
    svg("rect", {x: x(dt), y: rows.indexOf(name) * rowH + 2, width: w, height: rowH - 4,
                 fill: CAT_COLOUR[cat], "data-category": cat}, tl);
    if (raw !== null) {
      svg("rect", {x: x(dt), y: rows.indexOf(name + " raw") * rowH + 2, width: w, height: rowH - 4,
                   fill: CAT_COLOUR[raw], "data-category": raw}, tl);
    }
  }
  for (const s of [-60, -45, -30, -15, 0]) {
    svg("text", {x: x(s) - 8, y: rows.length * rowH + 16, fill: "#888", "font-size": 10, text: `${s}s`}, tl);
  }
  tl.dataset.points = t.points.length;
}

function onNodes(n) {
  const body = document.querySelector("#nodes tbody");
  body.replaceChildren();
  for (const r of n.nodes) {
    const tr = el("tr", {"data-node": r.node, "data-state": r.state, class: r.stale ? "stale" : ""}, body);
    el("td", {text: r.node}, tr);
    el("td", {class: "state-" + r.state, text: r.state}, tr);
    el("td", {class: "detail", text: r.detail}, tr);
    el("td", {class: "age", text: r.age.toFixed(1) + " s"}, tr);
  }
}

function onStats(s) {
  ferhalView.allowCommands = !!s.allow_commands;
  for (const c of document.querySelectorAll(".commands")) c.hidden = !s.allow_commands;
  const fps = Object.entries(s.fps).map(([c, f]) => `${c} ${f} fps`).join(", ") || "no camera";
  const robots = Object.entries(s.robot_ms_p50).map(([r, v]) => `${r} ${v} ms`).join(", ") || "-";
  const dec = s.decision_ms_p50 != null ? s.decision_ms_p50 + " ms" : "-";
  document.getElementById("stats").textContent =
    `${fps} · capture→decision p50 ${dec} · capture→robot p50 ${robots} · ${s.viewers} viewer(s), ` +
    `${s.viewers_gone} disconnected` +
    (s.allow_commands ? " · commands allowed" : " · read-only");
}

function onDrops(d) {
  const box = document.getElementById("drops");
  box.dataset.total = d.total;
  const counts = Object.entries(d.counts).map(([why, n]) => `${n}× ${why}`).join("; ");
  box.textContent = d.total ? `dropped ${d.total}: ${counts}` : "nothing dropped";
  box.title = d.last.join("\n");
}

// ---------------------------------------------------------------- the stream

const HANDLERS = {frame: onFrame, model: onModel, robot: onRobot, timeline: onTimeline, nodes: onNodes,
                  stats: onStats, drops: onDrops};

function connect() {
  const conn = document.getElementById("conn");
  const es = new EventSource("events");
  es.onopen = () => { conn.dataset.state = "open"; conn.textContent = "live"; };
  es.onerror = () => { conn.dataset.state = "closed"; conn.textContent = "disconnected, retrying…"; };
  for (const [name, fn] of Object.entries(HANDLERS)) {
    es.addEventListener(name, (ev) => {
      ferhalView.events++;
      try { fn(JSON.parse(ev.data)); } catch (err) { console.error(name, err); }
    });
  }
}

connect();
