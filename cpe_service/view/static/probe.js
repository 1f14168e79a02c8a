// cpe view: one probe's live page.  Messages from /ws/p/<probe> (see cpe_service/view/hub.py)
// update a state; one requestAnimationFrame loop draws what changed.
import { pageConfig, liveSocket, fmt, el, qualityText, timeOfNs, nowNs, clockString } from './common.js';
import { CoverageMap } from './map.js';
import { ClockFace } from './clock.js';

const cfg = pageConfig();
const probe = cfg.probe;
const $ = (id) => document.getElementById(id);

const map = new CoverageMap($('map'));
const face = new ClockFace($('clockface'));
const state = {
  alive: null, aliveChangedNs: null, pose: null, coverage: null, status: null, rate: 0,
  viewConnected: false, lastPoseAt: null, dirtyNums: true, dirtyFace: true, dirtyBanners: true,
};

/** What the page measures of itself (shown as "lag", read by benchmarks/view.py). */
const stats = {
  drawnPoses: 0,
  latenciesMs: [],      // publication (stamp_ns) -> drawn, last 5000 drawn poses
  lastDrawnSeq: null,
  received: 0,
  frameWorkMs: [],      // script time of each animation frame that drew something (last 5000)
  messageMs: [],        // script time of each message handled (last 5000)
};
function keep(list, v) { list.push(v); if (list.length > 5000) list.splice(0, 1000); }
window.cpeView = { stats, state, map };

let mapCss = '';
fetch('/static/map.css').then((r) => r.text()).then((t) => { mapCss = t; }).catch((e) => console.warn('map.css', e));

// ------------------------------------------------------------------ messages

function onMessage(m) {
  const t0 = performance.now();
  handle(m);
  keep(stats.messageMs, performance.now() - t0);
}

function handle(m) {
  switch (m.type) {
    case 'snapshot':
      state.alive = m.alive; state.aliveChangedNs = m.alive_changed_ns;
      state.pose = m.pose; state.coverage = m.coverage; state.status = m.status; state.rate = m.pose_rate_hz || 0;
      if (m.pose) state.lastPoseAt = performance.now();
      map.setTrail(m.trail);
      if (m.coverage) map.setCoverage(m.coverage);
      if (m.grid) map.setGrid(m.grid).catch(gridFailed);
      if (m.status) map.setGeometry(m.status.view);
      map.setPose(m.pose);
      $('events').replaceChildren();
      for (const ev of m.events || []) addEvent(ev);
      markAll();
      break;
    case 'poses':
      stats.received += m.poses.length;
      state.pose = m.poses[m.poses.length - 1];
      state.rate = m.pose_rate_hz;
      state.lastPoseAt = performance.now();
      if (m.trail && m.trail.length) map.addTrail(m.trail);
      map.setPose(state.pose);
      state.dirtyNums = state.dirtyFace = state.dirtyBanners = true;
      break;
    case 'coverage':
      state.coverage = m.coverage;
      map.setCoverage(m.coverage);
      state.dirtyNums = state.dirtyFace = true;
      break;
    case 'grid':
      map.setGrid(m.grid).then(() => { state.dirtyFace = true; }).catch(gridFailed);
      break;
    case 'status':
      state.status = m.status; state.rate = m.pose_rate_hz;
      map.setGeometry(m.status.view);
      face.setUpstream(map.upstream);
      state.dirtyNums = state.dirtyBanners = true;
      break;
    case 'event':
      addEvent(m.event);
      break;
    case 'alive':
      state.alive = m.alive; state.aliveChangedNs = m.alive_changed_ns;
      state.dirtyBanners = true;
      break;
    case 'trail_reset':
      map.setTrail([]);
      break;
    default:
      break;
  }
}

function gridFailed(e) { console.warn('cpe view: grid', e); }
function markAll() { state.dirtyNums = state.dirtyFace = state.dirtyBanners = true; }

function addEvent(ev) {
  const list = $('events');
  const t = ev.received_ns ? timeOfNs(ev.received_ns) : '';
  const li = el('li', { class: ev.level || 'info', 'data-event': ev.event },
    el('span', { class: 't', text: t }), el('span', { text: ev.text || ev.event }));
  list.prepend(li);
  while (list.children.length > 200) list.lastChild.remove();
}

// ------------------------------------------------------------------ drawing

function banner(id, text) {
  const b = $(id);
  b.textContent = text || '';
  b.classList.toggle('show', !!text);
}

function drawBanners() {
  const alive = state.alive;
  const pill = $('alive');
  pill.className = 'pill ' + (alive ? 'ok' : alive === false ? 'gone' : '');
  pill.textContent = alive ? 'daemon alive' : alive === false ? 'daemon stopped' : 'looking for the daemon…';
  banner('banner-daemon', alive === false
    ? `The daemon of ${probe} stopped${state.aliveChangedNs ? ' at ' + timeOfNs(state.aliveChangedNs) : ''} — waiting for it to come back (this page resumes by itself).`
    : '');
  const dev = (state.status && state.status.device) || {};
  const dpill = $('device');
  dpill.textContent = `device ${dev.state || '--'}`;
  dpill.className = 'pill ' + ({ connected: 'ok', lost: 'lost', connecting: 'degraded', finished: '' }[dev.state] || '');
  banner('banner-device', alive !== false && dev.state === 'lost'
    ? `Device lost (${dev.url || ''}) — the daemon is reconnecting to it.`
    : alive !== false && dev.state === 'connecting' ? `Waiting for the device ${dev.url || ''}…` : '');
  const age = state.lastPoseAt === null ? null : (performance.now() - state.lastPoseAt) / 1000;
  banner('banner-pose', alive && age !== null && age > 2 && dev.state !== 'finished' && dev.state !== 'lost'
    ? `No pose for ${age.toFixed(0)} s.` : '');
}

function drawNums() {
  const p = state.pose;
  const upstream = map.upstream;
  $('omega').textContent = p ? fmt(p.omega_deg, 2) : '--';
  $('omega').dataset.seq = p ? p.seq : '';
  $('omega').dataset.stampNs = p ? p.stamp_ns : '';
  $('omega-std').textContent = p ? fmt(p.omega_std_deg, 2) : '--';
  $('clock').textContent = p ? (upstream ? clockString(p.omega_deg, true) : (p.clock || clockString(p.omega_deg))) : '--';
  $('alpha').textContent = p ? fmt(p.alpha_deg, 2) : '--';
  $('alpha-std').textContent = p ? fmt(p.alpha_std_deg, 2) : '--';
  $('axial').textContent = p ? fmt(p.axial_mm, 1) : '--';
  $('arc').textContent = p ? fmt(p.arc_mm, 1) : '--';
  $('ticks').textContent = p && p.encoder_ticks !== null && p.encoder_ticks !== undefined ? String(p.encoder_ticks) : 'none';
  $('track').textContent = p && p.track !== null && p.track !== undefined ? String(p.track) : '--';
  $('onpipe').textContent = !p ? '' : p.on_pipe === false ? 'LIFTED' : `on the pipe${p.scanning === false ? ', not scanning' : p.scanning ? ', scanning' : ''}`;
  const q = $('quality');
  q.textContent = p ? qualityText(p.quality, p.flag_words) : '--';
  q.className = p ? `q-${p.quality}` : '';
  q.dataset.quality = p ? p.quality : '';
  $('flags').textContent = p && p.flag_words && p.flag_words.length ? p.flag_words.join('; ') : 'none';
  $('rate').textContent = fmt(state.rate, 1);
  const lat = stats.latenciesMs;
  if (!(state.rate > 0)) $('lag').textContent = '';
  else if (lat.length > 20) {
    const recent = lat.slice(-100).sort((a, b) => a - b);
    $('lag').textContent = `lag ${recent[Math.floor(recent.length / 2)].toFixed(0)} ms`;
  }
  const dev = (state.status && state.status.device) || {};
  $('device-detail').textContent = `${dev.state || '--'} ${dev.url || ''}`;
  const c = state.coverage;
  const covText = c ? `${(100 * c.covered_fraction).toFixed(1)} % of the region, ${(c.tracks || []).length} tracks, ${(c.gaps || []).length} gaps` : '--';
  $('coverage').textContent = covText;
  $('cov-summary').textContent = c ? covText : '';
  $('coverage').dataset.coveredFraction = c ? c.covered_fraction : '';
  const w = $('cov-warnings');
  const warnings = (c && c.warnings) || [];
  if (w.dataset.text !== warnings.join('|')) {
    w.dataset.text = warnings.join('|');
    w.replaceChildren(...warnings.map((t) => el('li', { text: t })));
  }
}

function drawFace() {
  const p = state.pose;
  face.setPose(p ? p.omega_deg : null, p ? p.omega_std_deg : null, p && p.on_pipe === false);
  // covered sectors and gaps at the probe's axial position
  const g = map.grid;
  const covered = [], gaps = [];
  if (p && typeof p.axial_mm === 'number') {
    if (g) {
      const j = Math.floor((p.axial_mm - g.x0) / g.ac);
      if (j >= 0 && j < g.cols) {
        let start = null;
        for (let i = 0; i <= g.rows; i++) {
          const k = i * g.cols + j;
          const on = i < g.rows && ((g.bits[k >> 3] >> (7 - (k & 7))) & 1);
          if (on && start === null) start = i;
          if (!on && start !== null) { covered.push([(start * 360) / g.rows, (i * 360) / g.rows]); start = null; }
        }
      }
    }
    for (const gp of (state.coverage && state.coverage.gaps) || []) {
      if (p.axial_mm >= gp.axial_min_mm && p.axial_mm <= gp.axial_max_mm) gaps.push([gp.omega_min_deg, gp.omega_max_deg]);
    }
  }
  face.setCoverage(covered, gaps);
}

function frame() {
  const t0 = performance.now();
  let drew = false;
  if (state.dirtyBanners || performance.now() % 1000 < 20) { drawBanners(); state.dirtyBanners = false; }
  const p = state.pose;
  const newPose = p && p.seq !== stats.lastDrawnSeq;
  if (state.dirtyNums) { drawNums(); state.dirtyNums = false; drew = true; }
  if (state.dirtyFace) { drawFace(); state.dirtyFace = false; drew = true; }
  drew = map.render() || drew;
  if (newPose && typeof p.stamp_ns === 'number') {
    stats.lastDrawnSeq = p.seq;
    stats.drawnPoses += 1;
    stats.latenciesMs.push((nowNs() - p.stamp_ns) / 1e6);
    if (stats.latenciesMs.length > 5000) stats.latenciesMs.splice(0, 1000);
  }
  if (drew) keep(stats.frameWorkMs, performance.now() - t0);
  requestAnimationFrame(frame);
}
requestAnimationFrame(frame);
setInterval(() => { state.dirtyBanners = true; }, 1000);

liveSocket(`/ws/p/${encodeURIComponent(probe)}`, onMessage, (ok, detail) => {
  state.viewConnected = ok;
  banner('banner-view', ok ? '' : `Lost the connection to cpe view — ${detail}.`);
  $('viewconn').textContent = ok ? 'live' : 'offline';
});

// ------------------------------------------------------------------ map tools

$('zoom-in').addEventListener('click', () => { const p = map.plot; map.zoomAt(p.x + p.w / 2, p.y + p.h / 2, 1.5); });
$('zoom-out').addEventListener('click', () => { const p = map.plot; map.zoomAt(p.x + p.w / 2, p.y + p.h / 2, 1 / 1.5); });
$('zoom-fit').addEventListener('click', () => map.fit(true));
$('zoom-scan').addEventListener('click', () => map.fitScan());
$('token-row').addEventListener('submit', (e) => { e.preventDefault(); sessionStorage.setItem('cpe-token', tokenInput.value); });
$('follow').addEventListener('change', (e) => { map.follow = e.target.checked; });

// ------------------------------------------------------------------ controls

const controls = cfg.controls;
const tokenInput = $('token-input');
function token() {
  const fromHash = new URLSearchParams(location.hash.slice(1)).get('token');
  if (fromHash) {
    sessionStorage.setItem('cpe-token', fromHash);
    history.replaceState(null, '', location.pathname + location.search);
  }
  return sessionStorage.getItem('cpe-token') || '';
}
if (controls.needs_token) {
  $('token-row').hidden = false;
  tokenInput.value = token();
  tokenInput.addEventListener('change', () => sessionStorage.setItem('cpe-token', tokenInput.value));
}
$('control-note').textContent = controls.text;
for (const id of ['btn-new-track', 'btn-reset', 'btn-still', 'btn-heading']) $(id).disabled = !controls.enabled;

function logControl(ok, text) {
  const li = el('li', { class: ok ? 'ok' : 'err', text: `${new Date().toLocaleTimeString([], { hour12: false })} ${text}` });
  $('control-log').prepend(li);
  while ($('control-log').children.length > 30) $('control-log').lastChild.remove();
}

function describeResult(command, result) {
  if (command === 'still_capture') {
    const p = result.pose || result;
    return `still capture: ω ${fmt(p.omega_deg, 2)}° ± ${fmt(p.omega_std_deg, 2)}, α ${fmt(p.alpha_deg, 2)}° ± ${fmt(p.alpha_std_deg, 2)}${p.clock ? ' (' + p.clock + ')' : ''}`;
  }
  if (command === 'set_heading_hint') return `heading hint set to ${fmt(result.heading_deg, 1)}°`;
  if (command === 'new_track') return `new track${result.events && result.events.length ? ' (' + result.events.join(', ') + ')' : ''}`;
  if (command === 'reset_coverage') return 'coverage reset';
  return `${command}: ok`;
}

async function control(command, args = {}) {
  const headers = { 'Content-Type': 'application/json', 'X-CPE-Nonce': cfg.nonce };
  if (controls.needs_token) headers['X-CPE-Token'] = tokenInput.value;
  try {
    const r = await fetch(`/api/p/${encodeURIComponent(probe)}/control`, {
      method: 'POST', headers, body: JSON.stringify({ command, ...args }), credentials: 'same-origin',
    });
    const body = await r.json();
    if (body.ok) logControl(true, describeResult(command, body.result || {}));
    else logControl(false, `${command} refused: ${body.error}`);
    return body;
  } catch (e) {
    logControl(false, `${command} failed: ${e}`);
    return { ok: false, error: String(e) };
  }
}
window.cpeView.control = control;

$('btn-new-track').addEventListener('click', () => control('new_track'));
$('btn-still').addEventListener('click', () => control('still_capture'));
$('btn-heading').addEventListener('click', () => {
  const v = Number($('heading-input').value);
  if (!Number.isFinite(v)) { logControl(false, 'the heading hint must be a number of degrees'); return; }
  control('set_heading_hint', { heading_deg: v });
});
let resetArmed = null;
$('btn-reset').addEventListener('click', () => {
  const b = $('btn-reset');
  if (!resetArmed) {  // two clicks: a reset loses the map
    b.classList.add('armed'); b.textContent = 'Click again to reset';
    resetArmed = setTimeout(() => { b.classList.remove('armed'); b.textContent = 'Reset coverage'; resetArmed = null; }, 3000);
    return;
  }
  clearTimeout(resetArmed); resetArmed = null;
  b.classList.remove('armed'); b.textContent = 'Reset coverage';
  control('reset_coverage');
});

// ------------------------------------------------------------------ downloads

function save(blob, name) {
  const a = el('a', { href: URL.createObjectURL(blob), download: name });
  document.body.append(a);
  a.click();
  setTimeout(() => { URL.revokeObjectURL(a.href); a.remove(); }, 1000);
}
const stamp = () => new Date().toISOString().replace(/[-:]/g, '').replace(/\..*/, 'Z');
$('dl-svg').addEventListener('click', () => save(new Blob([map.svgText(mapCss)], { type: 'image/svg+xml' }), `${probe}-map-${stamp()}.svg`));
$('dl-png').addEventListener('click', async () => {
  try { save(await map.pngBlob(mapCss), `${probe}-map-${stamp()}.png`); } catch (e) { logControl(false, `PNG: ${e}`); }
});
$('dl-json').href = `/api/p/${encodeURIComponent(probe)}/coverage.json`;
$('dl-csv').href = `/api/p/${encodeURIComponent(probe)}/poses.csv`;
