// cpe view: the clock face, the pipe's cross-section as the inspector sees it
// (looking downstream by default: omega = 90 deg is 3 o'clock, on the right; looking
// upstream mirrors it).  The probe at omega with its 1-sigma as an arc, and around the
// rim the clock sectors covered (blue) and the gaps (red) at the probe's axial position.
import { el } from './common.js';
import { arcPieces } from './map.js';

const C = 100, R = 78;

export class ClockFace {
  constructor(svg) {
    this.svg = svg;
    this.upstream = false;
    svg.replaceChildren();
    svg.append(el('circle', { class: 'face-bg', cx: C, cy: C, r: R + 4 }));
    svg.append(el('circle', { class: 'face-pipe', cx: C, cy: C, r: R - 12 }));
    this.coverRing = el('g', { id: 'face-coverage' });
    svg.append(this.coverRing);
    svg.append(el('circle', { class: 'face-rim', cx: C, cy: C, r: R }));
    this.ticks = el('g');
    svg.append(this.ticks);
    this.sigma = el('path', { class: 'face-sigma', id: 'face-sigma' });
    this.hand = el('line', { class: 'face-hand', x1: C, y1: C, x2: C, y2: C });
    this.probe = el('circle', { class: 'face-probe', r: 7, cx: C, cy: C - R, id: 'face-probe' });
    this.text = el('text', { class: 'face-text', x: C, y: C + 4 });
    svg.append(this.sigma, this.hand, this.probe, this.text);
    this._drawTicks();
  }

  setUpstream(up) {
    if (up === this.upstream) return;
    this.upstream = up;
    this._drawTicks();
  }

  /** Point at angle w (deg, omega) and radius r on the face. */
  xy(w, r) {
    const a = (w * Math.PI) / 180;
    return [C + (this.upstream ? -1 : 1) * r * Math.sin(a), C - r * Math.cos(a)];
  }

  arc(w0, w1, r) {
    // clockwise in omega; on the face that is clockwise looking downstream, counter-clockwise upstream
    const [x0, y0] = this.xy(w0, r), [x1, y1] = this.xy(w1, r);
    const large = ((((w1 - w0) % 360) + 360) % 360) > 180 ? 1 : 0;
    const sweep = this.upstream ? 0 : 1;
    if (Math.abs(w1 - w0) >= 359.99) {
      const [xm, ym] = this.xy(w0 + 180, r);
      return `M${x0} ${y0}A${r} ${r} 0 0 ${sweep} ${xm} ${ym}A${r} ${r} 0 0 ${sweep} ${x0} ${y0}`;
    }
    return `M${x0.toFixed(2)} ${y0.toFixed(2)}A${r} ${r} 0 ${large} ${sweep} ${x1.toFixed(2)} ${y1.toFixed(2)}`;
  }

  _drawTicks() {
    this.ticks.replaceChildren();
    for (let h = 0; h < 12; h++) {
      const [x0, y0] = this.xy(30 * h, R - 6), [x1, y1] = this.xy(30 * h, R);
      this.ticks.append(el('line', { class: 'face-tick', x1: x0, y1: y0, x2: x1, y2: y1 }));
    }
    for (const [label, w] of [['12', 0], ['3', 90], ['6', 180], ['9', 270]]) {
      // the labels follow the face as displayed: 3 o'clock is on the right either way
      const shown = this.upstream ? 360 - w : w;
      const [x, y] = this.xy(shown, R + 13);
      this.ticks.append(el('text', { class: 'face-label', x, y, text: label }));
    }
  }

  /** The probe at omega (deg) with sigma (deg). */
  setPose(omega, sigma, lifted) {
    if (typeof omega !== 'number') {
      this.probe.setAttribute('visibility', 'hidden');
      this.hand.setAttribute('visibility', 'hidden');
      this.sigma.setAttribute('d', '');
      return;
    }
    const [x, y] = this.xy(omega, R);
    this.probe.setAttribute('visibility', 'visible');
    this.hand.setAttribute('visibility', 'visible');
    this.probe.setAttribute('cx', x.toFixed(2));
    this.probe.setAttribute('cy', y.toFixed(2));
    this.probe.dataset.omegaDeg = omega;
    this.probe.classList.toggle('lifted', !!lifted);
    const [hx, hy] = this.xy(omega, R - 14);
    this.hand.setAttribute('x2', hx.toFixed(2));
    this.hand.setAttribute('y2', hy.toFixed(2));
    const s = typeof sigma === 'number' && Number.isFinite(sigma) ? Math.min(sigma, 179) : 0;
    this.sigma.setAttribute('d', s > 0 ? this.arc(omega - s, omega + s, R) : '');
    this.sigma.dataset.sigmaDeg = s;
  }

  /** Covered sectors [[w0, w1], ...] and gap sectors at the probe's axial position. */
  setCoverage(coveredArcs, gapArcs) {
    this.coverRing.replaceChildren();
    for (const [w0, w1] of coveredArcs) this.coverRing.append(el('path', { class: 'face-covered', d: this.arc(w0, w1, R - 5) }));
    for (const [w0, w1] of gapArcs) {
      for (const [a, b] of arcPieces(w0, w1)) this.coverRing.append(el('path', { class: 'face-gap', d: this.arc(a, b, R - 5) }));
    }
  }
}
