// cpe view: helpers shared by the site page and the probe page.

/** The configuration the server wrote into the page (probe, nonce, controls, flag words). */
export function pageConfig() {
  const meta = document.querySelector('meta[name="cpe-config"]');
  return JSON.parse(meta.content);
}

/** Host UTC now in ns, to the ms (Date.now: the clock stamp_ns is read from; performance.timeOrigin drifts from it by tens of ms). */
export function nowNs() {
  return Date.now() * 1e6;
}

/**
 * A WebSocket to this view that reconnects by itself (0.5 s, doubling to 5 s).
 * onMessage(obj) for each JSON message; onState(connected: bool, detail: string).
 */
export function liveSocket(path, onMessage, onState) {
  let delay = 500;
  let ws = null;
  let closed = false;
  function open() {
    const url = (location.protocol === 'https:' ? 'wss://' : 'ws://') + location.host + path;
    ws = new WebSocket(url);
    ws.onopen = () => { delay = 500; onState(true, 'connected'); };
    ws.onmessage = (ev) => {
      let msg;
      try { msg = JSON.parse(ev.data); } catch (e) { console.warn('cpe view: bad message', e); return; }
      onMessage(msg);
    };
    ws.onclose = () => {
      if (closed) return;
      onState(false, `reconnecting in ${(delay / 1000).toFixed(1)} s`);
      setTimeout(open, delay);
      delay = Math.min(delay * 2, 5000);
    };
    ws.onerror = () => { /* onclose follows and retries */ };
  }
  open();
  return { close() { closed = true; if (ws) ws.close(); } };
}

/** A number with d decimals, or '--'. */
export function fmt(x, d = 1) {
  return (typeof x === 'number' && Number.isFinite(x)) ? x.toFixed(d) : '--';
}

/** 'h:mm' on a 12-hour face, 12:00 at the top, 30 deg per hour (CONVENTIONS); upstream: 360 - omega. */
export function clockString(omegaDeg, upstream = false) {
  let w = upstream ? 360 - omegaDeg : omegaDeg;
  w = ((w % 360) + 360) % 360;
  const minutes = Math.round(w * 2) % 720;
  const h = Math.floor(minutes / 60), m = minutes % 60;
  return `${h || 12}:${String(m).padStart(2, '0')}`;
}

/** An element (HTML or SVG) with attributes and children. */
export function el(tag, attrs = {}, ...children) {
  const svg = ['svg', 'g', 'rect', 'path', 'line', 'circle', 'text', 'polyline', 'polygon', 'title', 'clipPath', 'defs', 'tspan'];
  const node = svg.includes(tag) ? document.createElementNS('http://www.w3.org/2000/svg', tag) : document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (v === null || v === undefined) continue;
    if (k === 'text') node.textContent = v;
    else node.setAttribute(k, v);
  }
  for (const c of children) node.append(c);
  return node;
}

/** Quality and flags in words: 'degraded: sensor s1 silent'. */
export function qualityText(quality, flagWords) {
  const q = quality || 'unknown';
  return flagWords && flagWords.length ? `${q}: ${flagWords.join(', ')}` : q;
}

/** Local wall-clock time of a ns stamp. */
export function timeOfNs(ns) {
  if (!ns) return '';
  return new Date(ns / 1e6).toLocaleTimeString([], { hour12: false });
}
