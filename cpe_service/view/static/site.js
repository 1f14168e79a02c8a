// cpe view: the site page, every probe alive on the zenoh network.
import { pageConfig, liveSocket, fmt, el, qualityText } from './common.js';

pageConfig();  // fails loudly if the page was not served by cpe view
const tbody = document.querySelector('#probes tbody');
const empty = document.getElementById('empty');
const banner = document.getElementById('banner-view');
const conn = document.getElementById('viewconn');

function row(p) {
  const q = p.quality || 'unknown';
  const cov = typeof p.covered_fraction === 'number' ? `${(100 * p.covered_fraction).toFixed(1)} %` : '--';
  const tr = el('tr', { 'data-probe': p.probe },
    el('td', { class: 'id' }, el('a', { href: `/p/${encodeURIComponent(p.probe)}`, text: p.probe })),
    el('td', {}, el('span', { class: `pill ${q}`, text: qualityText(q, p.flag_words) })),
    el('td', { class: 'clock', text: p.clock || '--' }),
    el('td', { class: 'omega', text: `${fmt(p.omega_deg, 1)}°` }),
    el('td', { class: 'wide', text: `${fmt(p.axial_mm, 0)} mm` }),
    el('td', { class: 'wide', text: p.track ?? '--' }),
    el('td', { class: 'coverage', text: cov }),
    el('td', { class: 'wide', text: String(p.gaps ?? '--') }),
    el('td', { class: 'device', text: p.device_state || '--' }),
    el('td', { class: 'wide', text: `${fmt(p.pose_rate_hz, 0)} Hz` }),
  );
  tr.addEventListener('click', (ev) => { if (ev.target.tagName !== 'A') location.href = `/p/${encodeURIComponent(p.probe)}`; });
  return tr;
}

function show(probes) {
  tbody.replaceChildren(...probes.map(row));
  empty.hidden = probes.length > 0;
}

liveSocket('/ws/site', (msg) => { if (msg.type === 'site') show(msg.probes); }, (ok, detail) => {
  banner.classList.toggle('show', !ok);
  banner.textContent = ok ? '' : `Lost the connection to cpe view — ${detail}`;
  conn.textContent = ok ? 'live' : 'offline';
});
