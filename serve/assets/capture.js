// The citizen's capture page: guides the walk around the heap, checks the photos, uploads them with progress
// and retries, then follows the heap to its volume. Talks only to this server's /api.
"use strict";
const WANTED = 8, MIN = 3, SECTORS = 8;
const SIDES = ["north", "north-east", "east", "south-east", "south", "south-west", "west", "north-west"];
const DARK_LUMA = 35, BLUR_VARIANCE = 12;
const photos = []; // {file, bytes, hash, gps, warnings, li}
let deviceFix = null;
const $ = (id) => document.getElementById(id);

function fnv1a(bytes) {
  let h = 0x811c9dc5;
  for (let i = 0; i < bytes.length; i++) { h ^= bytes[i]; h = Math.imul(h, 0x01000193) >>> 0; }
  return h.toString(16) + ":" + bytes.length;
}

// Mean luminance and the variance of the Laplacian of a downscaled copy: too dark, or blurred.
async function quality(file) {
  const url = URL.createObjectURL(file);
  try {
    const img = await new Promise((ok, fail) => { const i = new Image(); i.onload = () => ok(i); i.onerror = fail; i.src = url; });
    const scale = Math.min(1, 256 / Math.max(img.naturalWidth, img.naturalHeight));
    const w = Math.max(3, Math.round(img.naturalWidth * scale)), h = Math.max(3, Math.round(img.naturalHeight * scale));
    const c = document.createElement("canvas"); c.width = w; c.height = h;
    const g = c.getContext("2d"); g.drawImage(img, 0, 0, w, h);
    const d = g.getImageData(0, 0, w, h).data;
    const y = new Float32Array(w * h);
    let sum = 0;
    for (let i = 0; i < w * h; i++) { y[i] = 0.299 * d[4 * i] + 0.587 * d[4 * i + 1] + 0.114 * d[4 * i + 2]; sum += y[i]; }
    let m = 0, m2 = 0, n = 0;
    for (let r = 1; r < h - 1; r++) for (let q = 1; q < w - 1; q++) {
      const i = r * w + q, l = 4 * y[i] - y[i - 1] - y[i + 1] - y[i - w] - y[i + w];
      m += l; m2 += l * l; n++;
    }
    return { luma: sum / (w * h), sharpness: m2 / n - (m / n) ** 2, url };
  } catch (e) {
    URL.revokeObjectURL(url);
    return null;
  }
}

function bearing(from, to) {
  const dy = to.lat - from.lat, dx = (to.lon - from.lon) * Math.cos(from.lat * Math.PI / 180);
  return (Math.atan2(dx, dy) * 180 / Math.PI + 360) % 360;
}

// Which sides of the heap the photos were taken from: bearings of the cameras from their centre.
function coverage() {
  const located = photos.filter((p) => p.gps);
  const covered = new Array(SECTORS).fill(false);
  if (located.length >= 2) {
    const c = { lat: located.reduce((s, p) => s + p.gps.lat, 0) / located.length,
                lon: located.reduce((s, p) => s + p.gps.lon, 0) / located.length };
    for (const p of located) covered[Math.floor(((bearing(c, p.gps) + 22.5) % 360) / 45)] = true;
  }
  return { located: located.length, covered };
}

function drawRing(cov) {
  const svg = $("ring");
  svg.innerHTML = "";
  for (let k = 0; k < SECTORS; k++) {
    const a0 = (k * 45 - 22.5 - 90) * Math.PI / 180, a1 = (k * 45 + 22.5 - 90) * Math.PI / 180;
    const p = (a, r) => `${50 + r * Math.cos(a)},${50 + r * Math.sin(a)}`;
    const path = document.createElementNS("http://www.w3.org/2000/svg", "path");
    path.setAttribute("d", `M${p(a0, 20)} L${p(a0, 46)} A46,46 0 0,1 ${p(a1, 46)} L${p(a1, 20)} A20,20 0 0,0 ${p(a0, 20)} Z`);
    path.setAttribute("fill", cov.covered[k] ? "#1e6b2e" : "#d9d9d9");
    path.setAttribute("stroke", "#fff");
    svg.appendChild(path);
  }
  const missing = SIDES.filter((_, k) => !cov.covered[k]);
  svg.setAttribute("aria-label", cov.located >= 2 ? `Photos from: ${SIDES.filter((_, k) => cov.covered[k]).join(", ")}` : "No photo positions yet");
  return missing;
}

function refresh() {
  const n = photos.length;
  const cov = coverage();
  const missing = drawRing(cov);
  let text = `${n} of ${WANTED} photos.`;
  if (n < WANTED) text += ` Take ${WANTED - n} more, a few steps further round the heap each time.`;
  if (cov.located >= 2 && missing.length && n < WANTED) text += ` Still missing: the ${missing.slice(0, 3).join(", ")} side${missing.length > 1 ? "s" : ""}.`;
  if (n >= WANTED) text += " That is enough: check the photos and upload.";
  $("coverage").textContent = text;
  const noGps = photos.filter((p) => !p.gps).length;
  const checks = [];
  if (n && noGps === n) checks.push(deviceFix ? `The photos carry no GPS position; your device's position (±${Math.round(deviceFix.accuracy)} m) will be sent.` : "The photos carry no GPS position: allow location when asked, or the heap is not placed on the map.");
  else if (noGps) checks.push(`${noGps} photo(s) carry no GPS position.`);
  const warned = photos.filter((p) => p.warnings.length).length;
  if (warned) checks.push(`${warned} photo(s) look too dark or blurred: retake them if you can.`);
  $("checks").textContent = checks.join(" ");
  $("send").disabled = n < MIN;
}

async function add(files) {
  for (const file of files) {
    const bytes = new Uint8Array(await file.arrayBuffer());
    const hash = fnv1a(bytes);
    if (photos.some((p) => p.hash === hash)) { $("checks").textContent = `${file.name} is already in the set: skipped.`; continue; }
    const gps = exifGps(bytes.buffer);
    const q = await quality(file);
    const warnings = [];
    if (!q) warnings.push("not a readable photo");
    else { if (q.luma < DARK_LUMA) warnings.push("too dark"); if (q.sharpness < BLUR_VARIANCE) warnings.push("blurred"); }
    const li = document.createElement("li");
    const img = document.createElement("img");
    if (q) img.src = q.url;
    img.alt = `Photo ${photos.length + 1}: ${file.name}`;
    const cap = document.createElement("div");
    cap.textContent = `${photos.length + 1}. ${gps ? "GPS ✓" : "no GPS"}`;
    const warn = document.createElement("div"); warn.className = "warn"; warn.textContent = warnings.join(", ");
    const state = document.createElement("div"); state.className = "state";
    const remove = document.createElement("button"); remove.type = "button"; remove.className = "secondary";
    remove.textContent = "Remove"; remove.setAttribute("aria-label", `Remove photo ${file.name}`);
    const entry = { file, bytes, hash, gps, warnings, li, state };
    remove.onclick = () => { photos.splice(photos.indexOf(entry), 1); li.remove(); refresh(); };
    li.append(img, cap, warn, state, remove);
    $("thumbs").appendChild(li);
    photos.push(entry);
  }
  if (photos.length && photos.every((p) => !p.gps) && !deviceFix && navigator.geolocation) {
    navigator.geolocation.getCurrentPosition((pos) => {
      deviceFix = { lat: pos.coords.latitude, lon: pos.coords.longitude, accuracy: pos.coords.accuracy };
      refresh();
    }, () => refresh(), { enableHighAccuracy: true, timeout: 15000 });
  }
  refresh();
}

function key() {
  return (crypto.randomUUID ? crypto.randomUUID() : `${Date.now()}-${Math.random().toString(16).slice(2)}`);
}

// One attempt: resolves {status, body}; progress maps the bytes sent onto the photos in order.
function attempt(form, idempotency) {
  return new Promise((resolve, reject) => {
    const xhr = new XMLHttpRequest();
    xhr.open("POST", "/api/heaps");
    xhr.setRequestHeader("Idempotency-Key", idempotency);
    const total = photos.reduce((s, p) => s + p.bytes.length, 0);
    xhr.upload.onprogress = (e) => {
      const sent = e.lengthComputable ? e.loaded / e.total * total : 0;
      let end = 0;
      for (const p of photos) {
        const start = end; end += p.bytes.length;
        p.state.textContent = sent >= end ? "sent ✓" : sent > start ? `${Math.round(100 * (sent - start) / p.bytes.length)} %` : "";
        p.state.className = sent >= end ? "state sent" : "state";
      }
      $("upload-progress").value = e.lengthComputable ? e.loaded / e.total : 0;
    };
    xhr.onload = () => { let body = {}; try { body = JSON.parse(xhr.responseText); } catch (_) {} resolve({ status: xhr.status, body }); };
    xhr.onerror = () => reject(new Error("network"));
    xhr.send(form);
  });
}

async function upload(ev) {
  ev.preventDefault();
  const form = new FormData();
  for (const p of photos) form.append("photos", new Blob([p.bytes], { type: p.file.type || "image/jpeg" }), p.file.name);
  if ($("marker").checked) form.append("marker_size_m", $("marker-size").value);
  if ($("object").value) form.append("object", $("object").value);
  if (deviceFix && photos.every((p) => !p.gps)) { form.append("device_lat_deg", deviceFix.lat); form.append("device_lon_deg", deviceFix.lon); }
  const idempotency = key();
  $("send").disabled = true;
  $("upload-progress").hidden = false;
  for (let tries = 1; tries <= 4; tries++) {
    $("upload-status").textContent = tries === 1 ? "Uploading…" : `Uploading again (try ${tries} of 4)…`;
    let r;
    try { r = await attempt(form, idempotency); } catch (_) { r = { status: 0, body: {} }; }
    if (r.status === 202 || r.status === 200) { $("upload-status").textContent = "Uploaded."; return follow(r.body.id); }
    if (r.status && r.status < 500 && r.status !== 429) {
      $("upload-status").innerHTML = ""; const e = document.createElement("span"); e.className = "error";
      e.textContent = `Not accepted: ${r.body.error || r.status}`; $("upload-status").appendChild(e);
      $("send").disabled = false; return;
    }
    await new Promise((ok) => setTimeout(ok, 1000 * 2 ** tries));
  }
  $("upload-status").textContent = "The upload failed; check the connection and try again.";
  $("send").disabled = false;
}

async function follow(id) {
  $("result").hidden = false;
  $("heap-link").href = `/dashboard?heap=${id}`;
  for (;;) {
    let h;
    try { h = await (await fetch(`/api/heaps/${id}`)).json(); } catch (_) { await new Promise((ok) => setTimeout(ok, 2000)); continue; }
    if (h.state === "queued") $("stage").textContent = "Waiting for its turn…";
    if (h.state === "running") $("stage").textContent = `Measuring: ${h.stage ? h.stage.name : ""} (${Math.round(100 * (h.stage ? h.stage.progress : 0))} %)`;
    if (h.state === "done") {
      $("stage").textContent = "Measured.";
      const v = $("volume");
      v.dataset.volume = h.volume_m3;
      v.textContent = `${h.volume_m3.toFixed(2)} m³` + (h.interval_m3 ? ` (95 %: ${h.interval_m3.low.toFixed(2)}–${h.interval_m3.high.toFixed(2)} m³)` : "") + (h.scale_source === "none" ? " — no metric scale: place a marker next time" : "");
      $("sheet").src = h.links.sheet; $("sheet").hidden = false;
      showAdvice(h.advice);
      return;
    }
    if (h.state === "failed") {
      $("stage").innerHTML = ""; const e = document.createElement("span"); e.className = "error";
      e.textContent = `It could not be measured: ${h.error || ""}`; $("stage").appendChild(e);
      showAdvice(h.advice);
      return;
    }
    await new Promise((ok) => setTimeout(ok, 1000));
  }
}

function showAdvice(advice) {
  const ul = $("advice"); ul.innerHTML = "";
  for (const a of advice || []) { const li = document.createElement("li"); li.textContent = a; ul.appendChild(li); }
}

$("camera").addEventListener("change", (e) => { add([...e.target.files]); e.target.value = ""; });
$("gallery").addEventListener("change", (e) => { add([...e.target.files]); e.target.value = ""; });
$("capture").addEventListener("submit", upload);
$("marker").addEventListener("change", () => { $("marker-size").disabled = !$("marker").checked; });
$("marker-size").disabled = !$("marker").checked;
refresh();
