// cpe view: the unrolled pipe (C-scan chart) as SVG, as `cpe plot` draws it:
// axial mm along (to the right), the clock across, 12:00 at the top and bottom edges,
// arc growing downward (CONVENTIONS "Unrolled surface").  World units are mm on both
// axes (x = axial_mm, y = arc_mm = omega / 360 * circumference); the view maps them to
// pixels with separate x and y scales (pan and zoom keep their ratio, "fit" resets it).
import { el, clockString } from './common.js';

const MARGIN = { l: 100, r: 14, t: 12, b: 42 };  // px around the plot area
const PALETTE = 6;                               // track colours t0..t5, as cpe plot
const CLOCK_STEPS = [90, 30, 15, 5, 2.5, 1, 0.5];  // deg between clock labels
const MIN_LABEL_PX = 24;
const TILE = 64;                                 // grid columns per path of covered cells
const TRAIL_CHUNK = 40;                          // points per polyline of a live track's path

/** Clockwise arc w0 -> w1 (deg) as pieces of [y0, y1] in degrees within [0, 360]. */
export function arcPieces(w0, w1) {
  let span = (((w1 - w0) % 360) + 360) % 360;
  if (span === 0) span = 360;
  const a = ((w0 % 360) + 360) % 360;
  if (a + span <= 360 + 1e-9) return [[a, Math.min(a + span, 360)]];
  return [[a, 360], [0, a + span - 360]];
}

/** Decode a cpe.grid/1 payload: base64 -> zlib (deflate) -> bits, MSB first (see coverage/record.py). */
export async function decodeGrid(g) {
  const raw = atob(g.bitmap);
  const packed = new Uint8Array(raw.length);
  for (let i = 0; i < raw.length; i++) packed[i] = raw.charCodeAt(i);
  const stream = new Blob([packed]).stream().pipeThrough(new DecompressionStream('deflate'));
  const bits = new Uint8Array(await new Response(stream).arrayBuffer());
  const [rows, cols] = g.shape;
  if (bits.length * 8 < rows * cols) throw new Error(`grid bitmap holds ${bits.length * 8} bits, shape says ${rows}x${cols}`);
  return {
    rows, cols, bits,
    ac: g.axial_cell_mm, rc: g.arc_cell_mm, circ: g.circumference_mm,
    x0: g.origin.axial_mm, t_s: g.t_s,
  };
}

function covered(grid, i, j) {
  const k = i * grid.cols + j;
  return (grid.bits[k >> 3] >> (7 - (k & 7))) & 1;
}

/** SVG path of runs of cells in rows r0..r1 (may exceed the row count: wraps) and cols c0..c1
 * that are covered (want = 1) or not (want = 0). Returns [d, cells]. */
function runsPath(grid, r0, r1, c0, c1, want) {
  const { rows, cols, bits, ac, rc, x0 } = grid;
  const parts = [];
  let n = 0;
  c0 = Math.max(0, c0); c1 = Math.min(cols, c1);
  const full = want ? 0xff : 0x00;
  for (let r = r0; r < r1; r++) {
    const i = ((r % rows) + rows) % rows;
    const y = (r * rc).toFixed(2);
    let j = c0;
    const base = i * cols;
    while (j < c1) {
      const k = base + j;
      // skip whole bytes that hold none of what we look for
      if ((k & 7) === 0 && j + 8 <= c1 && bits[k >> 3] === (full ^ 0xff)) { j += 8; continue; }
      if (((bits[k >> 3] >> (7 - (k & 7))) & 1) !== want) { j++; continue; }
      const start = j;
      while (j < c1) {
        const kk = base + j;
        if ((kk & 7) === 0 && j + 8 <= c1 && bits[kk >> 3] === full) { j += 8; continue; }
        if (((bits[kk >> 3] >> (7 - (kk & 7))) & 1) !== want) break;
        j++;
      }
      const w = (j - start) * ac;
      parts.push(`M${(x0 + start * ac).toFixed(2)} ${y}h${w.toFixed(2)}v${rc.toFixed(3)}h${(-w).toFixed(2)}z`);
      n += j - start;
    }
  }
  return [parts.join(''), n];
}

function niceStep(raw) {
  const p = Math.pow(10, Math.floor(Math.log10(raw)));
  for (const m of [1, 2, 5, 10]) if (m * p >= raw) return m * p;
  return 10 * p;
}

export class CoverageMap {
  constructor(svg) {
    this.svg = svg;
    this.upstream = false;
    this.circ = 507 * Math.PI;  // mm, until the grid or the status says
    this.footprintWidth = 90;
    this.footprintOffset = [0, 0];
    this.grid = null;
    this.coverage = null;
    this.pieces = [];           // {track, pts: [[x, w]...], node}
    this.pose = null;
    this.view = null;           // {sx, sy, tx, ty}: screen = world * s + t
    this.userMoved = false;
    this.follow = false;
    this.size = { w: 800, h: 500 };
    this.dirty = { view: true, content: true, cells: true, probe: true };
    this._gridSeq = 0;
    this._extent = null;
    this._build();
    this._listen();
  }

  _build() {
    const s = this.svg;
    s.replaceChildren();
    this.clipRect = el('rect');
    s.append(el('defs', {}, el('clipPath', { id: 'map-clip' }, this.clipRect)));
    this.bg = el('rect', { class: 'plotbg' });
    s.append(this.bg);
    const plot = el('g', { 'clip-path': 'url(#map-clip)' });
    this.world = el('g', { id: 'map-world' });
    this.pipe = el('rect', { class: 'pipe' });
    this.cells = el('g', { id: 'map-cells' });
    this.gapFill = el('g', { id: 'map-gap-fill' });
    this.roi = el('g', { id: 'map-roi' });
    this.trackBoxes = el('g', { id: 'map-tracks' });
    this.trails = el('g', { id: 'map-trails' });
    this.gapBoxes = el('g', { id: 'map-gaps' });
    this.world.append(this.pipe, this.cells, this.gapFill, this.roi, this.trackBoxes, this.trails, this.gapBoxes);
    this.overlay = el('g', { id: 'map-overlay' });
    this.probeLayer = el('g', { id: 'map-probe' });
    plot.append(this.world, this.overlay, this.probeLayer);
    this.axes = el('g', { class: 'axis', id: 'map-axes' });
    s.append(plot, this.axes);
  }

  _listen() {
    const s = this.svg;
    new ResizeObserver(() => this._resize()).observe(s);
    this._resize();
    s.addEventListener('wheel', (e) => {
      e.preventDefault();
      const r = s.getBoundingClientRect();
      this.zoomAt(e.clientX - r.left, e.clientY - r.top, Math.exp(-e.deltaY * 0.0015));
    }, { passive: false });
    const pointers = new Map();
    let pinch = null;
    s.addEventListener('pointerdown', (e) => {
      s.setPointerCapture(e.pointerId);
      pointers.set(e.pointerId, [e.clientX, e.clientY]);
      s.classList.add('dragging');
      if (pointers.size === 2) {
        const [a, b] = [...pointers.values()];
        pinch = { d: Math.hypot(a[0] - b[0], a[1] - b[1]) };
      }
    });
    s.addEventListener('pointermove', (e) => {
      if (!pointers.has(e.pointerId) || !this.view) return;
      const prev = pointers.get(e.pointerId);
      pointers.set(e.pointerId, [e.clientX, e.clientY]);
      if (pointers.size === 2 && pinch) {
        const [a, b] = [...pointers.values()];
        const d = Math.hypot(a[0] - b[0], a[1] - b[1]);
        const r = s.getBoundingClientRect();
        if (pinch.d > 0) this.zoomAt((a[0] + b[0]) / 2 - r.left, (a[1] + b[1]) / 2 - r.top, d / pinch.d);
        pinch.d = d;
        return;
      }
      this.panBy(e.clientX - prev[0], e.clientY - prev[1]);
    });
    const up = (e) => {
      pointers.delete(e.pointerId);
      if (pointers.size < 2) pinch = null;
      if (!pointers.size) s.classList.remove('dragging');
    };
    s.addEventListener('pointerup', up);
    s.addEventListener('pointercancel', up);
  }

  _resize() {
    const r = this.svg.getBoundingClientRect();
    const w = Math.max(200, Math.round(r.width)), h = Math.max(200, Math.round(r.height));
    if (w === this.size.w && h === this.size.h && this.view) return;
    this.size = { w, h };
    this.svg.setAttribute('viewBox', `0 0 ${w} ${h}`);
    const pw = w - MARGIN.l - MARGIN.r, ph = h - MARGIN.t - MARGIN.b;
    for (const n of [this.clipRect, this.bg]) {
      n.setAttribute('x', MARGIN.l); n.setAttribute('y', MARGIN.t);
      n.setAttribute('width', pw); n.setAttribute('height', ph);
    }
    if (!this.view || !this.userMoved) this.fit(false);
    else this.dirty.view = true;
  }

  get plot() {
    return { x: MARGIN.l, y: MARGIN.t, w: this.size.w - MARGIN.l - MARGIN.r, h: this.size.h - MARGIN.t - MARGIN.b };
  }

  // ------------------------------------------------------------------ data in

  setGeometry(view) {
    if (!view) return;
    if (typeof view.footprint_width_mm === 'number') this.footprintWidth = view.footprint_width_mm;
    if (Array.isArray(view.footprint_offset_mm)) this.footprintOffset = view.footprint_offset_mm;
    if (!this.grid && typeof view.pipe_od_mm === 'number' && view.pipe_od_mm > 0) this._setCirc(Math.PI * view.pipe_od_mm);
    const up = view.clock_view === 'upstream';
    if (up !== this.upstream) { this.upstream = up; this.dirty.view = true; }
    this.dirty.probe = true;
  }

  _setCirc(c) {
    if (Math.abs(c - this.circ) < 1e-6) return;
    this.circ = c;
    this.svg.dataset.circumferenceMm = c.toFixed(3);
    this.dirty.content = this.dirty.cells = true;
    if (!this.userMoved) this.fit(false);
  }

  async setGrid(payload) {
    if (!payload || payload.format !== 'cpe-coverage-grid') return;
    const seq = ++this._gridSeq;
    const g = await decodeGrid(payload);
    if (seq !== this._gridSeq) return;  // a newer one came while decoding
    this.grid = g;
    this._setCirc(g.circ);
    this.svg.dataset.circumferenceMm = g.circ.toFixed(3);
    this.dirty.cells = this.dirty.content = true;
    this._maybeRefit();
  }

  setCoverage(record) {
    this.coverage = record;
    this.dirty.content = true;
    this._maybeRefit();
  }

  setTrail(pieces) {
    for (const p of this.pieces) p.node.remove();
    this.pieces = [];
    for (const p of pieces || []) {
      const pts = p.axial_mm.map((x, k) => [x, p.omega_deg[k]]);
      this._newPiece(p.track, pts);
    }
  }

  _newPiece(track, pts) {
    const node = el('polyline', { class: `trail t${((track % PALETTE) + PALETTE) % PALETTE}`, 'data-track': track });
    this.trails.append(node);
    const piece = { track, pts, node, dirty: true };
    this.pieces.push(piece);
    return piece;
  }

  /** New path points from a pose batch: [track, axial_mm, omega_deg, starts_a_new_piece]. */
  addTrail(points) {
    for (const [track, x, w, fresh] of points) {
      let p = this.pieces[this.pieces.length - 1];
      if (!p || fresh || p.track !== track) p = this._newPiece(track, []);
      else if (p.pts.length >= TRAIL_CHUNK) {
        // go on in a new polyline from the last point: a redraw then repaints a small box,
        // not the whole length of a 10 m track (and the covered cells under it)
        p = this._newPiece(track, [p.pts[p.pts.length - 1]]);
      }
      p.pts.push([x, w]);
      p.dirty = true;
    }
  }

  setPose(pose) {
    this.pose = pose;
    this.dirty.probe = true;
    if (pose && typeof pose.axial_mm === 'number' && this.view) {
      const [X] = this.toScreen(pose.axial_mm, 0);
      const p = this.plot;
      if (this.follow && (X < p.x + 0.2 * p.w || X > p.x + 0.8 * p.w)) {
        this.view.tx += p.x + p.w / 2 - X;
        this.dirty.view = true;
      } else if (!this.userMoved && (X < p.x || X > p.x + p.w)) {
        this.fit(false);
      }
    }
  }

  // ------------------------------------------------------------------ view

  toScreen(x, yMm) {
    const v = this.view;
    return [x * v.sx + v.tx, yMm * v.sy + v.ty];
  }

  degToMm(w) { return (w / 360) * this.circ; }

  extent() {
    const xs = [];
    const g = this.grid;
    if (g && g.cols) xs.push(g.x0, g.x0 + g.cols * g.ac);
    const c = this.coverage;
    if (c && c.roi) xs.push(c.roi.axial_min_mm, c.roi.axial_max_mm);
    if (c) for (const t of c.tracks || []) xs.push(t.axial_min_mm, t.axial_max_mm);
    for (const p of this.pieces) for (const [x] of p.pts) xs.push(x);
    if (this.pose && typeof this.pose.axial_mm === 'number') xs.push(this.pose.axial_mm);
    const f = xs.filter((v) => typeof v === 'number' && Number.isFinite(v));
    if (!f.length) return [-100, 500];
    let lo = Math.min(...f), hi = Math.max(...f);
    const pad = Math.max(20, 0.05 * (hi - lo));
    lo -= pad; hi += pad;
    if (hi - lo < 200) { const m = (lo + hi) / 2; lo = m - 100; hi = m + 100; }
    return [lo, hi];
  }

  _maybeRefit() {
    if (this.userMoved) return;
    const [lo, hi] = this.extent();
    const e = this._extent;
    if (!e || lo < e[0] || hi > e[1] || hi - lo < 0.6 * (e[1] - e[0])) this.fit(false);
  }

  fit(byUser = true) {
    const [lo, hi] = this.extent();
    this._extent = [lo, hi];
    const p = this.plot;
    const sx = p.w / (hi - lo), sy = p.h / this.circ;
    this.view = { sx, sy, tx: p.x - lo * sx, ty: p.y };
    if (byUser) this.userMoved = false;
    this.dirty.view = true;
  }

  /** Zoom to what was scanned: the region of interest (or the tracks), keeping 12:00 unwrapped. */
  fitScan() {
    const c = this.coverage;
    const box = c && (c.roi || (c.tracks && c.tracks[0]));
    if (!box) { this.fit(true); return; }
    const ws = [];
    for (const b of [c.roi, ...(c.tracks || [])]) {
      if (b && Number.isFinite(b.omega_min_deg)) for (const [y0, y1] of arcPieces(b.omega_min_deg, b.omega_max_deg)) ws.push(y0, y1);
    }
    const [lo, hi] = this.extent();
    let w0 = Math.min(...ws), w1 = Math.max(...ws);
    const pad = Math.max(10, 0.15 * (w1 - w0));
    w0 = Math.max(0, w0 - pad); w1 = Math.min(360, w1 + pad);
    const p = this.plot;
    const sx = p.w / (hi - lo), sy = p.h / this.degToMm(w1 - w0);
    this.view = { sx, sy, tx: p.x - lo * sx, ty: p.y - this.degToMm(w0) * sy };
    this.userMoved = true;
    this.dirty.view = true;
  }

  zoomAt(px, py, f) {
    if (!this.view) return;
    const v = this.view, p = this.plot;
    const minS = (p.h / this.circ) * 0.5, maxS = 60;
    const nsy = Math.min(maxS, Math.max(minS, v.sy * f));
    f = nsy / v.sy;
    const wx = (px - v.tx) / v.sx, wy = (py - v.ty) / v.sy;
    v.sx *= f; v.sy *= f;
    v.tx = px - wx * v.sx; v.ty = py - wy * v.sy;
    this._clamp();
    this.userMoved = true;
    this.dirty.view = true;
  }

  panBy(dx, dy) {
    this.view.tx += dx; this.view.ty += dy;
    this._clamp();
    this.userMoved = true;
    this.dirty.view = true;
  }

  _clamp() {
    const v = this.view, p = this.plot;
    const hgt = v.sy * this.circ;
    if (hgt <= p.h) v.ty = Math.min(Math.max(v.ty, p.y), p.y + p.h - hgt);
    else v.ty = Math.min(p.y, Math.max(v.ty, p.y + p.h - hgt));
  }

  // ------------------------------------------------------------------ drawing

  /** Redraw what changed; returns true when anything was drawn. */
  render() {
    const d = this.dirty;
    if (!this.view) return false;
    let drawn = false;
    if (d.cells) { this._drawCells(); d.cells = false; drawn = true; }
    if (d.content) { this._drawContent(); d.content = false; d.view = true; drawn = true; }
    for (const p of this.pieces) {
      if (p.dirty) {
        p.node.setAttribute('points', p.pts.map(([x, w]) => `${x.toFixed(1)},${this.degToMm(w).toFixed(1)}`).join(' '));
        p.dirty = false;
        drawn = true;
      }
    }
    if (d.view) {
      const v = this.view;
      this.world.setAttribute('transform', `matrix(${v.sx} 0 0 ${v.sy} ${v.tx} ${v.ty})`);
      this._drawAxes();
      this._drawLabels();
      d.view = false;
      d.probe = true;
      drawn = true;
    }
    if (d.probe) { this._drawProbe(); d.probe = false; drawn = true; }
    return drawn;
  }

  _drawCells() {
    const g = this.grid;
    const x0 = g ? g.x0 : 0, x1 = g ? g.x0 + g.cols * g.ac : 0;
    this.pipe.setAttribute('x', Math.min(x0, -1e5));
    this.pipe.setAttribute('width', 2e5 + Math.max(0, x1 - x0));
    this.pipe.setAttribute('y', 0);
    this.pipe.setAttribute('height', this.circ);
    if (!g) { this.cells.replaceChildren(); this._drawn = null; return; }
    // The covered cells as one path per tile of TILE columns; a new grid of the same shape
    // redraws only the tiles whose bits changed (the probe paints a few at a time).
    const prev = this._drawn;
    const same = prev && prev.rows === g.rows && prev.cols === g.cols && prev.x0 === g.x0 && prev.nodes.length;
    const nTiles = Math.ceil(g.cols / TILE);
    let dirty;
    if (same) {
      dirty = new Uint8Array(nTiles);
      const a = prev.bits, b = g.bits, n = Math.min(a.length, b.length);
      for (let i = 0; i < n; i++) {
        if (a[i] !== b[i]) {
          for (let k = 8 * i; k < 8 * i + 8; k++) dirty[Math.floor((k % g.cols) / TILE)] = 1;
        }
      }
    } else {
      this.cells.replaceChildren();
      dirty = new Uint8Array(nTiles).fill(1);
    }
    const nodes = same ? prev.nodes : [];
    let total = 0;
    for (let t = 0; t < nTiles; t++) {
      if (!same) nodes.push(this.cells.appendChild(el('path', { class: 'cells', 'data-tile': t, d: '' })));
      if (dirty[t]) {
        const [d, n] = runsPath(g, 0, g.rows, t * TILE, (t + 1) * TILE, 1);
        nodes[t].setAttribute('d', d);
        nodes[t].dataset.cells = n;
      }
      total += Number(nodes[t].dataset.cells || 0);
    }
    this._drawn = { rows: g.rows, cols: g.cols, x0: g.x0, bits: g.bits, nodes };
    this.cells.dataset.coveredCells = total;
    this.cells.dataset.gridTs = g.t_s ?? '';
    this.cells.dataset.tilesRedrawn = dirty.reduce((a, b) => a + b, 0);
  }

  _rects(parent, cls, a0, a1, w0, w1, attrs = {}) {
    const out = [];
    for (const [y0, y1] of arcPieces(w0, w1)) {
      const r = el('rect', {
        class: cls, x: a0, width: Math.max(0, a1 - a0),
        y: this.degToMm(y0), height: this.degToMm(y1 - y0), ...attrs,
      });
      parent.append(r);
      out.push(r);
    }
    return out;
  }

  _drawContent() {
    const c = this.coverage || {};
    this.roi.replaceChildren();
    this.trackBoxes.replaceChildren();
    this.gapBoxes.replaceChildren();
    this.gapFill.replaceChildren();
    if (c.roi) this._rects(this.roi, 'roi', c.roi.axial_min_mm, c.roi.axial_max_mm, c.roi.omega_min_deg, c.roi.omega_max_deg);
    for (const t of c.tracks || []) {
      if (![t.axial_min_mm, t.axial_max_mm, t.omega_min_deg, t.omega_max_deg].every(Number.isFinite)) continue;
      const g = el('g', { class: 'track', 'data-track': t.index });
      this._rects(g, `track-box t${t.index % PALETTE}`, t.axial_min_mm, t.axial_max_mm, t.omega_min_deg, t.omega_max_deg);
      this.trackBoxes.append(g);
    }
    (c.gaps || []).forEach((gp, i) => {
      const g = el('g', {
        class: 'gap', 'data-index': i + 1,
        'data-omega-min': gp.omega_min_deg, 'data-omega-max': gp.omega_max_deg,
        'data-axial-min': gp.axial_min_mm, 'data-axial-max': gp.axial_max_mm,
        'data-clock-from': gp.clock_from, 'data-clock-to': gp.clock_to, 'data-area-mm2': gp.area_mm2,
      });
      g.append(el('title', { text: `gap ${i + 1}: ${gp.clock_from}–${gp.clock_to}, axial ${Math.round(gp.axial_min_mm)}–${Math.round(gp.axial_max_mm)} mm` }));
      this._rects(g, 'gap-box', gp.axial_min_mm, gp.axial_max_mm, gp.omega_min_deg, gp.omega_max_deg);
      this.gapBoxes.append(g);
      const grid = this.grid;
      if (grid) {  // the uncovered cells inside the gap's box, shaded (as cpe plot does)
        const c0 = Math.floor((gp.axial_min_mm - grid.x0) / grid.ac + 1e-6);
        const c1 = Math.ceil((gp.axial_max_mm - grid.x0) / grid.ac - 1e-6);
        for (const [y0, y1] of arcPieces(gp.omega_min_deg, gp.omega_max_deg)) {
          const r0 = Math.round((y0 / 360) * grid.rows), r1 = Math.round((y1 / 360) * grid.rows);
          const [dpath] = runsPath(grid, r0, r1, c0, c1, 0);
          this.gapFill.append(el('path', { class: 'gap-fill', d: dpath, 'data-gap': i + 1 }));
        }
      }
    });
  }

  _drawLabels() {
    const c = this.coverage || {};
    this.overlay.replaceChildren();
    const p = this.plot;
    const inside = (X, Y) => X >= p.x - 5 && X <= p.x + p.w + 5 && Y >= p.y - 5 && Y <= p.y + p.h + 5;
    for (const t of c.tracks || []) {
      if (![t.axial_min_mm, t.omega_min_deg].every(Number.isFinite)) continue;
      const [X, Y] = this.toScreen(t.axial_min_mm, this.degToMm(arcPieces(t.omega_min_deg, t.omega_max_deg)[0][0]));
      const lx = Math.max(X + 3, p.x + 3), ly = Math.max(Y + 14, p.y + 14);
      if (inside(lx, ly)) this.overlay.append(el('text', { class: `track-label t${t.index % PALETTE}`, x: lx, y: ly, text: String(t.index), 'data-track': t.index }));
    }
    (c.gaps || []).forEach((gp, i) => {
      const [y0, y1] = arcPieces(gp.omega_min_deg, gp.omega_max_deg)[0];
      const [X0, Y0] = this.toScreen(gp.axial_min_mm, this.degToMm(y0));
      const [X1, Y1] = this.toScreen(gp.axial_max_mm, this.degToMm(y1));
      const X = Math.min(Math.max((X0 + X1) / 2, p.x + 70), p.x + p.w - 70), Y = (Y0 + Y1) / 2;
      if (!inside(X, Y) || i >= 12) return;
      const text = `gap ${i + 1}: ${gp.clock_from}–${gp.clock_to}`;
      const w = 7 * text.length;
      this.overlay.append(
        el('rect', { class: 'gap-label-bg', x: X - w / 2 - 3, y: Y - 9, width: w + 6, height: 17, rx: 3 }),
        el('text', { class: 'gap-label', x: X, y: Y + 4, 'text-anchor': 'middle', text, 'data-gap': i + 1 }),
      );
    });
  }

  _drawAxes() {
    const a = this.axes, p = this.plot, v = this.view;
    a.replaceChildren();
    a.append(el('rect', { class: 'frame', x: p.x, y: p.y, width: p.w, height: p.h }));
    // clock axis (left): h:mm and degrees
    const ppd = (v.sy * this.circ) / 360;
    const step = [...CLOCK_STEPS].reverse().find((s) => s * ppd >= MIN_LABEL_PX) || 90;
    const wTop = ((p.y - v.ty) / v.sy / this.circ) * 360, wBot = ((p.y + p.h - v.ty) / v.sy / this.circ) * 360;
    for (let w = Math.max(0, Math.ceil(wTop / step) * step); w <= Math.min(360, wBot) + 1e-9; w += step) {
      const Y = this.degToMm(w) * v.sy + v.ty;
      const noon = w % 360 === 0;
      a.append(el('line', { class: noon ? 'noon' : 'grid', x1: p.x, x2: p.x + p.w, y1: Y, y2: Y }));
      a.append(el('line', { class: 'tick', x1: p.x - 5, x2: p.x, y1: Y, y2: Y }));
      const deg = Number.isInteger(w) ? w : w.toFixed(1);
      a.append(el('text', { x: p.x - 8, y: Y + 4, 'text-anchor': 'end', text: `${clockString(w, this.upstream)}  ${deg}°`, 'data-omega': w }));
    }
    a.append(el('text', {
      class: 'title', transform: `translate(14 ${p.y + p.h / 2}) rotate(-90)`, 'text-anchor': 'middle',
      text: `clock (h:mm, ω deg)${this.upstream ? ', looking upstream' : ''}`,
    }));
    // axial axis (bottom)
    const stepMm = niceStep(80 / v.sx);
    const x0 = (p.x - v.tx) / v.sx, x1 = (p.x + p.w - v.tx) / v.sx;
    for (let x = Math.ceil(x0 / stepMm) * stepMm; x <= x1; x += stepMm) {
      const X = x * v.sx + v.tx;
      a.append(el('line', { class: 'tick', x1: X, x2: X, y1: p.y + p.h, y2: p.y + p.h + 5 }));
      a.append(el('text', { x: X, y: p.y + p.h + 18, 'text-anchor': 'middle', text: String(Math.round(x * 100) / 100) }));
    }
    a.append(el('text', { class: 'title', x: p.x + p.w / 2, y: p.y + p.h + 36, 'text-anchor': 'middle', text: 'axial (mm)' }));
  }

  _drawProbe() {
    const L = this.probeLayer;
    L.replaceChildren();
    const pose = this.pose;
    if (!pose || typeof pose.omega_deg !== 'number' || !this.view) return;
    const p = this.plot;
    const y = this.degToMm(pose.omega_deg);
    if (typeof pose.axial_mm !== 'number') {  // no encoder: the clock position only
      const [, Y] = this.toScreen(0, y);
      L.append(el('line', { class: 'footprint lifted', x1: p.x, x2: p.x + p.w, y1: Y, y2: Y }));
      L.append(el('text', { class: 'gap-label', x: p.x + 8, y: Y - 6, text: 'no axial position (no encoder)' }));
      return;
    }
    const a = ((pose.alpha_deg || 0) * Math.PI) / 180;
    const bx = [Math.cos(a), -Math.sin(a)], by = [-Math.sin(a), -Math.cos(a)];  // body x, y on the chart (axial, arc down)
    const [ox, oy] = this.footprintOffset;
    const cx = pose.axial_mm + ox * bx[0] + oy * by[0], cy = y + ox * bx[1] + oy * by[1];
    const hw = this.footprintWidth / 2;
    const e1 = this.toScreen(cx + hw * by[0], cy + hw * by[1]);
    const e2 = this.toScreen(cx - hw * by[0], cy - hw * by[1]);
    const m = this.toScreen(pose.axial_mm, y);
    const len = Math.max(30, hw);
    const tip = this.toScreen(pose.axial_mm + len * bx[0], y + len * bx[1]);
    const lifted = pose.on_pipe === false || pose.quality === 'lost';
    L.append(el('line', { class: `footprint${lifted ? ' lifted' : ''}`, x1: e1[0], y1: e1[1], x2: e2[0], y2: e2[1], id: 'map-footprint' }));
    // heading arrow (body x) in screen space
    const dx = tip[0] - m[0], dy = tip[1] - m[1], n = Math.hypot(dx, dy) || 1;
    const ux = dx / n, uy = dy / n, h = 9;
    L.append(el('line', { class: 'heading', x1: m[0], y1: m[1], x2: tip[0], y2: tip[1] }));
    L.append(el('polygon', {
      class: 'heading',
      points: `${tip[0]},${tip[1]} ${tip[0] - h * ux + 0.5 * h * uy},${tip[1] - h * uy - 0.5 * h * ux} ${tip[0] - h * ux - 0.5 * h * uy},${tip[1] - h * uy + 0.5 * h * ux}`,
    }));
    L.append(el('circle', {
      class: 'probe-m', cx: m[0], cy: m[1], r: 5, id: 'map-probe-m',
      'data-axial-mm': pose.axial_mm, 'data-omega-deg': pose.omega_deg,
    }));
  }

  // ------------------------------------------------------------------ downloads

  /** The map as a standalone SVG document (styles embedded). */
  svgText(css) {
    this.render();
    const clone = this.svg.cloneNode(true);
    clone.setAttribute('xmlns', 'http://www.w3.org/2000/svg');
    clone.setAttribute('width', this.size.w);
    clone.setAttribute('height', this.size.h);
    const style = document.createElementNS('http://www.w3.org/2000/svg', 'style');
    style.textContent = css;
    clone.insertBefore(style, clone.firstChild);
    const bg = document.createElementNS('http://www.w3.org/2000/svg', 'rect');
    bg.setAttribute('width', '100%'); bg.setAttribute('height', '100%'); bg.setAttribute('fill', '#ffffff');
    clone.insertBefore(bg, style.nextSibling);
    return new XMLSerializer().serializeToString(clone);
  }

  /** The map as a PNG blob, drawn by the browser from the SVG (scale x the page's size). */
  async pngBlob(css, scale = 2) {
    const text = this.svgText(css);
    const url = URL.createObjectURL(new Blob([text], { type: 'image/svg+xml' }));
    try {
      const img = new Image();
      await new Promise((ok, bad) => { img.onload = ok; img.onerror = () => bad(new Error('the SVG did not render')); img.src = url; });
      const canvas = document.createElement('canvas');
      canvas.width = this.size.w * scale; canvas.height = this.size.h * scale;
      const ctx = canvas.getContext('2d');
      ctx.scale(scale, scale);
      ctx.drawImage(img, 0, 0, this.size.w, this.size.h);
      return await new Promise((ok) => canvas.toBlob(ok, 'image/png'));
    } finally {
      URL.revokeObjectURL(url);
    }
  }
}
