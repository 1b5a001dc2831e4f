'use strict';
// The skeleton player: joint positions from the server's forward kinematics
// (GET .../clips/{id}/positions or POST /positions), drawn on a 2-D canvas
// with a perspective projection and an orbit camera. The same class draws
// the large players and the small previews of search results.
//
// A player may be given a range of the clip (`setRange`, in the clip's own
// frames, end exclusive): it then plays only that range, looping, and its
// timeline shows it as a band. Dragging on the strip under the timeline
// selects a range. For tests and styles the host element carries
// data-frame (the shown frame), data-source-frame (that frame in the
// clip's own frames), data-range-start and data-range-end.

const Player = (() => {
  // One animation loop for every player on the page, so fifty previews cost
  // one requestAnimationFrame callback, not fifty.
  const live = new Set();
  let last = null;
  function tick(now) {
    const dt = last === null ? 0 : Math.min((now - last) / 1000, 0.25);
    last = now;
    for (const p of live) p.advance(dt);
    requestAnimationFrame(tick);
  }
  requestAnimationFrame(tick);

  const COLOURS = { l: '#5ab0ff', r: '#ffa24d', c: '#e8eef5' };

  // Left and right by the usual naming schemes: UpperArm_L, LeftArm,
  // LHipJoint, lhumerus, l_knee.
  function side(name) {
    for (const [s, word, letter] of [['l', 'left', 'l'], ['r', 'right', 'r']]) {
      const lower = name.toLowerCase();
      if (lower.includes(word)) return s;
      const L = letter.toUpperCase();
      if (new RegExp(`(^|[_.\\s-])[${L}${letter}]($|[_.\\s-])`).test(name)) return s;
      if (new RegExp(`^${L}(?=[A-Z])`).test(name)) return s;
      if (new RegExp(`^${letter}(?=(humerus|radius|wrist|hand|femur|tibia|foot|toes|clavicle|finger|thumb|shoulder|elbow|knee|hip|ankle))`).test(name)) return s;
    }
    return 'c';
  }

  /**
   * Gives a canvas as many pixels as it shows on screen (sharp on HiDPI
   * screens); `resized` says whether its drawing was cleared by that.
   */
  function fitCanvas(c) {
    const dpr = window.devicePixelRatio || 1;
    const w = Math.max(1, Math.round(c.clientWidth * dpr));
    const h = Math.max(1, Math.round(c.clientHeight * dpr));
    const resized = c.width !== w || c.height !== h;
    if (resized) {
      c.width = w;
      c.height = h;
    }
    return { w, h, dpr, resized };
  }

  // 1, 2 or 5 times a power of ten: a floor grid step a person reads as round.
  function niceStep(x) {
    const p = 10 ** Math.floor(Math.log10(x));
    const m = x / p;
    return (m < 1.5 ? 1 : m < 3.5 ? 2 : m < 7.5 ? 5 : 10) * p;
  }

  // The motion prepared once per clip: Y-up points per frame (joints then
  // End Sites), bones as index pairs, the body root's track, the scale.
  function prepare(d) {
    const nj = d.joints.length;
    const ns = d.end_sites.length;
    const n = nj + ns;
    const frames = d.positions.length;
    const hasParent = (p) => p !== null && p !== undefined;
    // The body root: the first joint with two or more children (the
    // pelvis). Joints above it are placeholders (Bandai's joint_Root stays
    // at the origin while the actor walks away), so only the body root and
    // what hangs below it is drawn and measured.
    const kids = new Array(nj).fill(0);
    d.parents.forEach((p) => {
      if (hasParent(p)) kids[p] += 1;
    });
    const root = Math.max(0, kids.findIndex((k) => k >= 2));
    const body = d.parents.map(() => false);
    body[root] = true;
    d.parents.forEach((p, j) => {
      if (j > root && hasParent(p)) body[j] = body[p];
    });
    const shown = body.concat(d.end_sites.map((p) => body[p]));
    // BVH is Y-up by convention, but some files are Z-up. The body root to
    // the head in the first frame points up; without a joint named Head,
    // the axis along which the first pose is clearly taller is up (not X:
    // a T-pose is as wide as it is tall).
    const at = (j, a) => d.positions[0][3 * j + a];
    const head = d.joints.findIndex((name, j) => body[j] && /head/i.test(name));
    let zUp;
    if (head > root) {
      zUp = Math.abs(at(head, 2) - at(root, 2)) > Math.abs(at(head, 1) - at(root, 1));
    } else {
      const ext = [1, 2].map((a) => {
        const v = d.joints.map((_, j) => at(j, a)).filter((_, j) => body[j]);
        return Math.max(...v) - Math.min(...v);
      });
      zUp = ext[1] > 1.2 * ext[0];
    }
    const pts = new Float32Array(frames * n * 3);
    const put = (f, i, x, y, z) => {
      const o = (f * n + i) * 3;
      pts[o] = x;
      pts[o + 1] = zUp ? z : y;
      pts[o + 2] = zUp ? -y : z;
    };
    for (let f = 0; f < frames; f++) {
      const p = d.positions[f];
      const e = d.end_site_positions[f] || [];
      for (let j = 0; j < nj; j++) put(f, j, p[3 * j], p[3 * j + 1], p[3 * j + 2]);
      for (let s = 0; s < ns; s++) put(f, nj + s, e[3 * s], e[3 * s + 1], e[3 * s + 2]);
    }
    const bones = [];
    d.parents.forEach((p, j) => {
      if (hasParent(p) && body[j] && body[p]) bones.push([p, j]);
    });
    d.end_sites.forEach((p, s) => {
      if (body[p]) bones.push([p, nj + s]);
    });
    const sides = d.joints.map((name) => side(name)).concat(d.end_sites.map((p) => side(d.joints[p])));
    let ground = Infinity;
    let top = -Infinity;
    let size = 0;
    for (let f = 0; f < frames; f++) {
      const lo = [Infinity, Infinity, Infinity];
      const hi = [-Infinity, -Infinity, -Infinity];
      for (let i = 0; i < n; i++) {
        if (!shown[i]) continue;
        for (let a = 0; a < 3; a++) {
          const v = pts[(f * n + i) * 3 + a];
          if (v < lo[a]) lo[a] = v;
          if (v > hi[a]) hi[a] = v;
        }
      }
      ground = Math.min(ground, lo[1]);
      top = Math.max(top, hi[1]);
      size = Math.max(size, hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]);
    }
    if (!Number.isFinite(size) || size <= 0) size = 1;
    return { n, nj, frames, pts, bones, sides, shown, root, ground, top, size, zUp };
  }

  class Player {
    /**
     * host: an element to fill. options.compact: a preview without controls
     * that plays on its own and leaves clicks to its container.
     * options.onFrame(frame, seconds) is called whenever the shown frame changes;
     * options.onRange(range) whenever the range changes (null: the whole clip).
     */
    constructor(host, options = {}) {
      this.compact = !!options.compact;
      this.onFrame = options.onFrame || null;
      this.onRange = options.onRange || null;
      this.host = host;
      host.classList.add('player', this.compact ? 'player-compact' : 'player-full');
      this.canvas = document.createElement('canvas');
      this.canvas.className = 'player-canvas';
      this.ctx = this.canvas.getContext('2d');
      host.append(this.canvas);
      this.data = null;
      this.motion = null;
      this.range = null; // {start, end}: frames of the clip, end exclusive
      this.time = 0;
      this.frame = -1;
      this.playing = true;
      this.dirty = true;
      this.resetCamera();
      if (!this.compact) this.buildControls(options.empty || 'Nothing to play yet');
      new ResizeObserver(() => {
        this.dirty = true;
      }).observe(this.canvas);
      live.add(this);
    }

    buildControls(empty) {
      const c = this.canvas;
      c.tabIndex = 0;
      c.setAttribute('role', 'img');
      this.bar = document.createElement('div');
      this.bar.className = 'player-controls';
      this.button = document.createElement('button');
      this.button.type = 'button';
      this.button.className = 'play';
      this.button.addEventListener('click', () => this.toggle());
      this.scrub = document.createElement('input');
      this.scrub.type = 'range';
      this.scrub.min = '0';
      this.scrub.step = '1';
      this.scrub.value = '0';
      this.scrub.className = 'scrub';
      this.scrub.setAttribute('aria-label', 'Time (frame)');
      this.scrub.addEventListener('input', () => {
        this.pause();
        this.seek(Number(this.scrub.value));
      });
      this.clock = document.createElement('output');
      this.clock.className = 'clock';
      // Under the scrubber, a strip as long as the clip: the range's band
      // and the current frame's mark; dragging on it selects a range.
      this.track = document.createElement('div');
      this.track.className = 'range-track';
      this.track.title = 'Drag to select a range of the clip';
      this.band = document.createElement('div');
      this.band.className = 'range-band';
      this.band.hidden = true;
      this.head = document.createElement('div');
      this.head.className = 'range-head';
      this.track.append(this.band, this.head);
      const timeline = document.createElement('div');
      timeline.className = 'timeline';
      timeline.append(this.scrub, this.track);
      this.bar.append(this.button, timeline, this.clock);
      this.dragRange();
      this.empty = document.createElement('p');
      this.empty.className = 'player-empty';
      this.empty.textContent = empty;
      this.host.append(this.bar, this.empty);
      this.showState();

      let drag = null;
      c.addEventListener('pointerdown', (e) => {
        drag = { x: e.clientX, y: e.clientY };
        c.setPointerCapture(e.pointerId);
      });
      c.addEventListener('pointermove', (e) => {
        if (!drag) return;
        this.turn((e.clientX - drag.x) * 0.01, (e.clientY - drag.y) * 0.01);
        drag = { x: e.clientX, y: e.clientY };
      });
      const end = () => {
        drag = null;
      };
      c.addEventListener('pointerup', end);
      c.addEventListener('pointercancel', end);
      c.addEventListener(
        'wheel',
        (e) => {
          e.preventDefault();
          this.zoomBy(e.deltaY < 0 ? 1.1 : 1 / 1.1);
        },
        { passive: false },
      );
      c.addEventListener('keydown', (e) => {
        const keys = {
          ArrowLeft: () => this.turn(-0.15, 0),
          ArrowRight: () => this.turn(0.15, 0),
          ArrowUp: () => this.turn(0, -0.1),
          ArrowDown: () => this.turn(0, 0.1),
          '+': () => this.zoomBy(1.15),
          '=': () => this.zoomBy(1.15),
          '-': () => this.zoomBy(1 / 1.15),
          ' ': () => this.toggle(),
          k: () => this.toggle(),
          ',': () => this.step(-1),
          '.': () => this.step(1),
          Home: () => this.resetCamera(),
          0: () => this.resetCamera(),
        };
        const act = keys[e.key];
        if (act) {
          e.preventDefault();
          act();
        }
      });
    }

    /** Range selection by dragging on the strip; a click without a drag seeks. */
    dragRange() {
      const t = this.track;
      let sel = null;
      t.addEventListener('pointerdown', (e) => {
        if (!this.motion) return;
        e.preventDefault();
        t.setPointerCapture(e.pointerId);
        sel = { x: e.clientX, anchor: this.sourceFrameAt(e.clientX), moved: false };
      });
      t.addEventListener('pointermove', (e) => {
        if (!sel) return;
        if (!sel.moved && Math.abs(e.clientX - sel.x) > 3) {
          sel.moved = true;
          this.pause();
        }
        if (!sel.moved) return;
        // The frame under the pointer is shown while dragging.
        const f = this.sourceFrameAt(e.clientX);
        this.setRange({ start: Math.min(sel.anchor, f), end: Math.max(sel.anchor, f) });
        this.seekSource(Math.min(f, this.data.source_frames - 1));
      });
      const end = (e) => {
        if (!sel) return;
        if (!sel.moved && e.type === 'pointerup') {
          this.pause();
          this.seekSource(sel.anchor);
        } else if (this.range) {
          this.seekSource(this.range.start);
          this.play();
        }
        sel = null;
      };
      t.addEventListener('pointerup', end);
      t.addEventListener('pointercancel', end);
    }

    /** The clip's frame under a client x on the strip. */
    sourceFrameAt(x) {
      const r = this.track.getBoundingClientRect();
      const u = r.width > 0 ? Math.max(0, Math.min(1, (x - r.left) / r.width)) : 0;
      return Math.round(u * this.data.source_frames);
    }

    /** Every stride-th frame of the clip is shown. */
    get stride() {
      return (this.data && this.data.stride) || 1;
    }

    /** The shown frame on screen, in the clip's own frames. */
    get sourceFrame() {
      return Math.max(0, this.frame) * this.stride;
    }

    /**
     * The shown frames the player loops over, [lo, hi): the range's, or
     * every frame. A range shorter than one stride shows the nearest frame.
     */
    span() {
      const n = this.motion.frames;
      if (!this.range) return [0, n];
      const lo = Math.min(n - 1, Math.ceil(this.range.start / this.stride));
      const hi = Math.max(lo + 1, Math.min(n, Math.ceil(this.range.end / this.stride)));
      return [lo, hi];
    }

    /**
     * Plays only frames start..end (the clip's own frames, end exclusive)
     * from now on, looping; null plays the whole clip again.
     */
    setRange(range) {
      let r = null;
      if (range && this.motion) {
        const total = this.data.source_frames;
        const start = Math.max(0, Math.min(total - 1, Math.round(range.start)));
        const end = Math.max(start + 1, Math.min(total, Math.round(range.end)));
        if (start > 0 || end < total) r = { start, end };
      }
      this.range = r;
      if (r) {
        this.host.dataset.rangeStart = String(r.start);
        this.host.dataset.rangeEnd = String(r.end);
      } else {
        delete this.host.dataset.rangeStart;
        delete this.host.dataset.rangeEnd;
      }
      if (!this.compact) {
        this.band.hidden = !r;
        if (r) {
          const total = this.data.source_frames;
          this.band.style.left = `${(100 * r.start) / total}%`;
          this.band.style.width = `${(100 * (r.end - r.start)) / total}%`;
        }
        this.showClock();
      }
      this.dirty = true;
      if (this.onRange) this.onRange(r);
    }

    seekSource(frame) {
      this.seek(Math.ceil(frame / this.stride));
    }

    resetCamera() {
      // Three-quarter view from the front (BVH figures face +Z).
      this.yaw = 0.6;
      this.pitch = 0.22;
      this.zoom = 1;
      this.dirty = true;
    }

    turn(dyaw, dpitch) {
      this.yaw += dyaw;
      this.pitch = Math.max(-1.4, Math.min(1.4, this.pitch + dpitch));
      this.dirty = true;
    }

    zoomBy(f) {
      this.zoom = Math.max(0.3, Math.min(6, this.zoom * f));
      this.dirty = true;
    }

    /** data: a positions answer; title: what the canvas is called. */
    load(data, title) {
      this.data = data;
      this.motion = data && data.frames > 0 ? prepare(data) : null;
      this.title = title || (data && data.name) || '';
      this.time = 0;
      this.frame = -1;
      this.dirty = true;
      this.range = null;
      delete this.host.dataset.rangeStart;
      delete this.host.dataset.rangeEnd;
      if (!this.compact) {
        this.scrub.max = String(Math.max(0, (this.motion ? this.motion.frames : 1) - 1));
        this.canvas.setAttribute(
          'aria-label',
          `${this.title}: 3-D view. Arrow keys turn the camera, + and - zoom, space plays or pauses, comma and period step.`,
        );
        this.empty.hidden = !!this.motion;
        this.band.hidden = true;
        this.clock.textContent = '';
      }
      if (this.onRange) this.onRange(null);
      this.host.dataset.loaded = this.motion ? 'true' : 'false';
      this.showState();
    }

    clear(message) {
      this.load(null, '');
      if (!this.compact && message) this.empty.textContent = message;
    }

    destroy() {
      live.delete(this);
    }

    play() {
      this.playing = true;
      this.showState();
    }

    pause() {
      this.playing = false;
      this.showState();
    }

    toggle() {
      if (this.playing) this.pause();
      else this.play();
    }

    seek(frame) {
      if (!this.motion) return;
      const f = Math.max(0, Math.min(this.motion.frames - 1, frame));
      this.time = f * this.data.frame_time;
      this.dirty = true;
    }

    step(df) {
      this.pause();
      this.seek(Math.max(0, this.frame) + df);
    }

    showState() {
      if (this.compact) return;
      this.button.textContent = this.playing ? '❚❚ Pause' : '▶ Play';
      this.button.setAttribute('aria-pressed', this.playing ? 'false' : 'true');
      this.button.disabled = !this.motion;
      this.scrub.disabled = !this.motion;
    }

    advance(dt) {
      // A player whose element left the page (an old search result) stops.
      if (!this.host.isConnected) {
        if (this.attached) this.destroy();
        return;
      }
      this.attached = true;
      if (!this.motion) {
        if (this.dirty) this.draw();
        return;
      }
      const ft = this.data.frame_time;
      const [lo, hi] = this.span();
      let f;
      if (this.playing && this.motion.frames > 1) {
        // Within [lo, hi) of the shown frames; from outside, back to lo.
        const [a, b] = [lo * ft, hi * ft];
        let t = this.time;
        if (t < a - 1e-9 || t >= b) t = a;
        else {
          t += dt;
          if (t >= b) t = a + ((t - b) % (b - a));
        }
        this.time = t;
        f = Math.max(lo, Math.min(hi - 1, Math.floor(t / ft + 1e-6)));
      } else {
        f = Math.min(this.motion.frames - 1, Math.floor(this.time / ft + 1e-6));
      }
      if (f !== this.frame) {
        this.frame = f;
        this.dirty = true;
        this.host.dataset.frame = String(f);
        this.host.dataset.sourceFrame = String(f * this.stride);
        if (!this.compact) {
          this.scrub.value = String(f);
          this.head.style.left = `${(100 * f * this.stride) / this.data.source_frames}%`;
          this.showClock();
        }
        if (this.onFrame) this.onFrame(f, f * ft);
      }
      if (this.dirty) this.draw();
    }

    showClock() {
      if (!this.motion || this.frame < 0) return;
      const ft = this.data.frame_time;
      const duration = this.motion.frames * ft;
      const t = (this.frame * ft).toFixed(2);
      let text = `${t} / ${duration.toFixed(2)} s · frame ${this.frame + 1} of ${this.motion.frames}`;
      if (this.range) {
        const sft = this.data.source_frame_time;
        text += ` · range ${(this.range.start * sft).toFixed(2)}–${(this.range.end * sft).toFixed(2)} s`;
      }
      this.clock.textContent = text;
    }

    draw() {
      this.dirty = false;
      const { w, h, dpr } = fitCanvas(this.canvas);
      const ctx = this.ctx;
      ctx.setTransform(1, 0, 0, 1, 0, 0);
      ctx.clearRect(0, 0, w, h);
      const m = this.motion;
      if (!m) return;
      const f = Math.max(0, this.frame);
      const base = f * m.n * 3;
      // The camera follows the body root over the floor at a fixed height,
      // and its distance fits the largest extent the figure reaches.
      const cx = m.pts[base + m.root * 3];
      const cz = m.pts[base + m.root * 3 + 2];
      const cy = (m.ground + m.top) / 2;
      const radius = m.size * 0.62;
      const dist = radius * 4;
      const focal = (dist * Math.min(w, h) * 0.5 * this.zoom) / (radius * 1.12);
      const [sy, cyw] = [Math.sin(this.yaw), Math.cos(this.yaw)];
      const [sp, cp] = [Math.sin(this.pitch), Math.cos(this.pitch)];
      const project = (x, y, z) => {
        const dx = x - cx;
        const dy = y - cy;
        const dz = z - cz;
        const x1 = cyw * dx + sy * dz;
        const z1 = -sy * dx + cyw * dz;
        const y2 = cp * dy - sp * z1;
        const z2 = sp * dy + cp * z1;
        const depth = Math.max(radius * 0.05, dist - z2);
        const s = focal / depth;
        return [w / 2 + x1 * s, h / 2 - y2 * s, s];
      };

      // Floor: a grid around the figure, fading with distance, and the
      // root's track over the whole clip.
      const step = niceStep(m.size / 3);
      const reach = m.size * 1.6;
      const gx = Math.round(cx / step) * step;
      const gz = Math.round(cz / step) * step;
      ctx.lineWidth = dpr;
      for (let k = -8; k <= 8; k++) {
        for (const along of [0, 1]) {
          const off = k * step;
          if (Math.abs(off) > reach) continue;
          const fade = 1 - Math.abs(off) / reach;
          ctx.strokeStyle = `rgba(140, 160, 185, ${0.28 * fade})`;
          ctx.beginPath();
          const a = along
            ? project(gx + off, m.ground, gz - reach)
            : project(gx - reach, m.ground, gz + off);
          const b = along
            ? project(gx + off, m.ground, gz + reach)
            : project(gx + reach, m.ground, gz + off);
          ctx.moveTo(a[0], a[1]);
          ctx.lineTo(b[0], b[1]);
          ctx.stroke();
        }
      }
      if (!this.compact && m.frames > 1) {
        ctx.strokeStyle = 'rgba(79, 179, 255, 0.35)';
        ctx.lineWidth = 1.5 * dpr;
        ctx.beginPath();
        for (let g = 0; g < m.frames; g++) {
          const o = (g * m.n + m.root) * 3;
          const p = project(m.pts[o], m.ground, m.pts[o + 2]);
          if (g === 0) ctx.moveTo(p[0], p[1]);
          else ctx.lineTo(p[0], p[1]);
        }
        ctx.stroke();
        if (this.range) {
          const [lo, hi] = this.span();
          ctx.strokeStyle = 'rgba(255, 209, 102, 0.75)';
          ctx.lineWidth = 2.5 * dpr;
          ctx.beginPath();
          for (let g = lo; g < hi; g++) {
            const o = (g * m.n + m.root) * 3;
            const p = project(m.pts[o], m.ground, m.pts[o + 2]);
            if (g === lo) ctx.moveTo(p[0], p[1]);
            else ctx.lineTo(p[0], p[1]);
          }
          ctx.stroke();
        }
      }

      const proj = new Array(m.n);
      for (let i = 0; i < m.n; i++) {
        const o = base + i * 3;
        proj[i] = project(m.pts[o], m.pts[o + 1], m.pts[o + 2]);
      }
      // Shadow: the bones flattened onto the floor.
      ctx.strokeStyle = 'rgba(0, 0, 0, 0.35)';
      ctx.lineWidth = 3 * dpr;
      ctx.lineCap = 'round';
      ctx.beginPath();
      for (const [a, b] of m.bones) {
        const oa = base + a * 3;
        const ob = base + b * 3;
        const pa = project(m.pts[oa], m.ground, m.pts[oa + 2]);
        const pb = project(m.pts[ob], m.ground, m.pts[ob + 2]);
        ctx.moveTo(pa[0], pa[1]);
        ctx.lineTo(pb[0], pb[1]);
      }
      ctx.stroke();

      const width = Math.max(1.5 * dpr, Math.min(w, h) / 110);
      for (const [a, b] of m.bones) {
        ctx.strokeStyle = COLOURS[m.sides[b]];
        ctx.lineWidth = width;
        ctx.beginPath();
        ctx.moveTo(proj[a][0], proj[a][1]);
        ctx.lineTo(proj[b][0], proj[b][1]);
        ctx.stroke();
      }
      const r = Math.max(1.2 * dpr, width * 0.75);
      for (let i = 0; i < m.nj; i++) {
        if (!m.shown[i]) continue;
        ctx.fillStyle = COLOURS[m.sides[i]];
        ctx.beginPath();
        ctx.arc(proj[i][0], proj[i][1], r, 0, 2 * Math.PI);
        ctx.fill();
      }
    }
  }

  Player.fitCanvas = fitCanvas;
  return Player;
})();
