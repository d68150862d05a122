// cablesus viewer: one run, replayed in three.js (docs/viewer.md).  DATA is set by the page.
(function () {
  "use strict";
  const D = window.CABLESUS_DATA;
  const N = D.n, F = D.t.length, THREE = window.THREE;
  const $ = (id) => document.getElementById(id);

  // -- the scene ------------------------------------------------------------------------
  const view = $("view");
  const renderer = new THREE.WebGLRenderer({ canvas: view, antialias: true, preserveDrawingBuffer: true });
  const scene = new THREE.Scene();
  scene.background = new THREE.Color(0xf4f5f7);
  const camera = new THREE.PerspectiveCamera(45, 1, 0.01, 5000);
  scene.add(new THREE.HemisphereLight(0xffffff, 0x888888, 1.1));
  const sun = new THREE.DirectionalLight(0xffffff, 0.8);
  sun.position.set(3, -2, 5);
  scene.add(sun);
  scene.up = new THREE.Vector3(0, 0, 1);
  camera.up.set(0, 0, 1);

  const [ha, hb] = D.plate_half;
  const plate = new THREE.Mesh(new THREE.BoxGeometry(2 * ha, 2 * hb, 0.01),
                               new THREE.MeshLambertMaterial({ color: 0x9aa3ad }));
  plate.matrixAutoUpdate = false;
  scene.add(plate);
  const axes = new THREE.AxesHelper(0.3);
  axes.matrixAutoUpdate = false;
  axes.visible = false;
  scene.add(axes);
  const plane = new THREE.LineLoop(new THREE.BufferGeometry().setAttribute(
    "position", new THREE.Float32BufferAttribute(new Float32Array(12), 3)),
    new THREE.LineDashedMaterial({ color: 0x777777, dashSize: 0.05, gapSize: 0.04 }));
  plane.frustumCulled = false;  // its bounds move every frame
  scene.add(plane);
  const ball = new THREE.Mesh(new THREE.SphereGeometry(0.03, 20, 14), new THREE.MeshLambertMaterial({ color: 0xd62728 }));
  scene.add(ball);

  function line(color, dashed) {
    const g = new THREE.BufferGeometry().setAttribute("position", new THREE.Float32BufferAttribute(new Float32Array(6), 3));
    const m = dashed ? new THREE.LineDashedMaterial({ color, dashSize: 0.04, gapSize: 0.03 })
                     : new THREE.LineBasicMaterial({ color });
    const l = new THREE.Line(g, m);
    l.frustumCulled = false;
    scene.add(l);
    return l;
  }
  const cables = [], slackCables = [], quads = [], thrusts = [], qid = [];
  const QUAD_COLOR = 0x1f77b4, SATURATED_COLOR = 0xa6761d;  // a quadrotor while its rotors are saturated
  for (let i = 0; i < N; i++) {
    cables.push(line(0x000000, false));
    slackCables.push(line(0x555555, true));
    const q = new THREE.Mesh(new THREE.BoxGeometry(0.16, 0.16, 0.04), new THREE.MeshLambertMaterial({ color: QUAD_COLOR }));
    q.matrixAutoUpdate = false;
    scene.add(q);
    quads.push(q);
    thrusts.push(line(0xff7f0e, false));
    qid.push(line(0x2ca02c, true));
  }
  const trailGeom = new THREE.BufferGeometry().setAttribute(
    "position", new THREE.Float32BufferAttribute(new Float32Array(D.plate.flat()), 3));
  const trail = new THREE.Line(trailGeom, new THREE.LineBasicMaterial({ color: 0x8c564b }));
  trail.frustumCulled = false;
  scene.add(trail);
  if (D.reference) {  // the predictive controller's reference path, dashed, whole
    const refGeom = new THREE.BufferGeometry().setAttribute(
      "position", new THREE.Float32BufferAttribute(new Float32Array(D.reference.flat()), 3));
    const ref = new THREE.Line(refGeom, new THREE.LineDashedMaterial({ color: 0x2ca02c, dashSize: 0.06, gapSize: 0.04 }));
    ref.computeLineDistances();
    ref.frustumCulled = false;
    ref.name = "reference";
    scene.add(ref);
  }

  const tmax = Math.max(1e-9, ...D.tension.flat().map(Math.abs));
  function tensionColor(T) {  // blue (0) to red (max); grey for a pushing (negative) link
    if (T < 0) return new THREE.Color(0x999999);
    const s = Math.min(1, T / tmax);
    return new THREE.Color(s, 0.2, 1 - s);
  }
  function setLine(l, a, b) {
    const p = l.geometry.attributes.position;
    p.setXYZ(0, a[0], a[1], a[2]);
    p.setXYZ(1, b[0], b[1], b[2]);
    p.needsUpdate = true;
    if (l.material.isLineDashedMaterial) l.computeLineDistances();
  }
  const mv = (R, v) => [0, 1, 2].map((r) => R[3 * r] * v[0] + R[3 * r + 1] * v[1] + R[3 * r + 2] * v[2]);
  const add = (a, b, s = 1) => [a[0] + s * b[0], a[1] + s * b[1], a[2] + s * b[2]];
  function setPose(obj, pos, R) {
    obj.matrix.set(R[0], R[1], R[2], pos[0], R[3], R[4], R[5], pos[1], R[6], R[7], R[8], pos[2], 0, 0, 0, 1);
  }

  // -- the camera: orbit around a target, optionally following the plate ----------------
  const orbit = { az: -0.9, el: 0.45, dist: 4.0, target: D.plate[0].slice() };
  let dragging = null;
  view.addEventListener("pointerdown", (e) => { dragging = [e.clientX, e.clientY]; view.setPointerCapture(e.pointerId); });
  view.addEventListener("pointerup", () => { dragging = null; });
  view.addEventListener("pointermove", (e) => {
    if (!dragging) return;
    orbit.az -= (e.clientX - dragging[0]) * 0.01;
    orbit.el = Math.max(-1.5, Math.min(1.5, orbit.el + (e.clientY - dragging[1]) * 0.01));
    dragging = [e.clientX, e.clientY];
    draw();
  });
  view.addEventListener("wheel", (e) => { e.preventDefault(); orbit.dist *= Math.exp(e.deltaY * 0.001); draw(); },
                        { passive: false });
  function placeCamera() {
    const t = orbit.target, d = orbit.dist;
    camera.position.set(t[0] + d * Math.cos(orbit.el) * Math.cos(orbit.az),
                        t[1] + d * Math.cos(orbit.el) * Math.sin(orbit.az), t[2] + d * Math.sin(orbit.el));
    camera.lookAt(t[0], t[1], t[2]);
  }

  // -- one frame --------------------------------------------------------------------------
  let frame = 0;
  function pose(j) {
    const o = D.plate[j], R = D.plate_R[j];
    const b = add(o, mv(R, [D.r_b[j][0], D.r_b[j][1], 0]));
    return { t: D.t[j], plate: o, plate_R: R, ball: b, quads: D.quads[j] };
  }
  function show(j) {
    frame = j;
    const P = pose(j), R = P.plate_R;
    setPose(plate, P.plate, R);
    setPose(axes, P.plate, R);
    ball.position.set(...P.ball);
    const rb = D.r_b[j], off = Math.max(Math.abs(rb[0]) - ha, Math.abs(rb[1]) - hb);
    const ea = Math.max(ha, Math.abs(rb[0])), eb = Math.max(hb, Math.abs(rb[1]));
    const corners = [[ea, eb, 0], [-ea, eb, 0], [-ea, -eb, 0], [ea, -eb, 0]].map((c) => add(P.plate, mv(R, c)));
    const pp = plane.geometry.attributes.position;
    corners.forEach((c, k) => pp.setXYZ(k, c[0], c[1], c[2]));
    pp.needsUpdate = true;
    plane.computeLineDistances();
    plane.visible = off > 0;
    $("offplate").textContent = off > 0 ? `ball ${off.toFixed(2)} m off the drawn plate (the model's plate is a plane)` : "";
    for (let i = 0; i < N; i++) {
      const att = add(P.plate, mv(R, D.attach[i])), q = P.quads[i];
      const taut = D.taut ? D.taut[j][i] : 1;
      setLine(cables[i], att, q);
      setLine(slackCables[i], att, q);
      cables[i].visible = !!taut;
      slackCables[i].visible = !taut;
      cables[i].material.color = tensionColor(D.tension[j][i]);
      setPose(quads[i], q, D.quad_R[j][i]);
      quads[i].material.color.setHex(D.saturated && D.saturated[j][i] ? SATURATED_COLOR : QUAD_COLOR);
      setLine(thrusts[i], q, add(q, D.thrust[j][i], 0.05));
      setLine(qid[i], att, add(att, D.q_d[j][i], D.cable_length[i]));
      qid[i].visible = $("qid").checked;
    }
    axes.visible = $("axes").checked;
    trailGeom.setDrawRange(0, j + 1);
    if ($("follow").checked) orbit.target = P.plate.slice();
    $("time").textContent = `t = ${D.t[j].toFixed(3)} s`;
    $("slider").value = j;
    drawPlots();
    moveCursors(j);
    draw();
  }
  function draw() {
    const w = view.clientWidth, h = view.clientHeight;
    if (view.width !== w || view.height !== h) { renderer.setSize(w, h, false); camera.aspect = w / h; camera.updateProjectionMatrix(); }
    placeCamera();
    renderer.render(scene, camera);
  }

  // -- the plots under the scene, with a cursor and the events on the timeline ---------------
  const plots = [
    { id: "p_tension", title: "cable tensions [N]", series: (j) => D.tension[j] },
    { id: "p_att", title: "plate attitude error [deg]", series: (j) => [D.att_err[j]] },
    { id: "p_rb", title: "|r_b| [m]", series: (j) => [D.rb_norm[j]] },
    { id: "p_h", title: "height error [m]", series: (j) => [D.height_err[j]] },
  ];
  const SHADE = { slack: "rgba(255,127,14,0.15)", pushing: "rgba(148,103,189,0.18)", saturated: "rgba(166,118,29,0.15)",
                  stop: "rgba(214,39,40,0.5)" };
  const colors = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f"];
  function drawPlots() {
    for (const pl of plots) {
      const c = $(pl.id), g = c.getContext("2d"), w = c.width, h = c.height;
      g.clearRect(0, 0, w, h);
      const cols = pl.series(0).length;
      let lo = Infinity, hi = -Infinity;
      for (let j = 0; j < F; j++) for (const v of pl.series(j)) { lo = Math.min(lo, v); hi = Math.max(hi, v); }
      if (hi - lo < 1e-12) { hi += 1; lo -= 1; }
      const X0 = (t) => 30 + (w - 36) * (t - D.t[0]) / Math.max(1e-12, D.t[F - 1] - D.t[0]);
      const X = (j) => X0(D.t[j]);
      const Y = (v) => h - 14 - (h - 28) * (v - lo) / (hi - lo);
      for (const ev of D.events) {  // a slack cable's and a pushing one's intervals shaded, a stop marked
        if (!(ev.kind in SHADE)) continue;
        g.fillStyle = SHADE[ev.kind];
        const a = X0(ev.t0), b = X0(ev.t1);
        g.fillRect(a, 12, Math.max(2, b - a), h - 26);
      }
      for (let s = 0; s < cols; s++) {
        g.strokeStyle = colors[s % colors.length];
        g.beginPath();
        for (let j = 0; j < F; j++) { const v = pl.series(j)[s]; j ? g.lineTo(X(j), Y(v)) : g.moveTo(X(j), Y(v)); }
        g.stroke();
      }
      g.strokeStyle = "#000";
      g.beginPath(); g.moveTo(X(frame), 12); g.lineTo(X(frame), h - 14); g.stroke();
      g.fillStyle = "#222"; g.font = "11px sans-serif";
      g.fillText(pl.title, 34, 10);
      g.fillText(hi.toPrecision(3), 0, 20); g.fillText(lo.toPrecision(3), 0, h - 14);
    }
  }

  // -- the events on the timeline: one lane per kind, intervals as bars, instants as ticks; a list -----
  const KIND_STYLE = {  // the lane order, and each kind's colour
    slack: "#ff7f0e", release: "#bcbd22", impact: "#d62728", pushing: "#9467bd", clearance: "#17becf",
    mpc: "#e377c2", saturated: "#a6761d", stop: "#000000",
  };
  const span = Math.max(1e-12, D.t[F - 1] - D.t[0]);
  const frac = (t) => `${(100 * Math.min(1, Math.max(0, (t - D.t[0]) / span))).toFixed(4)}%`;
  // a lane per kind, and per cable or quadrotor where an event names one (cable 0's slack intervals apart from
  // cable 1's, quadrotor 0's saturation apart from quadrotor 1's)
  const who = (ev) => (ev.cable >= 0 ? ev.cable : ev.quadrotor >= 0 ? ev.quadrotor : -1);
  const laneOf = (ev) => (who(ev) >= 0 ? `${ev.kind} ${who(ev)}` : ev.kind);
  const order = Object.keys(KIND_STYLE);
  const rank = (k) => (order.includes(k) ? order.indexOf(k) : order.length);  // a kind from a newer file: last
  const lanes = [...new Set(D.events.map(laneOf))];
  const first = new Map(D.events.map((ev, i) => [ev.kind, i]).reverse());
  const laneKind = new Map(D.events.map((ev) => [laneOf(ev), ev]));
  lanes.sort((a, b) => {
    const ea = laneKind.get(a), eb = laneKind.get(b);
    return rank(ea.kind) - rank(eb.kind) || first.get(ea.kind) - first.get(eb.kind) || who(ea) - who(eb);
  });
  const colorOf = (k) => KIND_STYLE[k] || "#7f7f7f";
  const when = (ev) => (ev.t1 > ev.t0 ? `t = ${ev.t0.toFixed(4)}\u2013${ev.t1.toFixed(4)} s` : `t = ${ev.t0.toFixed(4)} s`);
  const cursors = [];
  for (const name of lanes) {
    const k = laneKind.get(name).kind;
    const lane = document.createElement("div");
    lane.className = "lane";
    lane.dataset.kind = k;
    const label = document.createElement("span");
    label.className = "lane-label";
    label.textContent = name;
    label.style.color = colorOf(k);
    const track = document.createElement("div");
    track.className = "track";
    track.addEventListener("click", (e) => {
      const r = track.getBoundingClientRect();
      window.cablesusViewer.seek(D.t[0] + span * (e.clientX - r.left) / r.width);
    });
    for (const ev of D.events.filter((ev) => laneOf(ev) === name)) {
      const m = document.createElement("div");
      const instant = !(ev.t1 > ev.t0);
      m.className = instant ? "mark instant" : "mark";
      m.dataset.kind = ev.kind;
      m.dataset.t0 = String(ev.t0);
      m.dataset.t1 = String(ev.t1);
      m.style.left = frac(ev.t0);
      if (!instant) m.style.width = `calc(${frac(ev.t1)} - ${frac(ev.t0)})`;
      m.style.background = colorOf(k);
      m.title = `${k}, ${when(ev)}: ${ev.message}`;
      track.appendChild(m);
    }
    const cur = document.createElement("div");
    cur.className = "tcursor";
    track.appendChild(cur);
    cursors.push(cur);
    lane.append(label, track);
    $("timeline").appendChild(lane);
  }
  const list = $("eventlist");
  for (const ev of D.events) {
    const li = document.createElement("li");
    li.dataset.kind = ev.kind;
    const sw = document.createElement("span");
    sw.className = "swatch";
    sw.style.background = colorOf(ev.kind);
    li.append(sw, `${ev.kind}, ${when(ev)}: ${ev.message}`);
    li.addEventListener("click", () => window.cablesusViewer.seek(ev.t0));
    list.appendChild(li);
  }
  $("eventcount").textContent = `${D.events.length} event${D.events.length === 1 ? "" : "s"}`;
  if (D.events.length <= 50) $("eventbox").open = true;
  function moveCursors(j) { for (const c of cursors) c.style.left = frac(D.t[j]); }

  // -- controls ------------------------------------------------------------------------------
  let playing = false, last = null;
  $("slider").max = F - 1;
  $("slider").addEventListener("input", (e) => { playing = false; $("play").textContent = "play"; show(+e.target.value); });
  $("play").addEventListener("click", () => { playing = !playing; $("play").textContent = playing ? "pause" : "play"; last = null; requestAnimationFrame(tick); });
  for (const id of ["follow", "axes", "qid"]) $(id).addEventListener("change", () => show(frame));
  let simT = D.t[0];
  function tick(now) {
    if (!playing) return;
    if (last !== null) simT += (now - last) / 1000 * +$("speed").value;
    last = now;
    if (simT >= D.t[F - 1]) { simT = D.t[F - 1]; playing = false; $("play").textContent = "play"; }
    show(nearest(simT));
    if (playing) requestAnimationFrame(tick);
  }
  function nearest(t) {
    let lo = 0, hi = F - 1;
    while (hi - lo > 1) { const m = (lo + hi) >> 1; if (D.t[m] <= t) lo = m; else hi = m; }
    return Math.abs(D.t[hi] - t) < Math.abs(D.t[lo] - t) ? hi : lo;
  }
  window.addEventListener("resize", () => draw());

  // -- the test hook ---------------------------------------------------------------------------
  window.cablesusViewer = {
    t_final: D.t[F - 1],
    seek(t) { simT = t; show(nearest(t)); return D.t[frame]; },
    pose() { return pose(frame); },
    drawn() {  // the same, read back from the scene's own objects: what the picture shows
      const at = (m) => [m.elements[12], m.elements[13], m.elements[14]];
      const rot = (m) => { const e = m.elements; return [e[0], e[4], e[8], e[1], e[5], e[9], e[2], e[6], e[10]]; };
      const end = (l) => { const a = l.geometry.attributes.position; return [a.getX(1), a.getY(1), a.getZ(1)]; };
      return { t: D.t[frame], plate: at(plate.matrix), plate_R: rot(plate.matrix),
               ball: [ball.position.x, ball.position.y, ball.position.z], quads: quads.map((q) => at(q.matrix)),
               cable_ends: cables.map((c, i) => end(c.visible ? c : slackCables[i])),
               quad_colors: quads.map((q) => `#${q.material.color.getHexString()}`) };
    },
    events: D.events,
    timeline() {  // the marks as laid out on the page: each one's lane, times, pixel extent and colour
      return Array.from(document.querySelectorAll("#timeline .mark")).map((m) => {
        const r = m.getBoundingClientRect(), tr = m.parentElement.getBoundingClientRect();
        return { kind: m.dataset.kind, lane: m.closest(".lane").dataset.kind, t0: +m.dataset.t0, t1: +m.dataset.t1,
                 left: r.left, right: r.right, track: [tr.left, tr.right], color: getComputedStyle(m).backgroundColor,
                 title: m.title };
      });
    },
    span: [D.t[0], D.t[F - 1]],
    colors: { quad: `#${new THREE.Color(QUAD_COLOR).getHexString()}`,
              saturated: `#${new THREE.Color(SATURATED_COLOR).getHexString()}` },
    reference() {  // the reference path as drawn (null without one): read back from the scene itself
      const r = scene.getObjectByName("reference");
      return r ? Array.from(r.geometry.attributes.position.array) : null;
    },
  };
  show(0);
})();
