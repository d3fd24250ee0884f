// The parasdm viewer: plays the data document embedded in the page (layout: src/render/html.rs).
// Drawing is on two canvases; the static parts (grid, zones, curves) are cached in offscreen
// canvases and each animation frame only blits them and draws what moves.
(function () {
  'use strict';
  const raw = JSON.parse(document.getElementById('parasdm-data').textContent);

  function bytes(b64) {
    const s = atob(b64);
    const out = new Uint8Array(s.length);
    for (let i = 0; i < s.length; i++) out[i] = s.charCodeAt(i);
    return out.buffer;
  }
  const f64 = (b) => new Float64Array(bytes(b));
  const i32 = (b) => new Int32Array(bytes(b));

  // ---- data ----
  const F = raw.frames.count;
  const nodes = raw.nodes;
  const N = nodes.length;
  const at = f64(raw.frames.at);
  const frameValue = f64(raw.frames.value);
  const pos = f64(raw.frames.positions);
  const next = i32(raw.frames.next);
  const constrained = raw.constrained;
  const C = constrained.length;
  const caps = raw.frames.capacities ? f64(raw.frames.capacities) : null;
  const nodeValues = raw.frames.node_values ? f64(raw.frames.node_values) : null;
  const environment = raw.frames.environment;
  // a linear curve whose positive values span more than three decades is drawn on a log axis
  function wide(y) {
    let a = Infinity, b = 0;
    for (const v of y) {
      if (!Number.isFinite(v)) continue;
      if (v <= 0) return false;
      a = Math.min(a, v); b = Math.max(b, v);
    }
    return b > 1e3 * a;
  }
  const series = raw.series.map((s) => {
    const y = f64(s.y);
    return { name: s.name, log: s.log || wide(y), x: f64(s.x), y };
  });
  const marks = raw.marks.map((m) => ({ name: m.name, of: m.of, x: f64(m.x) }));
  const events = raw.events;
  const logBeta = raw.axis === 'log_beta';
  const sources = [], relays = [], sinks = [];
  nodes.forEach((n, i) => (n.kind === 'relay' ? relays : n.kind === 'sink' ? sinks : sources).push(i));
  const relayOf = new Int32Array(N).fill(-1);
  relays.forEach((n, j) => (relayOf[n] = j));
  const capOf = new Int32Array(N).fill(-1);
  constrained.forEach((n, c) => (capOf[n] = c));

  let lo = F ? at[0] : 0, hi = F ? at[F - 1] : 1;
  for (const s of series) for (let i = 0; i < s.x.length; i++) {
    if (s.x[i] < lo) lo = s.x[i];
    if (s.x[i] > hi) hi = s.x[i];
  }
  for (const e of events) { lo = Math.min(lo, e.at); hi = Math.max(hi, e.at); }
  const span = hi > lo ? hi - lo : 1;
  if (!(hi > lo)) hi = lo + 1;

  // ---- colours ----
  const PALETTE = ['#1f77b4', '#d62728', '#2ca02c', '#ff7f0e', '#9467bd', '#8c564b', '#e377c2', '#17becf'];
  const DIRECT = '#7f7f7f', UNKNOWN = '#9a9a9a', FULL = '#e00000';
  const relayColour = relays.map((_, j) =>
    relays.length <= PALETTE.length ? PALETTE[j] : `hsl(${(j * 137.508) % 360}, 68%, 44%)`);

  // ---- formatting ----
  function num(x) {
    if (!Number.isFinite(x)) return '–';
    const a = Math.abs(x);
    if (a !== 0 && (a >= 1e5 || a < 1e-3)) return x.toExponential(2);
    return String(Number(x.toPrecision(4)));
  }
  const axisLabel = (u) => (logBeta ? 'β = ' + num(Math.pow(10, u)) : 't = ' + num(u));
  const word = (kind) => raw.labels[kind];
  const plural = (w) => (/[^aeiou]y$/.test(w) ? w.slice(0, -1) + 'ies' : w + 's');
  const esc = (t) => String(t).replace(/[&<>"]/g, (c) => ({ '&': '&amp;', '<': '&lt;', '>': '&gt;', '"': '&quot;' })[c]);

  // ---- DOM ----
  const $ = (id) => document.getElementById(id);
  const netCanvas = $('network'), plotCanvas = $('plots');
  const net = netCanvas.getContext('2d'), plot = plotCanvas.getContext('2d');
  const slider = $('slider'), clock = $('clock'), playButton = $('play'), speedSelect = $('speed');
  const tooltip = $('tooltip');
  const playIcon = $('play-icon');
  const PLAY_ICON = 'M4 2.5v11l9-5.5z', PAUSE_ICON = 'M4 3h3v10H4zM9 3h3v10H9z';
  slider.min = String(lo);
  slider.max = String(hi);
  slider.value = String(lo);

  const summary = [`${sources.length} ${plural(word('source'))}`, `${relays.length} ${plural(word('relay'))}`,
    `${F} frame${F === 1 ? '' : 's'}`,
    logBeta ? `β from ${num(Math.pow(10, lo))} to ${num(Math.pow(10, hi))}` : `t from ${num(lo)} to ${num(hi)}`];
  $('notes').textContent = [summary.join(' · ')].concat(raw.notes).join('\n');

  // legend
  (function legend() {
    const items = [];
    const swatch = (html, text) => items.push(`<span class="item">${html}${text}</span>`);
    if (sources.length) swatch('<i class="tri"></i>', esc(word('source')) + ' (colour: first hop; grey: direct)');
    if (relays.length) swatch(`<i class="dot" style="background:${relayColour[0]}"></i>`, esc(word('relay')) + ' and its trail');
    if (sinks.length) swatch('<i class="sq"></i>', esc(word('sink')));
    if (C) swatch('<i class="ring"></i>', 'full (load = capacity)');
    if (raw.zones.length) swatch('<i class="zone"></i>', 'exclusion zone');
    if (environment.some((e) => e.length)) swatch('<i class="env"></i>', 'environment');
    $('legend').innerHTML = items.join('');
  })();

  // event ticks on the slider's track
  (function ticks() {
    const box = $('ticks');
    const html = [];
    if (F > 1 && F <= 120) for (let k = 0; k < F; k++)
      html.push(`<i class="frame" style="left:${(100 * (at[k] - lo)) / span}%"></i>`);
    for (const e of events)
      html.push(`<i class="event" style="left:${(100 * (e.at - lo)) / span}%" title="${esc(axisLabel(e.at) + ': ' + e.label)}"></i>`);
    box.innerHTML = html.join('');
  })();

  // ---- state ----
  let cur = lo, playing = false, speed = 1, lastTs = null, dirty = true, hovered = -1;
  const drawnPos = new Float64Array(2 * N);
  const hop = new Int32Array(N);
  let drawnFrame = 0, drawnAt = lo, drawnEnv = [];
  const counts = { zones: 0, environment: 0, routes: 0, full: 0, trails: 0, marks: 0, events: 0, out_of_view: 0 };
  const rate = () => (span / 10) * speed; // the whole range in 10 s at 1×

  function frameIndex(u) {
    let a = 0, b = F - 1;
    if (F === 0 || u < at[0]) return 0;
    while (a < b) {
      const m = (a + b + 1) >> 1;
      if (at[m] <= u) a = m; else b = m - 1;
    }
    return a;
  }

  // positions at u: the frame's own numbers at a frame, linear between frames
  function interpolate(u) {
    const k = frameIndex(u);
    const base = 2 * N * k;
    if (k >= F - 1 || !(u > at[k])) {
      for (let i = 0; i < 2 * N; i++) drawnPos[i] = pos[base + i];
    } else {
      const w = (u - at[k]) / (at[k + 1] - at[k]);
      for (let i = 0; i < 2 * N; i++) drawnPos[i] = pos[base + i] + w * (pos[base + 2 * N + i] - pos[base + i]);
    }
    return k;
  }

  // ---- network geometry ----
  const view = { w: 1, h: 1, dpr: 1, sx: 1, ox: 0, oy: 0 };
  const bounds = (function () {
    let x0 = Infinity, x1 = -Infinity, y0 = Infinity, y1 = -Infinity;
    const add = (x, y) => {
      if (!Number.isFinite(x) || !Number.isFinite(y)) return;
      x0 = Math.min(x0, x); x1 = Math.max(x1, x); y0 = Math.min(y0, y); y1 = Math.max(y1, y);
    };
    // an annealing path's relays count at the last step only: on the way, copies taken out
    // of play are parked far away
    for (let f = 0; f < F; f++) for (let i = 0; i < N; i++)
      if (!logBeta || f === F - 1 || relayOf[i] < 0) add(pos[2 * (f * N + i)], pos[2 * (f * N + i) + 1]);
    const addZone = (z) => {
      if (z.shape === 'disc') { add(z.centre[0] - z.radius, z.centre[1] - z.radius); add(z.centre[0] + z.radius, z.centre[1] + z.radius); }
      else z.vertices.forEach((v) => add(v[0], v[1]));
    };
    raw.zones.forEach(addZone);
    environment.forEach((list) => list.forEach(addZone));
    if (!(x1 >= x0)) { x0 = 0; x1 = 1; y0 = 0; y1 = 1; }
    const pad = 0.06 * Math.max(x1 - x0, y1 - y0, 1e-9);
    return { x0: x0 - pad, x1: x1 + pad, y0: y0 - pad, y1: y1 + pad };
  })();
  const sx = (x) => view.ox + (x - bounds.x0) * view.sx;
  const sy = (y) => view.oy - (y - bounds.y0) * view.sx;

  function niceStep(range, count) {
    const raw = range / count, mag = Math.pow(10, Math.floor(Math.log10(raw)));
    return [1, 2, 5, 10].map((m) => m * mag).find((s) => s >= raw) || 10 * mag;
  }

  // sizes `canvas` to its box at the device's pixel ratio and returns its cache `background`
  // cleared to white, drawn in CSS pixels
  function fit(canvas, background) {
    const dpr = window.devicePixelRatio || 1;
    const w = canvas.clientWidth, h = canvas.clientHeight;
    canvas.width = background.width = Math.max(1, Math.round(w * dpr));
    canvas.height = background.height = Math.max(1, Math.round(h * dpr));
    const g = background.getContext('2d');
    g.setTransform(dpr, 0, 0, dpr, 0, 0);
    g.fillStyle = '#fff';
    g.fillRect(0, 0, w, h);
    return { g, w, h, dpr };
  }

  const netBg = document.createElement('canvas');
  function zonePath(ctx, z) {
    ctx.beginPath();
    if (z.shape === 'disc') ctx.arc(sx(z.centre[0]), sy(z.centre[1]), z.radius * view.sx, 0, 2 * Math.PI);
    else z.vertices.forEach((v, i) => (i ? ctx.lineTo(sx(v[0]), sy(v[1])) : ctx.moveTo(sx(v[0]), sy(v[1]))));
    ctx.closePath();
  }
  function zoneLabel(ctx, z) {
    if (!z.name) return;
    const c = z.shape === 'disc' ? z.centre
      : z.vertices.reduce((a, v) => [a[0] + v[0] / z.vertices.length, a[1] + v[1] / z.vertices.length], [0, 0]);
    ctx.fillText(z.name, sx(c[0]), sy(c[1]));
  }

  function layoutNetwork() {
    const { g, w, h, dpr } = fit(netCanvas, netBg);
    Object.assign(view, { w, h, dpr });
    const m = 34;
    const scale = Math.min((w - 2 * m) / (bounds.x1 - bounds.x0), (h - 2 * m) / (bounds.y1 - bounds.y0));
    view.sx = scale > 0 ? scale : 1;
    view.ox = (w - (bounds.x1 - bounds.x0) * view.sx) / 2;
    view.oy = h - (h - (bounds.y1 - bounds.y0) * view.sx) / 2;
    const step = niceStep(Math.max(bounds.x1 - bounds.x0, bounds.y1 - bounds.y0), 8);
    g.strokeStyle = '#eceff3';
    g.lineWidth = 1;
    g.fillStyle = '#8a929c';
    g.font = '10px system-ui, sans-serif';
    g.beginPath();
    for (let x = Math.ceil(bounds.x0 / step) * step; x <= bounds.x1; x += step) {
      g.moveTo(sx(x), sy(bounds.y0)); g.lineTo(sx(x), sy(bounds.y1));
    }
    for (let y = Math.ceil(bounds.y0 / step) * step; y <= bounds.y1; y += step) {
      g.moveTo(sx(bounds.x0), sy(y)); g.lineTo(sx(bounds.x1), sy(y));
    }
    g.stroke();
    g.textAlign = 'center';
    for (let x = Math.ceil(bounds.x0 / step) * step; x <= bounds.x1; x += step) g.fillText(num(x), sx(x), sy(bounds.y0) + 12);
    g.textAlign = 'right';
    for (let y = Math.ceil(bounds.y0 / step) * step; y <= bounds.y1; y += step) g.fillText(num(y), sx(bounds.x0) - 4, sy(y) + 3);
    g.strokeStyle = '#c8ced6';
    g.strokeRect(sx(bounds.x0), sy(bounds.y1), (bounds.x1 - bounds.x0) * view.sx, (bounds.y1 - bounds.y0) * view.sx);
    // exclusion zones: hatched red
    const hatch = document.createElement('canvas');
    hatch.width = hatch.height = 8;
    const hc = hatch.getContext('2d');
    hc.strokeStyle = 'rgba(200, 30, 30, 0.55)';
    hc.beginPath(); hc.moveTo(0, 8); hc.lineTo(8, 0); hc.stroke();
    g.textAlign = 'center';
    g.font = '11px system-ui, sans-serif';
    for (const z of raw.zones) {
      zonePath(g, z);
      g.fillStyle = 'rgba(220, 40, 40, 0.08)'; g.fill();
      g.fillStyle = g.createPattern(hatch, 'repeat'); g.fill();
      g.strokeStyle = '#c81e1e'; g.lineWidth = 1.5; g.stroke();
      g.fillStyle = '#8b1010'; zoneLabel(g, z);
    }
    dirty = true;
  }

  // ---- network drawing ----
  // the sources whose first hop is g
  function triangles(ctx, g, size) {
    for (const s of sources) {
      if (hop[s] !== g) continue;
      const x = sx(drawnPos[2 * s]), y = sy(drawnPos[2 * s + 1]);
      ctx.moveTo(x, y - size); ctx.lineTo(x + 0.87 * size, y + 0.5 * size); ctx.lineTo(x - 0.87 * size, y + 0.5 * size);
    }
  }
  function arrow(ctx, x0, y0, x1, y1, back) {
    const dx = x1 - x0, dy = y1 - y0, len = Math.hypot(dx, dy);
    if (len < 1e-6) return;
    const ux = dx / len, uy = dy / len, ex = x1 - ux * back, ey = y1 - uy * back;
    ctx.moveTo(x0, y0); ctx.lineTo(ex, ey);
    ctx.moveTo(ex, ey); ctx.lineTo(ex - 7 * ux + 3.5 * uy, ey - 7 * uy - 3.5 * ux);
    ctx.moveTo(ex, ey); ctx.lineTo(ex - 7 * ux - 3.5 * uy, ey - 7 * uy + 3.5 * ux);
  }
  // the first relay a node's traffic reaches: -1 direct to a sink, -2 unknown
  function firstHop(k, s) {
    const t = next[k * N + s];
    if (t === -2) return -2;
    return t >= 0 && relayOf[t] >= 0 ? relayOf[t] : -1;
  }
  const sourceSize = sources.length > 400 ? 3 : sources.length > 100 ? 4 : 5.5;
  const relayRadius = relays.length > 30 ? 6 : 9;

  const inBounds = (x, y) => x >= bounds.x0 && x <= bounds.x1 && y >= bounds.y0 && y <= bounds.y1;
  const inView = (n) => inBounds(drawnPos[2 * n], drawnPos[2 * n + 1]);

  function drawNetwork(k) {
    const ctx = net;
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    ctx.drawImage(netBg, 0, 0);
    ctx.setTransform(view.dpr, 0, 0, view.dpr, 0, 0);
    ctx.save();
    ctx.beginPath();
    ctx.rect(sx(bounds.x0), sy(bounds.y1), (bounds.x1 - bounds.x0) * view.sx, (bounds.y1 - bounds.y0) * view.sx);
    ctx.clip();
    counts.zones = raw.zones.length;
    // environment (e.g. a rain cell) of this frame
    const env = environment[k] || [];
    counts.environment = env.length;
    ctx.font = '11px system-ui, sans-serif';
    ctx.textAlign = 'center';
    drawnEnv = env;
    for (const z of env) {
      zonePath(ctx, z);
      // a disc that says how strongly it acts (a rain cell's attenuation) is that opaque
      const alpha = z.opacity == null ? 0.16 : 0.05 + 0.45 * z.opacity;
      ctx.fillStyle = `rgba(40, 110, 220, ${alpha})`; ctx.fill();
      ctx.strokeStyle = 'rgba(40, 110, 220, 0.7)'; ctx.lineWidth = 1.2; ctx.setLineDash([4, 3]); ctx.stroke(); ctx.setLineDash([]);
      ctx.fillStyle = '#1d4f9c'; zoneLabel(ctx, z);
    }
    // trails of the relays: every frame up to now, then the current point
    counts.trails = 0;
    ctx.lineWidth = 1.6;
    ctx.globalAlpha = 0.55;
    for (let j = 0; j < relays.length; j++) {
      const n = relays[j];
      // broken where the relay is out of view (a parked copy)
      ctx.beginPath();
      let pen = false;
      for (let f = 0; f <= k + 1; f++) {
        const x = f <= k ? pos[2 * (f * N + n)] : drawnPos[2 * n];
        const y = f <= k ? pos[2 * (f * N + n) + 1] : drawnPos[2 * n + 1];
        const seen = inBounds(x, y);
        if (seen && pen) ctx.lineTo(sx(x), sy(y)); else if (seen) ctx.moveTo(sx(x), sy(y));
        pen = seen;
      }
      ctx.strokeStyle = relayColour[j];
      ctx.stroke();
      counts.trails++;
    }
    ctx.globalAlpha = 1;
    // routes of this frame, grouped by colour
    const routed = F > 0 && next[k * N] !== -2;
    counts.routes = 0;
    for (const s of sources) hop[s] = routed ? firstHop(k, s) : -2;
    if (routed) {
      ctx.lineWidth = sources.length > 400 ? 0.5 : 0.8;
      ctx.globalAlpha = sources.length > 400 ? 0.28 : 0.45;
      for (let g = -1; g < relays.length; g++) {
        ctx.beginPath();
        for (const s of sources) {
          if (hop[s] !== g) continue;
          const t = next[k * N + s];
          if (t < 0) continue;
          ctx.moveTo(sx(drawnPos[2 * s]), sy(drawnPos[2 * s + 1]));
          ctx.lineTo(sx(drawnPos[2 * t]), sy(drawnPos[2 * t + 1]));
          counts.routes++;
        }
        ctx.strokeStyle = g < 0 ? DIRECT : relayColour[g];
        ctx.stroke();
      }
      ctx.globalAlpha = 1;
      ctx.beginPath();
      for (const r of relays) {
        const t = next[k * N + r];
        if (t < 0) continue;
        arrow(ctx, sx(drawnPos[2 * r]), sy(drawnPos[2 * r + 1]), sx(drawnPos[2 * t]), sy(drawnPos[2 * t + 1]),
          relayOf[t] >= 0 ? relayRadius + 2 : 7);
        counts.routes++;
      }
      ctx.strokeStyle = '#3d4650';
      ctx.lineWidth = 1.7;
      ctx.stroke();
    }
    // sources, one path per colour
    for (let g = -2; g < relays.length; g++) {
      ctx.beginPath();
      triangles(ctx, g, sourceSize);
      ctx.fillStyle = g === -2 ? UNKNOWN : g === -1 ? DIRECT : relayColour[g];
      ctx.fill();
    }
    // sinks
    ctx.fillStyle = '#111';
    for (const b of sinks) ctx.fillRect(sx(drawnPos[2 * b]) - 6, sy(drawnPos[2 * b + 1]) - 6, 12, 12);
    // relays with capacities
    counts.full = 0;
    counts.out_of_view = 0;
    ctx.textBaseline = 'middle';
    for (let j = 0; j < relays.length; j++) {
      const n = relays[j], x = sx(drawnPos[2 * n]), y = sy(drawnPos[2 * n + 1]);
      if (!inView(n)) { counts.out_of_view++; continue; }
      ctx.beginPath();
      ctx.arc(x, y, relayRadius, 0, 2 * Math.PI);
      ctx.fillStyle = relayColour[j];
      ctx.fill();
      ctx.lineWidth = 1.5;
      ctx.strokeStyle = '#fff';
      ctx.stroke();
      const c = capOf[n];
      if (caps && c >= 0) {
        const load = caps[3 * (k * C + c)], bound = caps[3 * (k * C + c) + 1];
        const full = load >= bound * (1 - 1e-3) - 1e-9;
        if (full) {
          counts.full++;
          ctx.beginPath();
          ctx.arc(x, y, relayRadius + 3.5, 0, 2 * Math.PI);
          ctx.strokeStyle = FULL;
          ctx.lineWidth = 2.5;
          ctx.stroke();
        }
        ctx.font = 'bold 11px system-ui, sans-serif';
        ctx.textAlign = 'left';
        const text = `${num(load)}/${num(bound)}`;
        ctx.lineWidth = 3;
        ctx.strokeStyle = 'rgba(255,255,255,0.9)';
        ctx.strokeText(text, x + relayRadius + 5, y);
        ctx.fillStyle = full ? FULL : '#333';
        ctx.fillText(text, x + relayRadius + 5, y);
      }
      if (relayRadius >= 8) {
        ctx.font = 'bold 10px system-ui, sans-serif';
        ctx.textAlign = 'center';
        ctx.fillStyle = '#fff';
        ctx.fillText(String(j + 1), x, y + 0.5);
      }
    }
    ctx.textBaseline = 'alphabetic';
    // hovered node and its route
    if (hovered >= 0) {
      ctx.beginPath();
      let s = hovered;
      ctx.moveTo(sx(drawnPos[2 * s]), sy(drawnPos[2 * s + 1]));
      for (let step = 0; step < N && routed; step++) {
        const t = next[k * N + s];
        if (t < 0) break;
        ctx.lineTo(sx(drawnPos[2 * t]), sy(drawnPos[2 * t + 1]));
        s = t;
      }
      ctx.strokeStyle = 'rgba(0,0,0,0.75)';
      ctx.lineWidth = 2.5;
      ctx.stroke();
      ctx.beginPath();
      ctx.arc(sx(drawnPos[2 * hovered]), sy(drawnPos[2 * hovered + 1]), 11, 0, 2 * Math.PI);
      ctx.stroke();
    }
    ctx.restore();
    // time stamp
    ctx.font = '12px system-ui, sans-serif';
    ctx.textAlign = 'left';
    ctx.fillStyle = '#333';
    const away = counts.out_of_view
      ? `   (${counts.out_of_view} ${plural(word('relay'))} parked out of view)` : '';
    ctx.fillText(`${axisLabel(drawnAt)}   𝒱 = ${num(frameValue[k])}${away}`, 10, 16);
  }

  // ---- plots ----
  const plotBg = document.createElement('canvas');
  const panels = [];
  function seriesRange(s) {
    let a = Infinity, b = -Infinity;
    for (let i = 0; i < s.y.length; i++) {
      const v = s.y[i];
      if (!Number.isFinite(v) || (s.log && v <= 0)) continue;
      const w = s.log ? Math.log10(v) : v;
      a = Math.min(a, w); b = Math.max(b, w);
    }
    if (!(b >= a)) return [0, 1];
    if (b - a < 1e-12 * Math.max(1, Math.abs(a))) return [a - 0.5, b + 0.5];
    const pad = 0.06 * (b - a);
    return s.log ? [Math.floor(a), Math.ceil(b)] : [a - pad, b + pad];
  }
  const px = (u, p) => p.x0 + ((u - lo) / span) * p.w;
  const py = (v, p) => {
    const w = p.s.log ? Math.log10(v) : v;
    return p.y0 + p.h - ((w - p.lo) / (p.hi - p.lo)) * p.h;
  };
  const MARK_COLOURS = ['#e07b00', '#7b3fb8', '#2a9d8f', '#b5179e'];
  const markStrip = 14;

  function layoutPlots() {
    const { g, w, h } = fit(plotCanvas, plotBg);
    panels.length = 0;
    g.font = '11px system-ui, sans-serif';
    if (!series.length) {
      g.fillStyle = '#777';
      g.textAlign = 'center';
      g.fillText('no per-step records in this report', w / 2, h / 2);
      dirty = true;
      return;
    }
    const left = 58, right = 12, top = 8, bottom = 30 + marks.length * markStrip;
    const gap = 22;
    const ph = (h - top - bottom - gap * (series.length - 1)) / series.length;
    series.forEach((s, i) => {
      const [a, b] = seriesRange(s);
      panels.push({ s, x0: left, y0: top + i * (ph + gap), w: w - left - right, h: Math.max(ph, 10), lo: a, hi: b });
    });
    for (const p of panels) {
      g.strokeStyle = '#d5dae0';
      g.lineWidth = 1;
      g.strokeRect(p.x0, p.y0, p.w, p.h);
      // y ticks
      g.fillStyle = '#666';
      g.textAlign = 'right';
      const yt = [];
      if (p.s.log) {
        const stride = Math.max(1, Math.ceil((p.hi - p.lo) / 4));
        for (let e = Math.ceil(p.lo); e <= p.hi; e += stride) yt.push(e);
      } else {
        const st = niceStep(p.hi - p.lo, 3);
        for (let v = Math.ceil(p.lo / st) * st; v <= p.hi; v += st) yt.push(v);
      }
      for (const t of yt) {
        const y = p.y0 + p.h - ((t - p.lo) / (p.hi - p.lo)) * p.h;
        g.strokeStyle = '#f0f2f5';
        g.beginPath(); g.moveTo(p.x0, y); g.lineTo(p.x0 + p.w, y); g.stroke();
        g.fillText(p.s.log ? `1e${t}` : num(t), p.x0 - 4, y + 3);
      }

      // curve, broken at missing values
      g.save();
      g.beginPath(); g.rect(p.x0, p.y0, p.w, p.h); g.clip();
      g.beginPath();
      let pen = false;
      for (let i = 0; i < p.s.x.length; i++) {
        const v = p.s.y[i];
        if (!Number.isFinite(v) || (p.s.log && v <= 0)) { pen = false; continue; }
        const X = px(p.s.x[i], p), Y = py(v, p);
        if (pen) g.lineTo(X, Y); else g.moveTo(X, Y);
        pen = true;
      }
      g.strokeStyle = '#1f5fa8';
      g.lineWidth = 1.4;
      g.stroke();
      g.restore();
      // its name on a white box in the top left corner
      const name = p.s.name + (p.s.log ? ' (log)' : '');
      g.font = 'bold 11px system-ui, sans-serif';
      g.fillStyle = 'rgba(255,255,255,0.85)';
      g.fillRect(p.x0 + 1, p.y0 + 1, g.measureText(name).width + 10, 16);
      g.textAlign = 'left';
      g.fillStyle = '#222';
      g.fillText(name, p.x0 + 5, p.y0 + 13);
      g.font = '11px system-ui, sans-serif';
    }
    // events across all panels
    const last = panels[panels.length - 1];
    g.setLineDash([3, 3]);
    g.strokeStyle = '#b5179e';
    for (const e of events) {
      const x = px(e.at, last);
      g.beginPath(); g.moveTo(x, panels[0].y0); g.lineTo(x, last.y0 + last.h); g.stroke();
    }
    g.setLineDash([]);
    counts.events = events.length;
    // x ticks under the last panel
    g.fillStyle = '#666';
    g.textAlign = 'center';
    const xs = niceStep(span, 6);
    for (let u = Math.ceil(lo / xs) * xs; u <= hi + 1e-12; u += xs)
      g.fillText(logBeta ? (Number.isInteger(Math.round(u * 1e9) / 1e9) ? `1e${Math.round(u)}` : num(Math.pow(10, u))) : num(u), px(u, last), last.y0 + last.h + 13);
    g.fillText(logBeta ? 'β' : 't', last.x0 + last.w / 2, last.y0 + last.h + 25);
    // flagged records as ticks in strips below
    counts.marks = 0;
    marks.forEach((m, i) => {
      const y = last.y0 + last.h + 30 + i * markStrip;
      g.fillStyle = MARK_COLOURS[i % MARK_COLOURS.length];
      for (let q = 0; q < m.x.length; q++) g.fillRect(px(m.x[q], last) - 0.5, y, 1.2, markStrip - 4);
      counts.marks += m.x.length;
      // its label on a white box at the strip's left end
      const label = `${m.name.replace(/_/g, ' ')}: ${m.x.length} of ${m.of} steps`;
      const width = g.measureText(label).width;
      g.fillStyle = 'rgba(255,255,255,0.9)';
      g.fillRect(last.x0 + 2, y - 1, width + 8, markStrip - 2);
      g.fillStyle = MARK_COLOURS[i % MARK_COLOURS.length];
      g.textAlign = 'left';
      g.fillText(label, last.x0 + 6, y + 8);
    });
    dirty = true;
  }

  function valueAt(s, u) {
    // the record nearest to u at or before it
    let a = 0, b = s.x.length - 1;
    if (b < 0 || u < s.x[0]) return NaN;
    while (a < b) {
      const m = (a + b + 1) >> 1;
      if (s.x[m] <= u) a = m; else b = m - 1;
    }
    return s.y[a];
  }

  function drawPlots() {
    plot.setTransform(1, 0, 0, 1, 0, 0);
    plot.drawImage(plotBg, 0, 0);
    if (!panels.length) return;
    const dpr = window.devicePixelRatio || 1;
    plot.setTransform(dpr, 0, 0, dpr, 0, 0);
    const first = panels[0], last = panels[panels.length - 1];
    const x = px(cur, first);
    plot.strokeStyle = '#e00000';
    plot.lineWidth = 1.3;
    plot.beginPath(); plot.moveTo(x, first.y0); plot.lineTo(x, last.y0 + last.h); plot.stroke();
    plot.font = '11px system-ui, sans-serif';
    for (const p of panels) {
      const v = valueAt(p.s, cur);
      if (!Number.isFinite(v) || (p.s.log && v <= 0)) continue;
      const y = Math.min(Math.max(py(v, p), p.y0), p.y0 + p.h);
      plot.fillStyle = '#e00000';
      plot.beginPath(); plot.arc(x, y, 3, 0, 2 * Math.PI); plot.fill();
      plot.textAlign = x > p.x0 + p.w * 0.75 ? 'right' : 'left';
      plot.fillText(num(v), x + (plot.textAlign === 'right' ? -6 : 6), p.y0 + p.h - 5);
    }
  }

  // ---- tooltip ----
  function describe(n, k) {
    const lines = [`${nodes[n].name} (${word(nodes[n].kind)})`,
      `at (${num(drawnPos[2 * n])}, ${num(drawnPos[2 * n + 1])})`];
    if (F && next[k * N] !== -2) {
      const chain = [nodes[n].name];
      let s = n;
      for (let step = 0; step < N; step++) {
        const t = next[k * N + s];
        if (t < 0) break;
        chain.push(nodes[t].name);
        s = t;
        if (chain.length > 12) { chain.push('…'); break; }
      }
      lines.push('route: ' + (chain.length > 1 ? chain.join(' → ') : '(none)'));
    }
    const c = capOf[n];
    if (caps && c >= 0) {
      const o = 3 * (k * C + c);
      lines.push(`load ${num(caps[o])} / capacity ${num(caps[o + 1])}, price λ = ${num(caps[o + 2])}`);
    }
    if (nodeValues && Number.isFinite(nodeValues[k * N + n])) lines.push(`V = ${num(nodeValues[k * N + n])}`);
    return lines.join('\n');
  }

  function nearestNode(mx, my) {
    let best = -1, bestD = 14 * 14;
    for (let i = 0; i < N; i++) {
      // a relay's whole disc counts as on it
      const reach = nodes[i].kind === 'relay' ? relayRadius : 0;
      const dx = sx(drawnPos[2 * i]) - mx, dy = sy(drawnPos[2 * i + 1]) - my;
      const d = Math.max(0, Math.hypot(dx, dy) - reach) ** 2;
      if (d < bestD) { best = i; bestD = d; }
    }
    return best;
  }
  let mouse = [0, 0];
  netCanvas.addEventListener('mousemove', (e) => {
    const r = netCanvas.getBoundingClientRect();
    mouse = [e.clientX - r.left, e.clientY - r.top];
    const h = nearestNode(mouse[0], mouse[1]);
    if (h !== hovered) { hovered = h; dirty = true; }
    updateTooltip();
  });
  netCanvas.addEventListener('mouseleave', () => { hovered = -1; dirty = true; updateTooltip(); });
  function updateTooltip() {
    if (hovered < 0) { tooltip.hidden = true; return; }
    tooltip.hidden = false;
    tooltip.textContent = describe(hovered, drawnFrame);
    const box = netCanvas.parentElement.getBoundingClientRect(), r = netCanvas.getBoundingClientRect();
    let left = r.left - box.left + mouse[0] + 14, top = r.top - box.top + mouse[1] + 14;
    if (left + tooltip.offsetWidth > box.width) left -= tooltip.offsetWidth + 28;
    if (top + tooltip.offsetHeight > box.height) top -= tooltip.offsetHeight + 28;
    tooltip.style.left = `${left}px`;
    tooltip.style.top = `${top}px`;
  }
  plotCanvas.addEventListener('click', (e) => {
    if (!panels.length) return;
    const r = plotCanvas.getBoundingClientRect(), p = panels[0];
    seek(lo + ((e.clientX - r.left - p.x0) / p.w) * span);
  });

  // ---- the loop ----
  function render() {
    drawnAt = cur;
    drawnFrame = F ? interpolate(cur) : 0;
    if (F) drawNetwork(drawnFrame);
    drawPlots();
    slider.value = String(cur);
    const frameText = logBeta ? `step ${drawnFrame + 1}/${F}` : `frame ${drawnFrame + 1}/${F}`;
    clock.textContent = `${axisLabel(cur)} · ${frameText}`;
    if (hovered >= 0) updateTooltip();
  }
  const timing = { active: false, stamps: [], draws: [] };
  function tick(ts) {
    if (playing) {
      if (lastTs !== null) {
        cur = Math.min(hi, cur + ((ts - lastTs) / 1000) * rate());
        if (cur >= hi) pause();
      }
      lastTs = ts;
      dirty = true;
    }
    if (dirty) {
      const t0 = performance.now();
      render();
      dirty = false;
      if (timing.active) { timing.stamps.push(ts); timing.draws.push(performance.now() - t0); }
    }
    requestAnimationFrame(tick);
  }
  function play() {
    if (cur >= hi) cur = lo;
    playing = true; lastTs = null; playIcon.setAttribute('d', PAUSE_ICON); dirty = true;
  }
  function pause() { playing = false; playIcon.setAttribute('d', PLAY_ICON); dirty = true; }
  function seek(u) { cur = Math.min(hi, Math.max(lo, Number(u))); dirty = true; }
  function step(d) {
    pause();
    const eps = 1e-12 * Math.max(1, Math.abs(span));
    if (d > 0) {
      let k = 0;
      while (k < F && at[k] <= cur + eps) k++;
      seek(k < F ? at[k] : hi);
    } else {
      let k = F - 1;
      while (k >= 0 && at[k] >= cur - eps) k--;
      seek(k >= 0 ? at[k] : lo);
    }
  }
  function setSpeed(s) { speed = s; speedSelect.value = String(s); }

  playButton.addEventListener('click', () => (playing ? pause() : play()));
  $('prev').addEventListener('click', () => step(-1));
  $('next').addEventListener('click', () => step(1));
  slider.addEventListener('input', () => { pause(); seek(slider.value); });
  speedSelect.addEventListener('change', () => setSpeed(Number(speedSelect.value)));
  // a click leaves no focus on the buttons, so that space keeps meaning play/pause
  for (const b of document.querySelectorAll('button')) b.addEventListener('mousedown', (e) => e.preventDefault());
  document.addEventListener('keydown', (e) => {
    if (e.target === speedSelect) return;
    if (e.target.tagName === 'BUTTON' && (e.key === ' ' || e.key === 'Enter')) return; // its own click
    const speeds = [0.25, 0.5, 1, 2, 4, 8];
    const i = speeds.indexOf(speed);
    switch (e.key) {
      case ' ': playing ? pause() : play(); break;
      case 'ArrowRight': step(1); break;
      case 'ArrowLeft': step(-1); break;
      case 'Home': pause(); seek(lo); break;
      case 'End': pause(); seek(hi); break;
      case '+': case '=': setSpeed(speeds[Math.min(speeds.length - 1, i + 1)]); break;
      case '-': setSpeed(speeds[Math.max(0, i - 1)]); break;
      default: return;
    }
    e.preventDefault();
  });
  new ResizeObserver(() => { layoutNetwork(); layoutPlots(); render(); dirty = false; })
    .observe(document.querySelector('main'));
  layoutNetwork();
  layoutPlots();
  // a start point in the address: #t=2.5 (a simulation) or #beta=0.01 (an annealing path)
  (function startAt() {
    const m = /(?:^|[#&])(t|beta)=([-+0-9.eE]+)/.exec(window.location.hash);
    if (!m) return;
    const v = Number(m[2]);
    if (Number.isFinite(v)) seek(m[1] === 'beta' ? Math.log10(v) : v);
  })();
  requestAnimationFrame(tick);

  // ---- the hook for scripts and tests ----
  window.parasdmViewer = {
    ready: true,
    frames: F,
    axis: raw.axis,
    range: [lo, hi],
    nodes: nodes.map((n) => n.name),
    frameAt: (k) => at[k],
    // where node `name` is drawn, in the page's CSS pixels
    screen: (name) => {
      const i = nodes.findIndex((n) => n.name === name), r = netCanvas.getBoundingClientRect();
      return i < 0 ? null : [r.left + sx(drawnPos[2 * i]), r.top + sy(drawnPos[2 * i + 1])];
    },
    seek, step, play, pause,
    state: () => ({ at: cur, frame: frameIndex(cur), playing, speed }),
    // what the last drawn frame showed
    drawn: () => ({
      at: drawnAt,
      frame: drawnFrame,
      relays: relays.map((n) => [drawnPos[2 * n], drawnPos[2 * n + 1]]),
      positions: Array.from(drawnPos),
      environment: drawnEnv.map((z) => Object.assign({}, z)),
      counts: Object.assign({}, counts),
    }),
    // plays from the start for `ms` milliseconds and reports the frame rate and draw times
    measure: (ms) => new Promise((resolve) => {
      timing.stamps = []; timing.draws = []; timing.active = true;
      setSpeed(1); seek(lo); play();
      setTimeout(() => {
        timing.active = false; pause();
        const s = timing.stamps, d = timing.draws.slice().sort((a, b) => a - b);
        const seconds = s.length > 1 ? (s[s.length - 1] - s[0]) / 1000 : 0;
        resolve({
          frames: s.length,
          seconds,
          fps: seconds > 0 ? (s.length - 1) / seconds : 0,
          draw_mean_ms: d.reduce((a, b) => a + b, 0) / Math.max(1, d.length),
          draw_p95_ms: d.length ? d[Math.floor(0.95 * (d.length - 1))] : 0,
          draw_max_ms: d.length ? d[d.length - 1] : 0,
        });
      }, ms);
    }),
  };
})();
