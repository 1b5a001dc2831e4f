'use strict';
// The pose-space scatter plot: landmark frames of the index's embedding
// (GET .../index/embedding) on a chosen pair of dimensions, coloured by
// pose cluster as in the paper's figures, with the query's path
// (search answer `query.path`) and its current frame drawn on top.
// Loads after player.js, whose canvas sizing it shares.

const PosePlot = (() => {
  // Hues a golden angle apart: neighbouring cluster numbers get distant colours.
  const clusterColour = (k, alpha = 0.8) => `hsla(${(k * 137.508) % 360}, 70%, 62%, ${alpha})`;

  class PosePlot {
    /** onPick(clipId) is called when a point is clicked. */
    constructor(canvas, { onPick } = {}) {
      this.canvas = canvas;
      this.ctx = canvas.getContext('2d');
      this.layer = document.createElement('canvas');
      this.points = [];
      this.path = null;
      this.marker = -1;
      this.axes = [0, 1];
      this.onPick = onPick || null;
      this.stale = true;
      new ResizeObserver(() => {
        this.stale = true;
        this.draw();
      }).observe(canvas);
      canvas.addEventListener('click', (e) => this.pick(e));
    }

    /** message: shown instead when there are no points. */
    setPoints(points, message = '') {
      this.points = points || [];
      this.message = message;
      this.stale = true;
      this.draw();
    }

    setAxes(x, y) {
      this.axes = [x, y];
      this.stale = true;
      this.draw();
    }

    setPath(path) {
      this.path = path && path.length ? path : null;
      this.marker = -1;
      this.stale = true;
      this.draw();
    }

    setMarker(i) {
      if (i === this.marker) return;
      this.marker = i;
      this.draw();
    }

    // The data range of the shown dimensions, points and path together.
    frame(w, h, dpr) {
      const [ax, ay] = this.axes;
      let [x0, x1, y0, y1] = [Infinity, -Infinity, Infinity, -Infinity];
      const see = (c) => {
        const x = c[ax];
        const y = c[ay];
        if (!Number.isFinite(x) || !Number.isFinite(y)) return;
        x0 = Math.min(x0, x);
        x1 = Math.max(x1, x);
        y0 = Math.min(y0, y);
        y1 = Math.max(y1, y);
      };
      for (const p of this.points) see(p.coords);
      if (this.path) for (const c of this.path) see(c);
      if (!(x1 > x0)) [x0, x1] = [x0 - 1, x0 + 1];
      if (!(y1 > y0)) [y0, y1] = [y0 - 1, y0 + 1];
      const pad = 14 * dpr;
      const sx = (w - 2 * pad) / (x1 - x0);
      const sy = (h - 2 * pad) / (y1 - y0);
      return (c) => [pad + (c[ax] - x0) * sx, h - pad - (c[ay] - y0) * sy];
    }

    // Points and path go to an off-screen layer once; a moving marker only
    // copies that layer and draws one dot.
    draw() {
      const { w, h, dpr, resized } = Player.fitCanvas(this.canvas);
      if (this.stale || resized) this.drawLayer(w, h, dpr);
      const ctx = this.ctx;
      ctx.clearRect(0, 0, w, h);
      ctx.drawImage(this.layer, 0, 0);
      if (this.path && this.marker >= 0) {
        const at = this.place(this.path[Math.min(this.marker, this.path.length - 1)]);
        ctx.fillStyle = '#ffffff';
        ctx.strokeStyle = '#0b0f14';
        ctx.lineWidth = 2 * dpr;
        ctx.beginPath();
        ctx.arc(at[0], at[1], 5 * dpr, 0, 2 * Math.PI);
        ctx.fill();
        ctx.stroke();
      }
      this.canvas.dataset.points = String(this.drawn || 0);
      this.canvas.dataset.path = String(this.path ? this.path.length : 0);
    }

    drawLayer(w, h, dpr) {
      this.stale = false;
      const layer = this.layer;
      layer.width = w;
      layer.height = h;
      const ctx = layer.getContext('2d');
      ctx.clearRect(0, 0, w, h);
      this.place = this.frame(w, h, dpr);
      this.screen = [];
      const r = 2.1 * dpr;
      for (const p of this.points) {
        const [x, y] = this.place(p.coords);
        if (!Number.isFinite(x) || !Number.isFinite(y)) continue;
        ctx.fillStyle = clusterColour(p.cluster);
        ctx.beginPath();
        ctx.arc(x, y, r, 0, 2 * Math.PI);
        ctx.fill();
        this.screen.push([x, y, p.clip]);
      }
      this.drawn = this.screen.length;
      if (!this.drawn && this.message) {
        ctx.fillStyle = '#8e9bad';
        ctx.font = `${13 * dpr}px system-ui, sans-serif`;
        ctx.textAlign = 'center';
        ctx.fillText(this.message, w / 2, h / 2, w - 20 * dpr);
      }
      if (this.path) {
        ctx.lineJoin = 'round';
        for (const [colour, width] of [['rgba(11, 15, 20, 0.7)', 3.5], ['rgba(255, 255, 255, 0.9)', 1.3]]) {
          ctx.strokeStyle = colour;
          ctx.lineWidth = width * dpr;
          ctx.beginPath();
          this.path.forEach((c, i) => {
            const [x, y] = this.place(c);
            if (i === 0) ctx.moveTo(x, y);
            else ctx.lineTo(x, y);
          });
          ctx.stroke();
        }
        const [sx, sy] = this.place(this.path[0]);
        ctx.strokeStyle = '#ffffff';
        ctx.lineWidth = 2 * dpr;
        ctx.beginPath();
        ctx.arc(sx, sy, 6 * dpr, 0, 2 * Math.PI);
        ctx.stroke();
      }
    }

    pick(e) {
      if (!this.onPick || !this.screen) return;
      const rect = this.canvas.getBoundingClientRect();
      const dpr = window.devicePixelRatio || 1;
      const x = (e.clientX - rect.left) * dpr;
      const y = (e.clientY - rect.top) * dpr;
      let best = null;
      let bestD = (8 * dpr) ** 2;
      for (const [px, py, clip] of this.screen) {
        const d = (px - x) ** 2 + (py - y) ** 2;
        if (d < bestD) {
          bestD = d;
          best = clip;
        }
      }
      if (best) this.onPick(best);
    }
  }

  PosePlot.clusterColour = clusterColour;
  return PosePlot;
})();
