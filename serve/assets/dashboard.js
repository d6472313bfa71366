// The city's dashboard: every heap from /api/heaps, filtered and sorted here, totals, a map drawn in SVG, and one
// heap's page with staff actions behind the bearer token.
"use strict";
const $ = (id) => document.getElementById(id);
let heaps = [];
let sort = { key: "created", down: true };
const token = () => sessionStorage.getItem("heapscan-token") || "";
const auth = () => (token() ? { Authorization: `Bearer ${token()}` } : {});
const fmt = (x, d = 2) => (x === undefined || x === null ? "–" : Number(x).toFixed(d));

async function loadAll() {
  const out = [];
  for (let offset = 0; ; ) {
    const page = await (await fetch(`/api/heaps?limit=500&offset=${offset}`)).json();
    out.push(...page.heaps);
    if (page.next_offset === null || page.next_offset === undefined) break;
    offset = page.next_offset;
  }
  return out;
}

function filtered() {
  const text = $("f-text").value.trim().toLowerCase(), state = $("f-state").value;
  const from = $("f-from").value, to = $("f-to").value, min = parseFloat($("f-min").value);
  return heaps.filter((h) => (!text || h.id.toLowerCase().includes(text)) && (!state || h.state === state)
    && (!from || h.created.slice(0, 10) >= from) && (!to || h.created.slice(0, 10) <= to)
    && (isNaN(min) || (h.volume_m3 ?? -1) >= min));
}

function sortKey(h) {
  switch (sort.key) {
    case "volume": return h.volume_m3 ?? -Infinity;
    case "place": return h.location ? h.location.lat_deg * 1000 + h.location.lon_deg : -Infinity;
    case "state": return h.state;
    default: return h.created;
  }
}

function cell(tr, text, cls) { const td = document.createElement("td"); td.textContent = text; if (cls) td.className = cls; tr.appendChild(td); return td; }

function renderTable(rows) {
  const body = $("heaps").tBodies[0]; body.innerHTML = "";
  for (const h of rows) {
    const tr = document.createElement("tr");
    tr.dataset.id = h.id;
    cell(tr, h.created.replace("T", " ").slice(0, 16));
    cell(tr, h.location ? `${fmt(h.location.lat_deg, 5)}, ${fmt(h.location.lon_deg, 5)}` : "–");
    cell(tr, fmt(h.volume_m3), "num vol");
    cell(tr, h.interval_m3 ? `${fmt(h.interval_m3.low)}–${fmt(h.interval_m3.high)}` : "–");
    cell(tr, h.state, "state");
    const a = document.createElement("a"); a.href = `/dashboard?heap=${h.id}`; a.textContent = h.id.slice(0, 8);
    a.setAttribute("aria-label", `Heap ${h.id}`);
    cell(tr, "").appendChild(a);
    body.appendChild(tr);
  }
  $("count").textContent = `(${rows.length} of ${heaps.length})`;
  for (const b of document.querySelectorAll("th button")) {
    const th = b.parentElement;
    th.setAttribute("aria-sort", b.dataset.sort === sort.key ? (sort.down ? "descending" : "ascending") : "none");
  }
}

function renderTotals(rows) {
  const group = (keyOf) => {
    const m = new Map();
    for (const h of rows) { const k = keyOf(h); if (k === null) continue; const e = m.get(k) || { n: 0, v: 0 }; e.n++; e.v += h.volume_m3 || 0; m.set(k, e); }
    return [...m.entries()].sort((a, b) => (a[0] < b[0] ? 1 : -1));
  };
  const fill = (table, entries) => {
    const body = $(table).tBodies[0]; body.innerHTML = "";
    for (const [k, e] of entries) { const tr = document.createElement("tr"); cell(tr, k); cell(tr, String(e.n), "num"); cell(tr, fmt(e.v), "num"); body.appendChild(tr); }
  };
  fill("by-month", group((h) => h.created.slice(0, 7)));
  fill("by-area", group((h) => (h.location ? `${(Math.floor(h.location.lat_deg * 100) / 100).toFixed(2)}, ${(Math.floor(h.location.lon_deg * 100) / 100).toFixed(2)}` : null)));
}

function renderMap(rows) {
  const svg = $("map"); svg.innerHTML = "";
  const pts = rows.filter((h) => h.location);
  const ns = "http://www.w3.org/2000/svg";
  if (!pts.length) { const t = document.createElementNS(ns, "text"); t.setAttribute("x", 20); t.setAttribute("y", 150); t.textContent = "No located heap yet"; svg.appendChild(t); return; }
  let [w, s, e, n] = [Infinity, Infinity, -Infinity, -Infinity];
  for (const h of pts) { w = Math.min(w, h.location.lon_deg); e = Math.max(e, h.location.lon_deg); s = Math.min(s, h.location.lat_deg); n = Math.max(n, h.location.lat_deg); }
  const k = Math.cos(((s + n) / 2) * Math.PI / 180);
  const span = Math.max((e - w) * k, n - s, 0.002) * 1.2;
  const cx = (w + e) / 2, cy = (s + n) / 2;
  const X = (lon) => 200 + ((lon - cx) * k / span) * 280, Y = (lat) => 150 - ((lat - cy) / span) * 280;
  const vmax = Math.max(...pts.map((h) => h.volume_m3 || 0), 1e-9);
  for (const h of pts) {
    const c = document.createElementNS(ns, "circle");
    c.setAttribute("cx", X(h.location.lon_deg)); c.setAttribute("cy", Y(h.location.lat_deg));
    c.setAttribute("r", 4 + 12 * Math.cbrt((h.volume_m3 || 0) / vmax));
    c.setAttribute("fill", h.state === "done" ? "#0b5394" : h.state === "failed" ? "#a11a1a" : "#767676");
    c.setAttribute("fill-opacity", "0.75");
    const t = document.createElementNS(ns, "title"); t.textContent = `${h.id.slice(0, 8)}: ${fmt(h.volume_m3)} m³ (${h.state})`;
    c.appendChild(t); svg.appendChild(c);
  }
  // A scale bar: metres across 100 px at this latitude.
  const metres = (100 / 280) * span * 111320;
  const bar = document.createElementNS(ns, "path"); bar.setAttribute("d", "M20,285 h100"); bar.setAttribute("stroke", "#1a1a1a"); bar.setAttribute("stroke-width", 2); svg.appendChild(bar);
  const label = document.createElementNS(ns, "text"); label.setAttribute("x", 20); label.setAttribute("y", 278); label.setAttribute("font-size", 12);
  label.textContent = metres >= 1000 ? `${(metres / 1000).toFixed(1)} km` : `${Math.round(metres)} m`; svg.appendChild(label);
  svg.setAttribute("aria-label", `${pts.length} located heaps; the largest ${fmt(vmax)} m³`);
}

function render() {
  const rows = filtered();
  rows.sort((a, b) => { const x = sortKey(a), y = sortKey(b); return (x < y ? -1 : x > y ? 1 : 0) * (sort.down ? -1 : 1); });
  renderTable(rows); renderTotals(rows); renderMap(rows);
}

async function detail(id) {
  $("detail").hidden = false;
  const body = $("detail-body"); body.innerHTML = "";
  const r = await fetch(`/api/heaps/${id}`);
  if (!r.ok) { body.textContent = `No heap ${id}.`; return; }
  const h = await r.json();
  $("detail-title").textContent = `Heap ${h.id}`;
  const p = (text, cls) => { const e = document.createElement("p"); e.textContent = text; if (cls) e.className = cls; body.appendChild(e); return e; };
  p(`Status: ${h.state}${h.stage ? ` — ${h.stage.name} (${Math.round(100 * h.stage.progress)} %)` : ""}; submitted ${h.created.replace("T", " ").slice(0, 16)} UTC; ${h.photo_count} photos.`);
  if (h.volume_m3 !== undefined) {
    const v = p(`${fmt(h.volume_m3)} m³` + (h.interval_m3 ? ` (95 %: ${fmt(h.interval_m3.low)}–${fmt(h.interval_m3.high)})` : "") + `, scale from ${h.scale_source}`, "volume");
    v.id = "detail-volume"; v.dataset.volume = h.volume_m3;
  }
  if (h.location) p(`At ${fmt(h.location.lat_deg, 6)}, ${fmt(h.location.lon_deg, 6)}`);
  if (h.error) p(`Failed: ${h.error}`, "error");
  for (const a of h.advice) p(a, "note");
  if (h.links.sheet) {
    const img = document.createElement("img"); img.className = "sheet"; img.src = h.links.sheet; img.alt = `Sheet of heap ${h.id}`; body.appendChild(img);
    const dl = p("Downloads: ");
    for (const [name, url] of [["report.json", h.links.report], ["sheet.png", h.links.sheet], ["mesh.ply", h.links.mesh], ["cloud.ply", h.links.cloud]]) {
      const a = document.createElement("a"); a.href = url; a.textContent = name; a.download = `${h.id}-${name}`; dl.append(a, " ");
    }
  }
  const photos = $("detail-photos"); photos.innerHTML = "";
  $("staff-actions").hidden = !token() || h.origin !== "upload";
  if (token() && h.origin === "upload") {
    const list = await fetch(`/api/heaps/${id}/photos`, { headers: auth() });
    if (list.ok) {
      for (const url of (await list.json()).photos) {
        const blob = await (await fetch(url, { headers: auth() })).blob();
        const img = document.createElement("img"); img.src = URL.createObjectURL(blob); img.alt = `Photo ${url.split("/").pop()} of heap ${h.id}`;
        photos.appendChild(img);
      }
    } else $("detail-status").textContent = "The token was not accepted.";
  }
  $("rerun").onclick = async () => {
    const r = await fetch(`/api/heaps/${id}/rerun`, { method: "POST", headers: auth() });
    $("detail-status").textContent = r.ok ? "Queued again." : `Not done: ${(await r.json()).error}`;
  };
  $("delete").onclick = async () => {
    if (!confirm(`Delete heap ${id}, its photos and its results?`)) return;
    const r = await fetch(`/api/heaps/${id}`, { method: "DELETE", headers: auth() });
    $("detail-status").textContent = r.ok ? "Deleted." : `Not done: ${(await r.json()).error}`;
  };
}

for (const b of document.querySelectorAll("th button")) {
  b.addEventListener("click", () => { sort = { key: b.dataset.sort, down: sort.key === b.dataset.sort ? !sort.down : true }; render(); });
}
for (const id of ["f-text", "f-state", "f-from", "f-to", "f-min"]) $(id).addEventListener("input", render);
$("filters").addEventListener("submit", (e) => e.preventDefault());
$("token-form").addEventListener("submit", (e) => {
  e.preventDefault(); sessionStorage.setItem("heapscan-token", $("token").value.trim()); $("token").value = "";
  const id = new URLSearchParams(location.search).get("heap"); if (id) detail(id);
});
(async () => {
  heaps = await loadAll();
  render();
  const id = new URLSearchParams(location.search).get("heap");
  if (id) detail(id);
})();
