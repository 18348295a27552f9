// carmd's page: polls /api/status, shows the preview, draws the plots, and sends
// the room's changes (POST /api/settings, /api/mirror) with the control token.
'use strict';

const $ = (id) => document.getElementById(id);
const series = { fps: [], residual: [] };  // the newest 120 polls
const HISTORY = 120;

// The token: from the address's #token=... (never sent to the server), else as typed.
(function initToken() {
  const m = location.hash.match(/token=([0-9A-Za-z]+)/);
  if (m) {
    sessionStorage.setItem('carmd-token', m[1]);
    window.history.replaceState(null, '', location.pathname);
  }
  $('token').value = sessionStorage.getItem('carmd-token') || '';
  $('token').addEventListener('change', () => sessionStorage.setItem('carmd-token', $('token').value.trim()));
})();

function token() { return $('token').value.trim(); }
// Reads carry the token too when there is one (beyond loopback carmd asks for it).
function authHeaders() { return token() ? { 'Authorization': 'Bearer ' + token() } : {}; }

async function post(path, body) {
  const res = await fetch(path, {
    method: 'POST',
    headers: { 'Content-Type': 'application/json', 'Authorization': 'Bearer ' + token() },
    body: JSON.stringify(body),
  });
  const text = await res.text();
  let reply = {};
  try { reply = JSON.parse(text); } catch (e) { reply = { error: text }; }
  $('control-result').textContent = res.ok ? 'done: ' + JSON.stringify(reply.applied || reply.queued)
                                           : res.status + ': ' + (reply.error || res.statusText);
  $('control-result').dataset.status = String(res.status);
  return res.ok;
}

// Settings: each control names its key; a change is sent at once.
const editing = new Set();
for (const el of document.querySelectorAll('[data-key]')) {
  const key = el.dataset.key;
  el.addEventListener('input', () => { editing.add(key); showValue(el); });
  el.addEventListener('change', async () => {
    const value = el.type === 'checkbox' ? el.checked : el.type === 'range' ? Number(el.value) : el.value;
    await post('/api/settings', { [key]: value });
    editing.delete(key);
  });
}
function showValue(el) {
  const out = $(el.id + '-value');
  if (out) out.textContent = el.value;
}
for (const b of document.querySelectorAll('[data-mirror]')) {
  b.addEventListener('click', () => {
    const body = { action: b.dataset.mirror };
    if (b.dataset.azimuth) body.azimuth_deg = Number(b.dataset.azimuth);
    if (b.dataset.elevation) body.elevation_deg = Number(b.dataset.elevation);
    if (b.dataset.delta) body.delta_mm = Number(b.dataset.delta);
    post('/api/mirror', body);
  });
}

async function loadSettings() {
  const res = await fetch('/api/settings', { headers: authHeaders() });
  if (!res.ok) return;
  const settings = await res.json();
  for (const el of document.querySelectorAll('[data-key]')) {
    const s = settings[el.dataset.key];
    if (!s || editing.has(el.dataset.key)) continue;
    if (el.type === 'checkbox') el.checked = s.value === true;
    else el.value = String(s.value);
    showValue(el);
  }
}

// The preview: the next JPEG newer than the one shown, as fast as carmd makes them.
async function previewLoop() {
  let after = 0;
  for (;;) {
    try {
      const res = await fetch('/api/frame.jpg?after=' + after, { cache: 'no-store', headers: authHeaders() });
      if (res.ok) {
        after = Number(res.headers.get('X-Carmd-Number')) || after;
        const url = URL.createObjectURL(await res.blob());
        const img = $('preview');
        const old = img.src;
        img.src = url;
        img.dataset.seq = res.headers.get('X-Carmd-Seq');
        if (old.startsWith('blob:')) URL.revokeObjectURL(old);
        $('preview-info').textContent = 'frame ' + img.dataset.seq;
      } else {
        after = 0;  // carmd restarted (its previews count from 1 again) or has none yet
        await new Promise((r) => setTimeout(r, 500));
      }
    } catch (e) {
      after = 0;
      await new Promise((r) => setTimeout(r, 1000));
    }
  }
}

function kv(table, rows) {
  table.replaceChildren(...rows.map(([k, v]) => {
    const tr = document.createElement('tr');
    for (const t of [k, v]) { const td = document.createElement('td'); td.textContent = t; tr.append(td); }
    return tr;
  }));
}
function badge(el, text, cls) { el.textContent = text; el.className = 'badge ' + (cls || text); }
const fmt = (v, d = 1) => (v === null || v === undefined ? '–' : Number(v).toFixed(d));

function plot(canvas, values, color, yMax) {
  const g = canvas.getContext('2d');
  const w = canvas.width, h = canvas.height;
  g.clearRect(0, 0, w, h);
  const finite = values.filter((v) => v !== null);
  const top = yMax || Math.max(1, ...finite) * 1.2;
  g.strokeStyle = '#333';
  g.fillStyle = '#888';
  g.font = '10px sans-serif';
  g.fillText(top.toFixed(1), 2, 10);
  g.strokeStyle = color;
  g.beginPath();
  let started = false;
  values.forEach((v, i) => {
    if (v === null) { started = false; return; }
    const x = (i / (HISTORY - 1)) * w, y = h - (v / top) * (h - 12);
    if (started) g.lineTo(x, y); else g.moveTo(x, y);
    started = true;
  });
  g.stroke();
}

function histogram(canvas, hist) {
  const g = canvas.getContext('2d');
  const w = canvas.width, h = canvas.height;
  g.clearRect(0, 0, w, h);
  const n = hist.counts.length, most = Math.max(1, ...hist.counts);
  const bw = w / n;
  g.font = '10px sans-serif';
  hist.counts.forEach((c, i) => {
    const bh = (c / most) * (h - 24);
    g.fillStyle = '#4a8fd6';
    g.fillRect(i * bw + 2, h - 14 - bh, bw - 4, bh);
    g.fillStyle = '#888';
    g.fillText(i < hist.bounds_ms.length ? '≤' + hist.bounds_ms[i] : '>', i * bw + 2, h - 2);
  });
}

function deviceRows(devices) {
  const body = document.querySelector('#devices tbody');
  body.replaceChildren(...Object.entries(devices).map(([role, d]) => {
    const tr = document.createElement('tr');
    tr.dataset.role = role;
    const cells = [role, d.device, d.state, d.reason || d.last_error || '', d.opens, d.losses];
    cells.forEach((t, i) => {
      const td = document.createElement('td');
      td.textContent = t;
      if (i === 2) td.className = 'badge ' + t;
      tr.append(td);
    });
    return tr;
  }));
}

async function poll() {
  try {
    const res = await fetch('/api/status', { cache: 'no-store', headers: authHeaders() });
    const s = await res.json();
    $('version').textContent = s.version;
    badge($('phase'), s.phase, s.phase === 'running' ? 'running' : 'stopped');
    $('uptime').textContent = 'up ' + fmt(s.uptime_s, 0) + ' s';
    deviceRows(s.devices || {});
    // What the badges say is of the newest frame: with none for a second, it is old news.
    const silent = s.frame_age_ms !== undefined && s.frame_age_ms > 1000;
    if (silent) {
      badge($('overlay-state'), 'no frames for ' + fmt(s.frame_age_ms / 1000, 0) + ' s', 'lost');
      badge($('registration-state'), 'registration: no current frame', 'stale');
      $('instrument-state').hidden = true;
    } else {
      if (s.overlay) badge($('overlay-state'), 'overlay ' + s.overlay.state + (s.overlay.reason ? ': ' + s.overlay.reason : ''), s.overlay.state);
      if (s.registration) badge($('registration-state'), 'registration ' + s.registration.status, s.registration.status);
      const tip = s.instrument;
      $('instrument-state').hidden = !tip;
      if (tip) badge($('instrument-state'), tip.status === 'tracked' ? 'tip tracked' : 'tip lost: ' + tip.reason,
                     tip.status === 'tracked' ? 'live' : 'stale');
    }
    const a = s.angulation;
    if (a) kv($('angulation'), [['primary', fmt(a.primary_deg) + '°'], ['secondary', fmt(a.secondary_deg) + '°'],
                                ['SID', fmt(a.sid_mm, 0) + ' mm'], ['SOD', fmt(a.sod_mm, 0) + ' mm'],
                                ['table', a.table_mm.map((v) => fmt(v)).join(', ') + ' mm'], ['moving', String(a.moving)]]);
    const r = s.registration;
    if (r) kv($('registration'), [['status', r.status], ['residual', fmt(r.residual_px, 2) + ' px'],
                                  ['reason', r.reason || ''], ['accepted / failed',
                                  s.registration_counts.accepted + ' / ' + s.registration_counts.failed]]);
    series.fps.push(s.fps ?? null);
    series.residual.push(r && r.residual_px !== null ? r.residual_px : null);
    for (const k of Object.keys(series)) while (series[k].length > HISTORY) series[k].shift();
    plot($('fps-plot'), series.fps, '#5fd35f');
    plot($('registration-plot'), series.residual, '#d6a84a');
    if (s.planes && s.planes[0] && s.latency_ms) {
      histogram($('latency-histogram'), s.planes[0].latency_histogram);
      $('latency-text').textContent = 'p50 ' + fmt(s.latency_ms.p50) + ' ms, p99 ' + fmt(s.latency_ms.p99) + ' ms';
    }
    const p = s.progress;
    $('progress').hidden = !p || p.done;
    if (p) {
      $('progress-bar').value = p.fraction;
      $('progress-text').textContent = p.task + ' ' + Math.round(p.fraction * 100) + ' %' +
        (p.eta_s !== null ? ', ' + fmt(p.eta_s, 0) + ' s left' : '') + (p.detail ? ' — ' + p.detail : '');
    }
    document.body.dataset.encoding = s.encoding || '';
  } catch (e) {
    badge($('phase'), 'disconnected', 'lost');
  }
}

loadSettings();
setInterval(loadSettings, 5000);
poll();
setInterval(poll, 500);
previewLoop();
