// The dqdmp dashboard: one more client of the gateway's /v1 API. No framework, no build step;
// the token lives in this closure only (never in storage), so closing the tab forgets it.
'use strict';

(() => {
  // Every error the page meets is shown on it and kept here, so a browser test can fail on it.
  const pageErrors = [];
  window.__dqdmp = { errors: pageErrors, ready: false };
  const fatal = (text) => {
    pageErrors.push(text);
    const el = document.getElementById('fatal');
    if (el) {
      el.hidden = false;
      el.textContent = 'The page hit an error: ' + text;
    }
  };
  window.addEventListener('error', (e) => fatal(String(e.message || e)));
  window.addEventListener('unhandledrejection', (e) => {
    const r = e.reason;
    fatal('unhandled: ' + (r && r.message ? r.message : String(r)));
  });

  const $ = (id) => document.getElementById(id);
  let token = null;

  class ApiError extends Error {
    constructor(status, code, message, minTau) {
      super(message);
      this.status = status;
      this.code = code;
      this.minTau = minTau;
    }
  }

  const headers = (extra) => {
    const h = Object.assign({}, extra || {});
    if (token) h.Authorization = 'Bearer ' + token;
    return h;
  };

  async function failure(r) {
    let code = 'http_' + r.status;
    let message = r.statusText || 'request failed';
    let minTau;
    const ct = r.headers.get('content-type') || '';
    if (ct.includes('json')) {
      const j = await r.json().catch(() => null);
      if (j && j.error) {
        code = j.error.code;
        message = j.error.message;
        minTau = j.error.min_tau;
      }
    }
    if (r.status === 401) askToken(message);
    return new ApiError(r.status, code, message, minTau);
  }

  async function api(method, path, body) {
    const init = { method, headers: headers() };
    if (body !== undefined) {
      init.headers['Content-Type'] = 'application/json';
      init.body = JSON.stringify(body);
    }
    let r;
    try {
      r = await fetch(path, init);
    } catch (e) {
      throw new ApiError(0, 'unreachable', 'the gateway does not answer (' + e.message + ')');
    }
    if (!r.ok) throw await failure(r);
    const ct = r.headers.get('content-type') || '';
    return ct.includes('json') ? r.json() : r.text();
  }

  // Server-Sent Events over fetch: EventSource cannot send the bearer header.
  async function sse(path, onEvent, signal) {
    let r;
    try {
      r = await fetch(path, { headers: headers({ Accept: 'text/event-stream' }), signal });
    } catch (e) {
      throw new ApiError(0, 'unreachable', 'the gateway does not answer (' + e.message + ')');
    }
    if (!r.ok) throw await failure(r);
    const reader = r.body.pipeThrough(new TextDecoderStream()).getReader();
    let buf = '';
    for (;;) {
      const { value, done } = await reader.read();
      if (done) return;
      buf += value.replace(/\r/g, '');
      let i;
      while ((i = buf.indexOf('\n\n')) >= 0) {
        const block = buf.slice(0, i);
        buf = buf.slice(i + 2);
        let ev = 'message';
        const data = [];
        for (const line of block.split('\n')) {
          if (line === '' || line.startsWith(':')) continue;
          const c = line.indexOf(':');
          const field = c < 0 ? line : line.slice(0, c);
          let v = c < 0 ? '' : line.slice(c + 1);
          if (v.startsWith(' ')) v = v.slice(1);
          if (field === 'event') ev = v;
          else if (field === 'data') data.push(v);
        }
        if (data.length) onEvent(ev, data.join('\n'));
      }
    }
  }

  function setMsg(el, text, kind) {
    el.textContent = text;
    el.className = 'msg' + (kind ? ' ' + kind : '');
  }

  const showError = (el, e) => setMsg(el, (e.code ? e.code + ': ' : '') + e.message, 'error');

  function el(tag, attrs, ...children) {
    const e = document.createElement(tag);
    for (const [k, v] of Object.entries(attrs || {})) {
      if (k === 'class') e.className = v;
      else if (k.startsWith('on')) e.addEventListener(k.slice(2), v);
      else e.setAttribute(k, v);
    }
    for (const c of children) {
      if (c === null || c === undefined) continue;
      e.append(c instanceof Node ? c : String(c));
    }
    return e;
  }

  const num = (v, digits) => (typeof v === 'number' && isFinite(v) ? v.toFixed(digits) : '–');
  const mm = (m) => num(m * 1e3, 3) + ' mm';
  const when = (ms) => new Date(ms).toLocaleString();

  // Replaces a table body only when its data changed, so focus and selection survive a poll.
  const lastRender = new Map();
  function renderOnce(key, data, fn) {
    const s = JSON.stringify(data);
    if (lastRender.get(key) === s) return;
    lastRender.set(key, s);
    fn(data);
  }

  function fillSelect(sel, options, prefer) {
    const keep = prefer !== undefined ? prefer : sel.value;
    sel.replaceChildren(...options.map(([v, label]) => el('option', { value: v }, label)));
    if (options.some(([v]) => v === keep)) sel.value = keep;
  }

  // ---- token ----------------------------------------------------------------------------
  let tokenWaiters = [];
  function askToken(message) {
    const f = $('token-form');
    if (f.hidden) {
      f.hidden = false;
      $('token').focus();
    }
    setMsg($('token-msg'), token ? 'the token was refused: ' + message : '', token ? 'error' : '');
    setConn('token needed', 'warn');
  }
  $('token-form').addEventListener('submit', async (ev) => {
    ev.preventDefault();
    token = $('token').value.trim();
    try {
      await api('GET', '/v1/arms');
      $('token-form').hidden = true;
      $('token').value = '';
      const w = tokenWaiters;
      tokenWaiters = [];
      w.forEach((f) => f());
      refreshAll();
    } catch (e) {
      showError($('token-msg'), e);
    }
  });
  const tokenAccepted = () => new Promise((res) => tokenWaiters.push(res));

  function setConn(text, kind) {
    const c = $('conn');
    c.textContent = text;
    c.className = 'pill ' + (kind || '');
  }

  // ---- services and arms ----------------------------------------------------------------
  async function refreshHealth() {
    try {
      const h = await api('GET', '/v1/health');
      $('version').textContent = 'gateway ' + h.version;
      const list = h.services.map((s) => s.service + (s.instance ? ' (' + s.instance + ')' : ''));
      $('services-list').textContent = list.length ? list.join(', ') : 'none seen';
    } catch (e) {
      $('services-list').textContent = 'unknown: ' + e.message;
      setConn('gateway unreachable', 'err');
    }
  }

  const paths = { cur: {}, ref: {}, now: {} };
  let events = 0;
  let lastRate = performance.now();

  function renderArms(arms) {
    const rows = arms.map((a) => {
      const s = a.state;
      if (!s) {
        return el('tr', {}, el('th', { scope: 'row' }, a.arm), el('td', { colspan: 7, class: 'muted' }, 'never seen'));
      }
      const t = s.pose.translation;
      return el('tr', { 'data-arm': a.arm },
        el('th', { scope: 'row' }, a.arm),
        el('td', {}, el('span', { class: 'pill st-' + s.status }, s.status)),
        el('td', {}, s.owner || '–'),
        el('td', { class: s.error ? 'error' : 'muted' }, s.error || 'none'),
        el('td', {}, t.map((x) => num(x, 4)).join(', ')),
        el('td', {}, mm(s.tracking_error_m) + ', ' + num(s.tracking_error_rad, 4) + ' rad'),
        el('td', {}, s.refused_commands),
        el('td', {}, a.age_s === null ? '–' : num(a.age_s * 1e3, 0) + ' ms'));
    });
    $('arms-table').tBodies[0].replaceChildren(...rows);
  }

  function onArms(body) {
    const v = JSON.parse(body);
    renderArms(v.arms);
    for (const a of v.arms) {
      if (!a.state) continue;
      const p = a.state.pose.translation;
      paths.now[a.arm] = p;
      const line = paths.cur[a.arm] || (paths.cur[a.arm] = []);
      const q = line[line.length - 1];
      // Half a millimetre between points: a still arm adds nothing, a moving one a smooth line.
      if (!q || Math.hypot(p[0] - q[0], p[1] - q[1], p[2] - q[2]) > 5e-4) {
        line.push(p);
        if (line.length > 20000) line.splice(0, line.length - 20000);
      }
    }
    events += 1;
    const now = performance.now();
    if (now - lastRate > 1000) {
      $('arms-rate').textContent = '(' + num((events * 1000) / (now - lastRate), 0) + ' events/s)';
      events = 0;
      lastRate = now;
    }
    schedulePaths();
  }

  async function watchArms() {
    let delay = 500;
    for (;;) {
      try {
        await sse('/v1/arms/events', (ev, data) => {
          if (ev === 'arms') {
            onArms(data);
            setConn('live', 'ok');
            setMsg($('arms-msg'), '');
            delay = 500;
          } else if (ev === 'error') {
            const e = JSON.parse(data);
            setMsg($('arms-msg'), 'arm states: ' + e.code + ': ' + e.message, 'error');
          }
        });
        setConn('reconnecting…', 'warn');
      } catch (e) {
        if (e.status === 401) {
          await tokenAccepted();
          continue;
        }
        showError($('arms-msg'), e);
        setConn(e.status === 0 ? 'gateway unreachable' : 'arm states unavailable', 'err');
      }
      await new Promise((r) => setTimeout(r, delay));
      delay = Math.min(delay * 2, 5000);
    }
  }

  // ---- paths (SVG top and side views) ----------------------------------------------------
  let pathsPending = false;
  function schedulePaths() {
    if (pathsPending) return;
    pathsPending = true;
    setTimeout(() => {
      pathsPending = false;
      drawPaths();
    }, 100);
  }

  const SVGNS = 'http://www.w3.org/2000/svg';
  function svgEl(tag, attrs) {
    const e = document.createElementNS(SVGNS, tag);
    for (const [k, v] of Object.entries(attrs)) e.setAttribute(k, v);
    return e;
  }

  function drawView(svg, ia, ib) {
    const W = 400;
    const H = 300;
    const M = 28;
    const all = [];
    for (const set of [paths.cur, paths.ref]) for (const l of Object.values(set)) all.push(...l);
    all.push(...Object.values(paths.now));
    svg.replaceChildren();
    if (!all.length) {
      const t = svgEl('text', { x: 20, y: 30, class: 'axis' });
      t.textContent = 'no arm state yet';
      svg.append(t);
      return;
    }
    let [a0, a1, b0, b1] = [Infinity, -Infinity, Infinity, -Infinity];
    for (const p of all) {
      a0 = Math.min(a0, p[ia]);
      a1 = Math.max(a1, p[ia]);
      b0 = Math.min(b0, p[ib]);
      b1 = Math.max(b1, p[ib]);
    }
    // Equal scale on both axes, at least 10 cm across, a margin around the paths.
    const span = Math.max(a1 - a0, ((b1 - b0) * (W - 2 * M)) / (H - 2 * M), 0.1) * 1.1;
    const ca = (a0 + a1) / 2;
    const cb = (b0 + b1) / 2;
    const k = (W - 2 * M) / span;
    const X = (v) => W / 2 + (v - ca) * k;
    const Y = (v) => H / 2 - (v - cb) * k;
    const step = span > 1 ? 0.2 : span > 0.4 ? 0.1 : 0.05;
    const label = (v) => (Math.abs(v) < 1e-9 ? '0' : v.toFixed(2));
    for (let v = Math.ceil((ca - span / 2) / step) * step; v <= ca + span / 2; v += step) {
      svg.append(svgEl('line', { x1: X(v), x2: X(v), y1: 0, y2: H, class: 'grid' }));
      const t = svgEl('text', { x: X(v) + 2, y: H - 4, class: 'axis' });
      t.textContent = label(v);
      svg.append(t);
    }
    const hb = (span * (H - 2 * M)) / (W - 2 * M) / 2 + M / k;
    for (let v = Math.ceil((cb - hb) / step) * step; v <= cb + hb; v += step) {
      svg.append(svgEl('line', { x1: 0, x2: W, y1: Y(v), y2: Y(v), class: 'grid' }));
      const t = svgEl('text', { x: 2, y: Y(v) - 2, class: 'axis' });
      t.textContent = label(v);
      svg.append(t);
    }
    const poly = (pts, cls) => {
      if (pts.length < 2) return;
      const d = pts.map((p) => X(p[ia]).toFixed(1) + ',' + Y(p[ib]).toFixed(1)).join(' ');
      svg.append(svgEl('polyline', { points: d, class: cls }));
    };
    for (const [arm, pts] of Object.entries(paths.ref)) poly(pts, arm + ' ref');
    for (const [arm, pts] of Object.entries(paths.cur)) poly(pts, arm);
    for (const [arm, p] of Object.entries(paths.now)) {
      svg.append(svgEl('circle', { cx: X(p[ia]), cy: Y(p[ib]), r: 4, class: 'dot-' + arm }));
      const t = svgEl('text', { x: X(p[ia]) + 6, y: Y(p[ib]) - 6, class: 'axis' });
      t.textContent = arm;
      svg.append(t);
    }
  }

  function drawPaths() {
    drawView($('path-top'), 0, 1);
    drawView($('path-side'), 0, 2);
  }

  $('paths-clear').addEventListener('click', () => {
    paths.cur = {};
    paths.ref = {};
    drawPaths();
  });

  // A new execution: what was drawn becomes the reference, the new run starts from here.
  function newRun() {
    paths.ref = paths.cur;
    paths.cur = {};
    for (const [arm, p] of Object.entries(paths.now)) paths.cur[arm] = [p];
  }

  // ---- demonstrations -------------------------------------------------------------------
  let demos = [];
  async function refreshDemos(select) {
    try {
      const v = await api('GET', '/v1/demonstrations');
      demos = v.demonstrations;
      setMsg($('demos-msg'), demos.length ? '' : 'none yet: upload a file or record one');
      renderOnce('demos', demos, (list) => {
        const rows = list.map((d) => el('tr', { 'data-id': d.id },
          el('td', {}, d.id), el('td', {}, d.name), el('td', {}, d.source),
          el('td', {}, d.arms.map((a) => a.arm + ' (' + a.format + ')').join(', ')),
          el('td', {}, d.arms.map((a) => a.samples).join(' / ')),
          el('td', {}, d.arms.map((a) => num(a.duration_s, 2) + ' s').join(' / ')),
          el('td', {}, when(d.created_unix_ms)),
          el('td', {}, el('button', { type: 'button', onclick: () => pickDemo(d) }, 'Learn…'))));
        $('demos-table').tBodies[0].replaceChildren(...rows);
      });
      fillSelect($('learn-demo'), demos.slice().reverse().map((d) => [d.id, d.id + ' ' + d.name]), select);
    } catch (e) {
      if (e.status !== 401) showError($('demos-msg'), e);
    }
  }

  function pickDemo(d) {
    $('learn-demo').value = d.id;
    if (!$('learn-name').value) $('learn-name').value = d.name;
    $('learn-name').focus();
  }

  const formatOf = (name) => {
    const n = name.toLowerCase();
    if (n.endsWith('.csv')) return 'csv';
    if (n.endsWith('.tsv') || n.endsWith('.qtm')) return 'qtm';
    return 'tum';
  };

  $('upload-form').addEventListener('submit', async (ev) => {
    ev.preventDefault();
    const msg = $('upload-msg');
    const arms = {};
    try {
      for (const arm of ['left', 'right']) {
        const f = $('file-' + arm).files[0];
        if (!f) continue;
        const entry = { format: $('format-' + arm).value || formatOf(f.name), data: await f.text() };
        const body = $('body-' + arm).value.trim();
        if (body) entry.body = body;
        arms[arm] = entry;
      }
    } catch (e) {
      setMsg(msg, 'cannot read the file: ' + e.message, 'error');
      return;
    }
    if (!Object.keys(arms).length) {
      setMsg(msg, 'choose a file for at least one arm', 'error');
      return;
    }
    $('upload-btn').disabled = true;
    setMsg(msg, 'uploading…');
    try {
      const d = await api('POST', '/v1/demonstrations', { name: $('upload-name').value.trim(), arms });
      setMsg(msg, 'stored ' + d.id + ': ' + d.arms.map((a) => a.arm + ' ' + a.samples + ' samples, ' + num(a.duration_s, 2) + ' s').join('; '), 'ok');
      await refreshDemos(d.id);
      if (!$('learn-name').value) $('learn-name').value = d.name;
    } catch (e) {
      showError(msg, e);
    } finally {
      $('upload-btn').disabled = false;
    }
  });

  $('record-source').addEventListener('change', () => {
    const mocap = $('record-source').value === 'mocap';
    $('record-arms').hidden = mocap;
    $('record-bodies').hidden = !mocap;
  });

  let recording = null;
  let recTimer = null;
  $('record-form').addEventListener('submit', async (ev) => {
    ev.preventDefault();
    const msg = $('record-msg');
    const source = $('record-source').value;
    const body = { name: $('record-name').value.trim(), source };
    const dec = Number($('record-decimate').value);
    if (dec) body.decimate = dec;
    if (source === 'mocap') {
      const b = {};
      for (const arm of ['left', 'right']) {
        const v = $('rec-body-' + arm).value.trim();
        if (v) b[arm] = v;
      }
      body.bodies = b;
    } else {
      body.arms = ['left', 'right'].filter((a) => $('rec-' + a).checked);
    }
    try {
      recording = await api('POST', '/v1/recordings', body);
      $('record-start').disabled = true;
      $('record-stop').disabled = false;
      $('record-stop').focus();
      const t0 = performance.now();
      const tick = () => setMsg(msg, 'recording ' + recording.id + ' (' + recording.source + '): ' + num((performance.now() - t0) / 1000, 1) + ' s');
      tick();
      recTimer = setInterval(tick, 500);
    } catch (e) {
      showError(msg, e);
    }
  });

  $('record-stop').addEventListener('click', async () => {
    const msg = $('record-msg');
    if (!recording) return;
    try {
      const d = await api('POST', '/v1/recordings/' + encodeURIComponent(recording.id) + '/stop');
      clearInterval(recTimer);
      recording = null;
      $('record-start').disabled = false;
      $('record-stop').disabled = true;
      setMsg(msg, 'stored ' + d.id + ': ' + d.arms.map((a) => a.arm + ' ' + a.samples + ' samples').join('; '), 'ok');
      await refreshDemos(d.id);
    } catch (e) {
      // The recording goes on (nothing recorded is dropped): stop again once it is valid.
      clearInterval(recTimer);
      setMsg(msg, e.code + ': ' + e.message + ' (still recording; stop again later)', 'error');
    }
  });

  // ---- skills ---------------------------------------------------------------------------
  let skills = [];
  async function refreshSkills(select) {
    try {
      const v = await api('GET', '/v1/skills');
      skills = v.skills;
      setMsg($('skills-msg'), skills.length ? '' : 'none yet: learn one from a demonstration');
      renderOnce('skills', skills, (list) => {
        const rows = list.map((s) => {
          const del = el('button', { type: 'button', class: 'danger' }, 'Delete');
          del.addEventListener('click', () => deleteSkill(s, del));
          return el('tr', { 'data-skill': s.name },
            el('td', {}, s.name), el('td', {}, 'v' + s.version), el('td', {}, s.method), el('td', {}, s.arms.join(', ')),
            el('td', {}, s.basis), el('td', {}, s.k), el('td', {}, s.alpha_s), el('td', {}, num(s.duration_s, 2) + ' s'),
            el('td', {}, s.training_errors.map((e) => e.arm + ' ' + mm(e.position_max_m) + ', ' + num(e.rotation_max_rad, 4) + ' rad').join('; ')),
            el('td', { class: 'row' },
              el('button', { type: 'button', onclick: () => showPlot(s) }, 'Plot'),
              el('button', { type: 'button', onclick: () => pickSkill(s) }, 'Execute…'), del));
        });
        $('skills-table').tBodies[0].replaceChildren(...rows);
      });
      fillSelect($('exec-skill'), skills.map((s) => [s.name, s.name + ' v' + s.version]), select);
    } catch (e) {
      if (e.status !== 401) showError($('skills-msg'), e);
    }
  }

  function pickSkill(s) {
    $('exec-skill').value = s.name;
    $('exec-btn').focus();
  }

  async function deleteSkill(s, btn) {
    // Two presses: a stray Enter on a focused button must not delete every version.
    if (btn.dataset.armed !== '1') {
      btn.dataset.armed = '1';
      btn.textContent = 'Delete all versions?';
      setTimeout(() => {
        btn.dataset.armed = '';
        btn.textContent = 'Delete';
      }, 4000);
      return;
    }
    try {
      const r = await api('DELETE', '/v1/skills/' + encodeURIComponent(s.name));
      setMsg($('skills-msg'), 'deleted ' + r.deleted + ' (' + r.versions + ' versions)', 'ok');
      $('plot').hidden = true;
      lastRender.delete('skills');
      await refreshSkills();
    } catch (e) {
      showError($('skills-msg'), e);
    }
  }

  let plotUrl = null;
  async function showPlot(s) {
    setMsg($('skills-msg'), 'plotting ' + s.name + ' v' + s.version + '…');
    try {
      const svg = await api('GET', '/v1/skills/' + encodeURIComponent(s.name) + '/plot.svg?version=' + s.version);
      if (plotUrl) URL.revokeObjectURL(plotUrl);
      plotUrl = URL.createObjectURL(new Blob([svg], { type: 'image/svg+xml' }));
      $('plot-img').src = plotUrl;
      $('plot-caption').textContent = s.name + ' v' + s.version + ': demonstration against the learned rollout';
      $('plot').hidden = false;
      setMsg($('skills-msg'), '');
    } catch (e) {
      showError($('skills-msg'), e);
    }
  }

  $('learn-form').addEventListener('submit', async (ev) => {
    ev.preventDefault();
    const msg = $('learn-msg');
    const body = {
      name: $('learn-name').value.trim(),
      demonstration: $('learn-demo').value,
      method: $('learn-method').value,
    };
    for (const [k, id] of [['basis', 'learn-basis'], ['k', 'learn-k'], ['alpha_s', 'learn-alpha']]) {
      const v = $(id).value;
      if (v !== '') body[k] = Number(v);
    }
    if (!body.demonstration) {
      setMsg(msg, 'choose a demonstration (upload or record one first)', 'error');
      return;
    }
    $('learn-btn').disabled = true;
    setMsg(msg, 'learning ' + body.name + ' from ' + body.demonstration + '…');
    try {
      const s = await api('POST', '/v1/skills', body);
      setMsg(msg, 'learned ' + s.name + ' v' + s.version + ': ' + s.training_errors.map((e) => e.arm + ' ' + mm(e.position_max_m) + ' max').join(', '), 'ok');
      await refreshSkills(s.name);
      showPlot(s);
    } catch (e) {
      showError(msg, e);
    } finally {
      $('learn-btn').disabled = false;
    }
  });

  // ---- executions -----------------------------------------------------------------------
  const execs = new Map();
  let current = null;
  const terminal = (st) => st === 'succeeded' || st === 'failed' || st === 'cancelled';

  $('exec-tau-mode').addEventListener('change', () => {
    $('exec-tau').disabled = $('exec-tau-mode').value !== 'value';
  });
  $('exec-start').addEventListener('change', () => {
    $('exec-transform').hidden = $('exec-start').value !== 'transform';
  });

  function execBody() {
    const body = {};
    const mode = $('exec-tau-mode').value;
    body.tau = mode === 'value' ? Number($('exec-tau').value) : mode;
    if ($('exec-start').value === 'transform') {
      const yaw = (Number($('tf-yaw').value) * Math.PI) / 180;
      body.start = {
        transform: {
          translation: ['tf-x', 'tf-y', 'tf-z'].map((id) => Number($(id).value)),
          rotation: [Math.cos(yaw / 2), 0, 0, Math.sin(yaw / 2)],
        },
      };
    } else {
      body.start = 'current';
    }
    return body;
  }

  async function execute() {
    const msg = $('exec-msg');
    const name = $('exec-skill').value;
    if (!name) {
      setMsg(msg, 'choose a skill (learn one first)', 'error');
      return;
    }
    const body = execBody();
    $('exec-btn').disabled = true;
    setMsg(msg, 'planning ' + name + '…');
    try {
      const r = await api('POST', '/v1/skills/' + encodeURIComponent(name) + '/executions', body);
      setMsg(msg, 'started ' + r.id, 'ok');
      newRun();
      track(r.id, name);
    } catch (e) {
      showError(msg, e);
      if (e.code === 'plan_rejected' && typeof e.minTau === 'number') {
        const t = Math.ceil(e.minTau * 100) / 100;
        msg.append(' ', el('button', {
          type: 'button', id: 'retry-min-tau',
          onclick: () => {
            $('exec-tau-mode').value = 'value';
            $('exec-tau').disabled = false;
            $('exec-tau').value = String(t);
            execute();
          },
        }, 'Retry at τ = ' + t));
        $('retry-min-tau').focus();
      }
    } finally {
      $('exec-btn').disabled = false;
    }
  }
  $('exec-form').addEventListener('submit', (ev) => {
    ev.preventDefault();
    execute();
  });

  function listItem(x) {
    if (!x.li) {
      x.li = el('li', { 'data-exec': x.id });
      $('exec-list').prepend(x.li);
    }
    x.li.replaceChildren(
      el('button', { type: 'button', class: 'secondary', onclick: () => show(x.id) }, x.id),
      ' ' + x.skill + ': ', el('span', { class: 'pill st-' + x.state }, x.state), ' ' + num(x.progress * 100, 0) + ' %');
  }

  function show(id) {
    current = id;
    renderCurrent();
  }

  function update(id, st) {
    const x = execs.get(id);
    Object.assign(x, { state: st.state, progress: st.progress, message: st.message, report: st.report, version: st.version });
    listItem(x);
    if (current === id) renderCurrent();
  }

  function renderCurrent() {
    const x = execs.get(current);
    if (!x) return;
    $('exec-current').hidden = false;
    $('exec-id').textContent = x.id;
    $('exec-skillv').textContent = x.skill + (x.version ? ' v' + x.version : '');
    $('exec-state').textContent = x.state;
    $('exec-state').className = 'pill st-' + x.state;
    $('exec-progress').value = x.progress;
    $('exec-pct').textContent = num(x.progress * 100, 0) + ' %';
    $('exec-message').textContent = x.message || '';
    $('exec-cancel').disabled = terminal(x.state);
    renderReport(x);
  }

  $('exec-cancel').addEventListener('click', async () => {
    const id = current;
    if (!id) return;
    $('exec-cancel').disabled = true;
    try {
      const st = await api('POST', '/v1/executions/' + encodeURIComponent(id) + '/cancel');
      update(id, st);
    } catch (e) {
      showError($('exec-msg'), e);
      $('exec-cancel').disabled = false;
    }
  });

  async function track(id, skill) {
    const x = { id, skill, state: 'pending', progress: 0, message: '', report: null };
    execs.set(id, x);
    current = id;
    update(id, x);
    try {
      await sse('/v1/executions/' + encodeURIComponent(id) + '/events', (ev, data) => {
        if (ev === 'progress' || ev === 'done') update(id, JSON.parse(data));
        else if (ev === 'error') {
          const e = JSON.parse(data);
          setMsg($('exec-msg'), id + ': ' + e.code + ': ' + e.message, 'error');
        }
      });
    } catch (e) {
      setMsg($('exec-msg'), id + ': event stream: ' + e.message + ' (polling instead)', 'error');
    }
    // The stream ended (done, its lifetime, or refused): poll until the execution has ended.
    while (!terminal(execs.get(id).state)) {
      await new Promise((r) => setTimeout(r, 500));
      try {
        update(id, await api('GET', '/v1/executions/' + encodeURIComponent(id)));
      } catch (e) {
        showError($('exec-msg'), e);
      }
    }
  }

  function table(head, rows) {
    return el('table', {},
      el('thead', {}, el('tr', {}, ...head.map((h) => el('th', { scope: 'col' }, h)))),
      el('tbody', {}, ...rows.map((r) => el('tr', {}, el('th', { scope: 'row' }, r[0]), ...r.slice(1).map((c) => el('td', {}, c))))));
  }

  function fmtValue(v) {
    if (typeof v === 'number') return Number.isInteger(v) ? String(v) : num(v, 3);
    if (v === null || v === undefined) return '–';
    return String(v);
  }

  function renderReport(x) {
    const box = $('report');
    const r = x.report;
    if (!r) {
      box.hidden = true;
      box.replaceChildren();
      return;
    }
    const key = x.id + JSON.stringify(r);
    if (box.dataset.key === key) return;
    box.dataset.key = key;
    const arms = Object.keys(r.arms || {});
    const parts = [el('h3', {}, 'Report: ' + r.skill + ' v' + r.version + ', ' + r.state)];
    parts.push(table(['', ''], [
      ['τ', fmtValue(r.tau)],
      ['start', r.start],
      ['duration (real / planned)', num(r.duration_s, 3) + ' s / ' + num(r.planned_duration_s, 3) + ' s'],
      ['approach to the start', num(r.approach_s, 3) + ' s'],
      ['commands per arm', fmtValue(r.commands)],
      ['sent ahead / worst lateness', num(r.lead_ms, 0) + ' ms / ' + num(r.max_tick_lateness_ms, 2) + ' ms'],
    ]));
    if (r.relative_pose) {
      const p = r.relative_pose;
      parts.push(el('h3', {}, 'Relative pose against the demonstration (' + p.frame + ')'));
      parts.push(table(['', 'measured', 'planned'], [
        ['max position error', mm(p.max_position_error_m), mm(p.planned_max_position_error_m)],
        ['max rotation error', num(p.max_rotation_error_rad, 5) + ' rad', num(p.planned_max_rotation_error_rad, 5) + ' rad'],
        ['rms position error', mm(p.rms_position_error_m), '–'],
      ]));
    }
    if (arms.length) {
      const a = (f) => arms.map((n) => f(r.arms[n]));
      parts.push(el('h3', {}, 'Tracking'));
      parts.push(table([''].concat(arms), [
        ['max position', ...a((v) => mm(v.tracking_error_max_m))],
        ['rms position', ...a((v) => mm(v.tracking_error_rms_m))],
        ['max rotation', ...a((v) => num(v.tracking_error_max_rad, 5) + ' rad')],
        ['rms rotation', ...a((v) => num(v.tracking_error_rms_rad, 5) + ' rad')],
        ['final position error', ...a((v) => mm(v.final_error_m))],
        ['latched error', ...a((v) => v.error || 'none')],
        ['refused commands', ...a((v) => fmtValue(v.refused_commands))],
      ]));
      const withStream = arms.filter((n) => r.arms[n].stream);
      if (withStream.length) {
        const keys = [...new Set(withStream.flatMap((n) => Object.keys(r.arms[n].stream)))];
        parts.push(el('h3', {}, 'The command stream as each arm saw it'));
        parts.push(table([''].concat(withStream), keys.map((k) => [k.replace(/_/g, ' '), ...withStream.map((n) => fmtValue(r.arms[n].stream[k]))])));
      }
    }
    if (r.stop) {
      const s = r.stop;
      const sa = Object.keys(s.arms || {});
      const kind = s.kind === 'path' ? 'along the paths, one time scaling' : s.kind;
      parts.push(el('h3', {}, 'How the arms stopped: ' + kind));
      const rows = [
        ['from sequence', fmtValue(s.from_sequence)],
        ['ramp', s.brake_ticks == null ? '–' : fmtValue(s.brake_ticks) + ' ticks'],
      ];
      if (s.why_independent) rows.push(['why not along the path', s.why_independent]);
      if (s.max_relative_deviation_m != null) {
        rows.push(['relative pose off the plan (max)', mm(s.max_relative_deviation_m) + ', ' + num(s.max_relative_deviation_rad, 5) + ' rad']);
      }
      parts.push(table(['', ''], rows));
      if (sa.length) {
        const a = (f) => sa.map((n) => f(s.arms[n]));
        parts.push(table([''].concat(sa), [
          ['ticks to rest', ...a((v) => fmtValue(v.ticks_to_rest) + (v.rested ? '' : ' (not seen at rest)'))],
          ['travel', ...a((v) => mm(v.travel_m))],
          ['max joint acceleration', ...a((v) => num(v.max_joint_acceleration_rad_s2, 2) + ' rad/s²')],
        ]));
      }
    }
    if (r.arm_errors && r.arm_errors.length) {
      parts.push(el('h3', { class: 'error' }, 'Arm errors'), el('ul', {}, ...r.arm_errors.map((e) => el('li', { class: 'error' }, e))));
    }
    box.replaceChildren(...parts);
    box.hidden = false;
  }

  // ---- start ----------------------------------------------------------------------------
  function refreshAll() {
    refreshHealth();
    refreshDemos();
    refreshSkills();
  }

  async function start() {
    drawPaths();
    await refreshHealth();
    try {
      await api('GET', '/v1/arms');
    } catch (e) {
      if (e.status === 401) await tokenAccepted();
    }
    await Promise.all([refreshDemos(), refreshSkills()]);
    watchArms();
    setInterval(refreshHealth, 3000);
    setInterval(() => {
      if (document.visibilityState === 'visible') {
        refreshDemos();
        refreshSkills();
      }
    }, 5000);
    window.__dqdmp.ready = true;
  }
  start();
})();
