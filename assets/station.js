// The operator's station page: plain canvas code, no library, nothing fetched from outside
// this server. The view maps mosaic pixels to screen pixels as screen = mosaic * scale +
// offset; tiles come from /api/tile at the level whose pixels are nearest the screen's;
// goals are planned by /api/plan at every change (a refused goal is not kept, and the
// planner's reason is shown); the mission is driven by /api/mission/* and watched on the
// /api/events stream (Server-Sent Events).
'use strict';

const station = (() => {
  const view = document.getElementById('view');
  const ctx = view.getContext('2d');
  const plot = document.getElementById('error-plot');
  const pctx = plot.getContext('2d');
  const $ = (id) => document.getElementById(id);

  const S = {
    map: null,
    scale: 1, ox: 0, oy: 0,
    goals: [],
    route: null,
    showValid: true,
    showCost: false,
    tiles: new Map(),
    pending: 0,
    pointer: null,
    dragGoal: null,
    live: null,
    phase: 'idle',
    planSeq: 0,
  };

  function freshLive(id) {
    return {
      mission: id, states: 0, last: null, first: null, goalsReached: 0,
      trailEst: [], trailTrue: [], matches: [], lost: [], errors: [], reached: new Set(),
    };
  }
  S.live = freshLive(0);

  // ---- coordinates --------------------------------------------------------------------
  const toScreen = (p) => [p[0] * S.scale + S.ox, p[1] * S.scale + S.oy];
  const toMosaic = (q) => [(q[0] - S.ox) / S.scale, (q[1] - S.oy) / S.scale];
  function canvasPoint(e) {
    const r = view.getBoundingClientRect();
    return [e.clientX - r.left, e.clientY - r.top];
  }

  function resize() {
    const dpr = window.devicePixelRatio || 1;
    view.width = Math.round(view.clientWidth * dpr);
    view.height = Math.round(view.clientHeight * dpr);
    draw();
  }

  function fit() {
    const w = view.clientWidth, h = view.clientHeight;
    S.scale = 0.95 * Math.min(w / S.map.width, h / S.map.height);
    S.ox = (w - S.map.width * S.scale) / 2;
    S.oy = (h - S.map.height * S.scale) / 2;
  }

  // ---- tiles ----------------------------------------------------------------------------
  function tile(layer, level, x, y) {
    const key = `${layer}/${level}/${x}/${y}`;
    let t = S.tiles.get(key);
    if (!t) {
      const img = new Image();
      t = { img, ready: false, failed: false };
      S.pending += 1;
      img.onload = () => { t.ready = true; S.pending -= 1; requestDraw(); };
      img.onerror = () => { t.failed = true; S.pending -= 1; };
      img.src = `/api/tile?layer=${layer}&level=${level}&x=${x}&y=${y}`;
      S.tiles.set(key, t);
    }
    return t;
  }

  function drawLayer(layer, level) {
    const m = S.map, T = m.tile_size, f = 2 ** level;
    const [lw, lh] = m.levels[level];
    const w = view.clientWidth, h = view.clientHeight;
    const [x0, y0] = toMosaic([0, 0]), [x1, y1] = toMosaic([w, h]);
    const span = T * f;
    const cx0 = Math.max(0, Math.floor(x0 / span)), cy0 = Math.max(0, Math.floor(y0 / span));
    const cx1 = Math.min(Math.ceil(lw / T) - 1, Math.floor(x1 / span));
    const cy1 = Math.min(Math.ceil(lh / T) - 1, Math.floor(y1 / span));
    for (let ty = cy0; ty <= cy1; ty++) {
      for (let tx = cx0; tx <= cx1; tx++) {
        const t = tile(layer, level, tx, ty);
        if (!t.ready) continue;
        // Mosaic pixel centres are at integers: pixel i spans [i - 0.5, i + 0.5).
        const [sx, sy] = toScreen([tx * span - 0.5, ty * span - 0.5]);
        ctx.drawImage(t.img, sx, sy, t.img.width * f * S.scale, t.img.height * f * S.scale);
      }
    }
  }

  function levelForScale() {
    const n = S.map.levels.length;
    return Math.max(0, Math.min(n - 1, Math.floor(Math.log2(1 / S.scale))));
  }

  // ---- drawing --------------------------------------------------------------------------
  let drawQueued = false;
  function requestDraw() {
    if (!drawQueued) {
      drawQueued = true;
      requestAnimationFrame(() => { drawQueued = false; draw(); drawPlot(); });
    }
  }

  function polyline(points, colour, width, dash) {
    const pts = points.filter((p) => p);
    if (pts.length < 2) return;
    ctx.strokeStyle = colour; ctx.lineWidth = width; ctx.setLineDash(dash || []);
    ctx.beginPath();
    pts.forEach((p, i) => { const [x, y] = toScreen(p); if (i) ctx.lineTo(x, y); else ctx.moveTo(x, y); });
    ctx.stroke();
    ctx.setLineDash([]);
  }

  function polygon(points, colour) {
    if (!points) return;
    ctx.strokeStyle = colour; ctx.lineWidth = 1.5;
    ctx.beginPath();
    points.forEach((p, i) => { const [x, y] = toScreen(p); if (i) ctx.lineTo(x, y); else ctx.moveTo(x, y); });
    ctx.closePath();
    ctx.stroke();
  }

  function arrow(centre, angle, colour) {
    if (!centre || angle === null || angle === undefined) return;
    const [x, y] = toScreen(centre);
    const L = 22;
    const [ex, ey] = [x + L * Math.cos(angle), y + L * Math.sin(angle)];
    ctx.strokeStyle = colour; ctx.fillStyle = colour; ctx.lineWidth = 2.5;
    ctx.beginPath(); ctx.moveTo(x, y); ctx.lineTo(ex, ey); ctx.stroke();
    ctx.beginPath(); ctx.arc(x, y, 4, 0, 2 * Math.PI); ctx.fill();
  }

  function marker(p, label, fill) {
    const [x, y] = toScreen(p);
    ctx.fillStyle = fill; ctx.strokeStyle = '#000'; ctx.lineWidth = 1.5;
    ctx.beginPath(); ctx.arc(x, y, 9, 0, 2 * Math.PI); ctx.fill(); ctx.stroke();
    ctx.fillStyle = '#000'; ctx.font = 'bold 11px sans-serif'; ctx.textAlign = 'center';
    ctx.textBaseline = 'middle'; ctx.fillText(label, x, y + 0.5);
  }

  function draw() {
    const dpr = window.devicePixelRatio || 1;
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    ctx.clearRect(0, 0, view.clientWidth, view.clientHeight);
    if (!S.map) return;
    const top = S.map.levels.length - 1, level = levelForScale();
    // The coarsest level first, so that the view is never empty while finer tiles load.
    drawLayer('mosaic', top);
    if (level !== top) drawLayer('mosaic', level);
    if (S.showValid) drawLayer('valid', level);
    if (S.showCost) drawLayer('cost', level);
    const live = S.live;
    polyline(live.trailTrue, '#3d3', 2);
    polyline(live.trailEst, '#f33', 2);
    if (S.route) {
      for (const leg of S.route.legs) {
        polyline(leg.path, '#2ee', 2.5, [8, 5]);
        for (const w of leg.waypoints) {
          const [x, y] = toScreen(w);
          ctx.fillStyle = '#fff'; ctx.fillRect(x - 2.5, y - 2.5, 5, 5);
        }
      }
    }
    for (const m of live.matches) {
      const [x, y] = toScreen(m);
      ctx.strokeStyle = '#fc3'; ctx.lineWidth = 1.5;
      ctx.beginPath(); ctx.arc(x, y, 6, 0, 2 * Math.PI); ctx.stroke();
    }
    for (const p of live.lost) {
      const [x, y] = toScreen(p);
      ctx.strokeStyle = '#f0f'; ctx.lineWidth = 2;
      ctx.beginPath(); ctx.moveTo(x - 6, y - 6); ctx.lineTo(x + 6, y + 6);
      ctx.moveTo(x + 6, y - 6); ctx.lineTo(x - 6, y + 6); ctx.stroke();
    }
    marker(S.map.start, 'S', '#fff');
    S.goals.forEach((g, i) => {
      const p = S.dragGoal && S.dragGoal.index === i ? S.dragGoal.at : g;
      marker(p, String(i + 1), live.reached.has(i) ? '#4d4' : '#fd2');
    });
    const last = live.last;
    if (last) {
      polygon(last.truth.footprint, '#3d3');
      arrow(last.truth.centre, last.truth.up_rad, '#3d3');
      if (last.est) {
        polygon(last.est.footprint, '#f33');
        arrow(last.est.centre, last.est.up_rad, '#f33');
      }
    }
  }

  function drawPlot() {
    const w = plot.width, h = plot.height, e = S.live.errors;
    pctx.clearRect(0, 0, w, h);
    const tMax = Math.max(10, e.length ? e[e.length - 1][0] : 0);
    const eMax = Math.max(0.05, ...e.map((p) => p[1]));
    const X = (t) => 30 + (w - 36) * t / tMax, Y = (v) => h - 16 - (h - 24) * v / eMax;
    pctx.strokeStyle = '#555'; pctx.lineWidth = 1;
    pctx.beginPath(); pctx.moveTo(30, 6); pctx.lineTo(30, h - 16); pctx.lineTo(w - 4, h - 16); pctx.stroke();
    pctx.fillStyle = '#999'; pctx.font = '10px sans-serif';
    pctx.fillText(eMax.toFixed(2), 2, 12); pctx.fillText('0', 18, h - 16);
    pctx.fillText(`${tMax.toFixed(0)} s`, w - 34, h - 4);
    pctx.strokeStyle = '#f66'; pctx.lineWidth = 1.5; pctx.beginPath();
    e.forEach(([t, v], i) => { if (i) pctx.lineTo(X(t), Y(v)); else pctx.moveTo(X(t), Y(v)); });
    pctx.stroke();
    pctx.strokeStyle = '#fc3';
    for (const [t, v] of S.live.errors.filter((p) => p[2])) {
      pctx.beginPath(); pctx.arc(X(t), Y(v), 3.5, 0, 2 * Math.PI); pctx.stroke();
    }
  }

  // ---- goals and the plan ---------------------------------------------------------------
  function showRefusal(text) {
    const r = $('refusal');
    r.textContent = text;
    r.hidden = false;
  }
  function hideRefusal() { $('refusal').hidden = true; }

  function showRoute() {
    const list = $('goal-list');
    list.innerHTML = '';
    S.goals.forEach((g, i) => {
      const li = document.createElement('li');
      const leg = S.route && S.route.legs[i];
      li.textContent = `(${g[0].toFixed(0)}, ${g[1].toFixed(0)})` + (leg ? ` ${leg.length_m.toFixed(2)} m` : '');
      if (S.live.reached.has(i)) li.className = 'reached';
      const del = document.createElement('button');
      del.textContent = '×'; del.title = 'delete this goal';
      del.onclick = () => setGoals(S.goals.filter((_, k) => k !== i));
      li.appendChild(del);
      list.appendChild(li);
    });
    const p = $('plan-length');
    if (S.route && S.route.legs.length) {
      p.textContent = `path ${S.route.length_m.toFixed(2)} m (cost ${S.route.path_cost.toFixed(1)})`;
      p.dataset.lengthM = String(S.route.length_m);
      p.dataset.pathCost = String(S.route.path_cost);
    } else {
      p.textContent = 'no path';
      p.dataset.lengthM = '';
      p.dataset.pathCost = '';
    }
  }

  // Plans `goals`; they become the station's only if the planner accepts them all.
  async function setGoals(goals) {
    const seq = ++S.planSeq;
    let route = null, refusal = null;
    if (goals.length) {
      const r = await fetch('/api/plan', {
        method: 'POST', headers: { 'Content-Type': 'application/json' },
        body: JSON.stringify({ goals }),
      });
      const body = await r.json();
      if (r.ok) route = body; else refusal = body.error || `planning failed (${r.status})`;
    }
    if (seq !== S.planSeq) return false;
    if (refusal) {
      showRefusal(refusal);
      requestDraw();
      return false;
    }
    hideRefusal();
    S.goals = goals;
    S.route = route;
    showRoute();
    requestDraw();
    return true;
  }

  function goalAt(q) {
    for (let i = S.goals.length - 1; i >= 0; i--) {
      const [x, y] = toScreen(S.goals[i]);
      if (Math.hypot(x - q[0], y - q[1]) <= 10) return i;
    }
    return -1;
  }

  // ---- pointer --------------------------------------------------------------------------
  view.addEventListener('mousedown', (e) => {
    if (e.button !== 0) return;
    const q = canvasPoint(e);
    const g = goalAt(q);
    S.pointer = { start: q, last: q, moved: 0, goal: g };
    if (g >= 0) S.dragGoal = { index: g, at: S.goals[g].slice() };
  });
  window.addEventListener('mousemove', (e) => {
    const p = S.pointer;
    if (!p) return;
    const q = canvasPoint(e);
    p.moved = Math.max(p.moved, Math.hypot(q[0] - p.start[0], q[1] - p.start[1]));
    if (p.goal >= 0) {
      S.dragGoal.at = toMosaic(q);
    } else {
      S.ox += q[0] - p.last[0]; S.oy += q[1] - p.last[1];
    }
    p.last = q;
    requestDraw();
  });
  window.addEventListener('mouseup', (e) => {
    const p = S.pointer;
    if (!p || e.button !== 0) return;
    S.pointer = null;
    const q = canvasPoint(e);
    if (p.goal >= 0) {
      const at = S.dragGoal.at;
      S.dragGoal = null;
      if (p.moved > 3) {
        const goals = S.goals.slice();
        goals[p.goal] = [Math.round(at[0]), Math.round(at[1])];
        setGoals(goals);
      }
      requestDraw();
    } else if (p.moved <= 3) {
      const m = toMosaic(q);
      setGoals(S.goals.concat([[Math.round(m[0]), Math.round(m[1])]]));
    }
  });
  const deleteAt = (e) => {
    const g = goalAt(canvasPoint(e));
    if (g >= 0) {
      e.preventDefault();
      setGoals(S.goals.filter((_, k) => k !== g));
    }
  };
  view.addEventListener('contextmenu', deleteAt);
  view.addEventListener('dblclick', deleteAt);
  view.addEventListener('wheel', (e) => {
    e.preventDefault();
    const q = canvasPoint(e), m = toMosaic(q);
    const k = Math.exp(-e.deltaY * 0.0015);
    S.scale = Math.min(16, Math.max(0.01, S.scale * k));
    S.ox = q[0] - m[0] * S.scale; S.oy = q[1] - m[1] * S.scale;
    requestDraw();
  }, { passive: false });

  // ---- the mission ----------------------------------------------------------------------
  async function post(path, body) {
    const r = await fetch(path, {
      method: 'POST', headers: { 'Content-Type': 'application/json' },
      body: body === undefined ? '{}' : JSON.stringify(body),
    });
    const j = await r.json();
    if (!r.ok) showRefusal(j.error || `${path}: ${r.status}`);
    return j;
  }

  $('start').onclick = () => post('/api/mission/start', {
    goals: S.goals,
    pose: $('pose').value,
    speed: Number($('speed').value),
    duration_s: Number($('duration').value),
  });
  $('pause').onclick = () => post(S.phase === 'paused' ? '/api/mission/resume' : '/api/mission/pause');
  $('stop').onclick = () => post('/api/mission/stop');
  $('clear-goals').onclick = () => setGoals([]);
  $('show-valid').onchange = (e) => { S.showValid = e.target.checked; requestDraw(); };
  $('show-cost').onchange = (e) => { S.showCost = e.target.checked; requestDraw(); };

  function setPhase(phase, text) {
    S.phase = phase;
    const flying = phase === 'running' || phase === 'paused' || phase === 'stopping';
    $('start').disabled = flying;
    $('pause').disabled = !(phase === 'running' || phase === 'paused');
    $('pause').textContent = phase === 'paused' ? 'Resume' : 'Pause';
    $('stop').disabled = !(phase === 'running' || phase === 'paused');
    $('mission-status').textContent = text || phase;
  }

  function onEvent(ev) {
    const live = S.live;
    switch (ev.type) {
      case 'status':
        setPhase(ev.phase, ev.phase + (ev.mission ? ` (mission ${ev.mission})` : '')
          + (ev.error ? `: ${ev.error}` : ''));
        break;
      case 'started':
        S.live = freshLive(ev.mission);
        setPhase('running', `running (mission ${ev.mission}) → ${ev.out}`);
        // A page that joins late, or watches a mission another client started, shows that
        // mission's goals and route.
        if (JSON.stringify(ev.goals) !== JSON.stringify(S.goals)) setGoals(ev.goals);
        break;
      case 'state': {
        if (ev.mission !== live.mission) S.live = freshLive(ev.mission);
        const l = S.live;
        l.states += 1;
        l.last = ev;
        if (!l.first) l.first = ev;
        l.goalsReached = ev.goals_reached;
        l.trailTrue.push(ev.truth.centre);
        l.trailEst.push(ev.est ? ev.est.centre : null);
        if (ev.mosaic_match && ev.est) l.matches.push(ev.est.centre);
        if (ev.error_m !== null && ev.error_m !== undefined) l.errors.push([ev.t, ev.error_m, ev.mosaic_match]);
        $('live-readout').textContent = `t ${ev.t.toFixed(1)} s, goals reached ${ev.goals_reached}/${S.goals.length}`
          + (ev.error_m !== null ? `, error ${ev.error_m.toFixed(3)} m` : ', lost');
        break;
      }
      case 'docked':
        if (ev.record && ev.record.reached) { live.reached.add(ev.goal); showRoute(); }
        break;
      case 'lost':
        live.lost.push(ev.at);
        break;
      case 'finished':
        setPhase('finished', `finished (mission ${ev.mission}): ${ev.summary.goals_reached}/${ev.summary.goals_total} goals reached; written to ${ev.out}`);
        break;
      case 'failed':
        setPhase('failed', `failed (mission ${ev.mission}): ${ev.error}`);
        break;
      default:
        break;
    }
    requestDraw();
  }

  function listen() {
    const es = new EventSource('/api/events');
    es.onmessage = (m) => { try { onEvent(JSON.parse(m.data)); } catch (err) { console.error(err); } };
  }

  async function init() {
    S.map = await (await fetch('/api/map')).json();
    window.addEventListener('resize', () => { resize(); });
    resize();
    fit();
    showRoute();
    listen();
    requestDraw();
  }
  init();

  // What a script (or the browser test) may ask of the page.
  return {
    state: S,
    screenOf: (p) => { const r = view.getBoundingClientRect(); const [x, y] = toScreen(p); return [x + r.left, y + r.top]; },
    mosaicOf: (q) => { const r = view.getBoundingClientRect(); return toMosaic([q[0] - r.left, q[1] - r.top]); },
    tilesPending: () => S.pending,
    ready: () => S.map !== null,
  };
})();
window.station = station;
