// The testbed's replay player on top of meshcat's viewer (testbed/figures/replay.py writes the page).
//
// The scene is meshcat's (its scene tree, orbit controls and menu stay available), but the
// animation is driven here, from the run's logs embedded as JSON, so that the page can follow a
// car with the camera, show a readout of time, speed and errors, and seek to any time. Frames
// are the 10 Hz control steps, interpolated linearly in between.
//
// Coordinates: the scene is z-up (meshcat rotates it); the camera lives in three.js' y-up
// frame, where the scene's (x, y, z) is (x, z, -y). toCam/fromCam convert.
//
// URL hash options, for links and for screenshots: #t=12.5&view=chase|overview&car=NAME
// &play=0|1&speed=2. window.replay exposes seek(t), setView(v), select(name), state().
(function () {
  "use strict";
  const DATA = JSON.parse(document.getElementById("replay-data").textContent);
  const THREE = MeshCat.THREE;
  const pane = document.getElementById("meshcat-pane");
  const viewer = new MeshCat.Viewer(pane);

  // A neutral background and a grid sized to the track instead of meshcat's 20 m one, so the
  // reference and the cars' colours stand out.
  viewer.set_property(["Background"], "top_color", [0.97, 0.97, 0.97]);
  viewer.set_property(["Background"], "bottom_color", [0.83, 0.85, 0.87]);
  viewer.set_property(["Grid"], "visible", false);
  viewer.set_property(["Axes"], "visible", false);

  const toCam = (x, y, z) => new THREE.Vector3(x, z, -y);
  const fromCam = (v) => [v.x, -v.z, v.y];

  // ------------------------------------------------------------------ geometry helpers
  // A flat strip along a polyline, whose width can change (kept a few pixels wide whatever
  // the camera's distance: WebGL draws lines one pixel wide).
  function ribbon(xs, ys, z, colour, opacity, closed) {
    const n = xs.length;
    const nx = new Float32Array(n), ny = new Float32Array(n);
    for (let i = 0; i < n; i++) {
      const a = Math.max(i - 1, 0), b = Math.min(i + 1, n - 1);
      let tx = xs[b] - xs[a], ty = ys[b] - ys[a];
      const l = Math.hypot(tx, ty) || 1;
      nx[i] = -ty / l; ny[i] = tx / l;
    }
    const pos = new Float32Array(6 * n);
    const idx = [];
    for (let i = 0; i + 1 < n; i++) {
      const k = 2 * i;
      idx.push(k, k + 1, k + 2, k + 1, k + 3, k + 2);
    }
    const geom = new THREE.BufferGeometry();
    geom.setAttribute("position", new THREE.BufferAttribute(pos, 3));
    geom.setIndex(idx);
    const mat = new THREE.MeshBasicMaterial({
      color: colour, transparent: opacity < 1, opacity: opacity, side: THREE.DoubleSide,
      depthWrite: opacity >= 1, polygonOffset: true, polygonOffsetFactor: -1,
      polygonOffsetUnits: -1,
    });
    const mesh = new THREE.Mesh(geom, mat);
    mesh.frustumCulled = false;
    let width = -1;
    function setWidth(w) {
      if (Math.abs(w - width) < 0.15 * width) return;
      width = w;
      for (let i = 0; i < n; i++) {
        pos[6 * i] = xs[i] + 0.5 * w * nx[i];
        pos[6 * i + 1] = ys[i] + 0.5 * w * ny[i];
        pos[6 * i + 2] = z;
        pos[6 * i + 3] = xs[i] - 0.5 * w * nx[i];
        pos[6 * i + 4] = ys[i] - 0.5 * w * ny[i];
        pos[6 * i + 5] = z;
      }
      geom.attributes.position.needsUpdate = true;
      geom.computeBoundingSphere();
    }
    function showUpTo(k) { geom.setDrawRange(0, 6 * Math.max(0, Math.min(k, n - 1))); }
    return { mesh, setWidth, showUpTo };
  }

  function ackermann(delta, L, T) {
    const t = Math.tan(delta), h = 0.5 * T * t;
    return [Math.atan2(L * t, L - h), Math.atan2(L * t, L + h)];
  }

  // ------------------------------------------------------------------ the scene
  const G = DATA.geometry;
  const ref = DATA.reference;
  let lo = [Infinity, Infinity], hi = [-Infinity, -Infinity];
  const grow = (xs, ys) => {
    for (let i = 0; i < xs.length; i++) {
      lo = [Math.min(lo[0], xs[i]), Math.min(lo[1], ys[i])];
      hi = [Math.max(hi[0], xs[i]), Math.max(hi[1], ys[i])];
    }
  };
  grow(ref.x, ref.y);
  DATA.cars.forEach((c) => grow(c.x, c.y));
  const centre = [0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1])];
  const extent = Math.max(hi[0] - lo[0], hi[1] - lo[1], 1.0);

  // A light floor with a 1 m grid, darker than the background so that the ground reads as
  // ground in the chase view.
  const gridSize = Math.ceil(extent + 4);
  const floor = new THREE.Mesh(new THREE.PlaneGeometry(gridSize, gridSize),
    new THREE.MeshBasicMaterial({ color: 0xf7f7f4, polygonOffset: true,
                                  polygonOffsetFactor: 2, polygonOffsetUnits: 2 }));
  floor.position.set(Math.round(centre[0]), Math.round(centre[1]), -0.002);
  viewer.set_object(["replay", "floor"], floor);
  // The grid as 1 m segments rather than long lines: a line that passes behind the camera is
  // dropped by some WebGL implementations (SwiftShader), and the chase camera is always above
  // such lines.
  const gx0 = Math.round(centre[0]) - gridSize / 2, gy0 = Math.round(centre[1]) - gridSize / 2;
  const gp = [];
  for (let i = 0; i <= gridSize; i++) {
    for (let j = 0; j < gridSize; j++) {
      gp.push(gx0 + i, gy0 + j, -0.001, gx0 + i, gy0 + j + 1, -0.001);
      gp.push(gx0 + j, gy0 + i, -0.001, gx0 + j + 1, gy0 + i, -0.001);
    }
  }
  const gridGeom = new THREE.BufferGeometry();
  gridGeom.setAttribute("position", new THREE.Float32BufferAttribute(gp, 3));
  const grid = new THREE.LineSegments(gridGeom, new THREE.LineBasicMaterial({ color: 0xa8a8a8 }));
  viewer.set_object(["replay", "grid (1 m)"], grid);

  const band = ribbon(ref.x, ref.y, 0.0005, 0x9aa7b5, 0.35, DATA.closed);
  band.setWidth(2 * DATA.bounds.soft_e_y_m);
  viewer.set_object(["replay", "soft error box"], band.mesh);
  const centreLine = ribbon(ref.x, ref.y, 0.0015, 0x202020, 1.0, DATA.closed);
  viewer.set_object(["replay", "reference"], centreLine.mesh);
  const widthScaled = [centreLine];

  const cars = DATA.cars.map((c, i) => {
    const colour = new THREE.Color(c.colour);
    const grp = new THREE.Group();
    const w = G.body_width_m * Math.pow(0.85, i);
    const body = new THREE.Mesh(
      new THREE.BoxGeometry(G.body_length_m, w, G.body_height_m),
      new THREE.MeshLambertMaterial({ color: colour, transparent: true, opacity: 0.85 }));
    body.position.set(0.5 * G.wheelbase_m, 0, G.body_z_m + c.z_offset_m);
    grp.add(body);
    const wheels = {};
    for (const [key, px, py] of [["fl", G.wheelbase_m, G.track_m / 2],
                                 ["fr", G.wheelbase_m, -G.track_m / 2],
                                 ["rl", 0, G.track_m / 2], ["rr", 0, -G.track_m / 2]]) {
      const wh = new THREE.Mesh(
        new THREE.CylinderGeometry(G.wheel_radius_m, G.wheel_radius_m, G.wheel_width_m, 20),
        new THREE.MeshLambertMaterial({ color: 0x202020 }));
      wh.position.set(px, py, G.wheel_radius_m);
      grp.add(wh);
      wheels[key] = wh;
    }
    viewer.set_object(["replay", "cars", c.name], grp);
    // A beacon above the car, a disc that keeps a few pixels wide from afar (hidden close up).
    const beacon = new THREE.Mesh(new THREE.CircleGeometry(1, 24),
      new THREE.MeshBasicMaterial({ color: colour, depthTest: false, transparent: true,
                                    opacity: 0.9 }));
    beacon.renderOrder = 10;
    viewer.set_object(["replay", "beacons", c.name], beacon);
    // Each trace narrower and higher than the one before: traces on top of each other show
    // as nested stripes.
    const trace = ribbon(c.x, c.y, 0.002 + 0.0005 * i, colour, 1.0, false);
    trace.factor = 2.2 * Math.pow(0.65, i);
    viewer.set_object(["replay", "traces", c.name], trace.mesh);
    widthScaled.push(trace);
    let marker = null, label = null;
    if (c.event) {
      marker = new THREE.Group();
      const pole = new THREE.Mesh(new THREE.CylinderGeometry(0.006, 0.006, 0.3, 8),
        new THREE.MeshBasicMaterial({ color: 0xb00020 }));
      pole.rotation.x = Math.PI / 2;
      pole.position.z = 0.15;
      const ring = new THREE.Mesh(new THREE.RingGeometry(0.12, 0.16, 32),
        new THREE.MeshBasicMaterial({ color: 0xb00020, side: THREE.DoubleSide }));
      ring.position.z = 0.003;
      marker.add(pole, ring);
      marker.position.set(c.event.x_m, c.event.y_m, 0);
      viewer.set_object(["replay", "events", c.name], marker);
      label = document.createElement("div");
      label.className = "marker-label";
      label.style.marginTop = `${-24 * i}px`;  // labels of cars lost together do not overlap
      label.textContent = `${c.name} ${c.status} at t = ${c.event.t_s.toFixed(1)} s`;
      document.body.appendChild(label);
    }
    return { data: c, colour, grp, wheels, beacon, trace, marker, label };
  });

  // ------------------------------------------------------------------ time
  const t0 = Math.min(...DATA.cars.map((c) => c.t[0] ?? 0));
  const t1 = Math.max(...DATA.cars.map((c) => c.t[c.t.length - 1] ?? 0), t0 + 1e-6);
  const wrap = (a) => Math.atan2(Math.sin(a), Math.cos(a));

  // The state of car c at time t: linear between control steps; a car that stopped (lost,
  // failed or finished) stays where it stopped.
  function sample(c, t) {
    const n = c.t.length;
    if (n === 0) return null;
    if (t <= c.t[0]) return { k: 0, f: 0, ended: false, ...at(c, 0, 0) };
    if (t >= c.t[n - 1]) return { k: n - 1, f: 0, ended: t > c.t[n - 1], ...at(c, n - 1, 0) };
    let a = 0, b = n - 1;
    while (b - a > 1) { const m = (a + b) >> 1; if (c.t[m] <= t) a = m; else b = m; }
    const f = (t - c.t[a]) / (c.t[b] - c.t[a]);
    return { k: a, f, ended: false, ...at(c, a, f) };
  }
  function at(c, k, f) {
    const j = Math.min(k + 1, c.t.length - 1);
    const lerp = (v) => v[k] + f * (v[j] - v[k]);
    return { x: lerp(c.x), y: lerp(c.y), psi: c.psi[k] + f * wrap(c.psi[j] - c.psi[k]),
             delta: lerp(c.delta), v: lerp(c.v), e_y: lerp(c.e_y), e_psi: lerp(c.e_psi) };
  }

  // ------------------------------------------------------------------ camera
  const camera = () => viewer.camera;
  const controls = () => viewer.controls;
  let view = "chase", selected = 0, lastHeading = null;
  const chaseBack = 0.85, chaseUp = 0.42, lookAhead = 0.2;

  function setChase(s) {
    const c = Math.cos(s.psi), sn = Math.sin(s.psi);
    controls().target.copy(toCam(s.x + lookAhead * c, s.y + lookAhead * sn, 0));
    camera().position.copy(toCam(s.x - chaseBack * c, s.y - chaseBack * sn, chaseUp));
    lastHeading = s.psi;
  }
  // Follow the selected car: move the target with it and turn the user's orbit offset by the
  // car's change of heading, so a zoom or orbit the user made is kept.
  function follow(s) {
    if (lastHeading === null) { setChase(s); return; }
    const dh = wrap(s.psi - lastHeading);
    lastHeading = s.psi;
    const tgt = fromCam(controls().target);
    const cam = fromCam(camera().position);
    let ox = cam[0] - tgt[0], oy = cam[1] - tgt[1];
    const c = Math.cos(dh), sn = Math.sin(dh);
    [ox, oy] = [c * ox - sn * oy, sn * ox + c * oy];
    const nt = [s.x + lookAhead * Math.cos(s.psi), s.y + lookAhead * Math.sin(s.psi)];
    controls().target.copy(toCam(nt[0], nt[1], 0));
    camera().position.copy(toCam(nt[0] + ox, nt[1] + oy, cam[2]));
  }
  // The whole track from above, fitted into the part of the page below the info panel (when
  // that leaves enough room) and above the control bar.
  function setOverview() {
    const cam = camera();
    const fov = (cam.fov || 75) * Math.PI / 180;
    const W = pane.clientWidth, H = Math.max(pane.clientHeight, 1);
    const top = $("info").getBoundingClientRect().bottom + 8;
    const bottom = H - $("bar").getBoundingClientRect().top + 8;
    const useTop = H - top - bottom > 0.45 * H ? top : 0;
    const avail = Math.max(H - useTop - bottom, 0.3 * H);
    const ex = hi[0] - lo[0] + 1.0, ey = hi[1] - lo[1] + 1.0;
    const tanh = Math.tan(0.5 * fov);
    const d = 1.2 * Math.max(0.5 * ey / (tanh * avail / H), 0.5 * ex / (tanh * W / H));
    // Shift the view so that the track's centre lands in the middle of the free area.
    const metresPerPixel = 2 * d * tanh / H;
    const dy = 0.5 * (useTop - bottom) * metresPerPixel;
    const cx = centre[0], cy = centre[1] + dy;
    controls().target.copy(toCam(cx, cy, 0));
    cam.position.copy(toCam(cx, cy - 0.12 * d, 0.99 * d));  // tilted a little: depth
    lastHeading = null;
  }
  function fitClipping() {
    const cam = camera();
    cam.near = 0.02;
    cam.far = Math.max(100, 4 * extent);
  }

  // ------------------------------------------------------------------ the page
  const $ = (id) => document.getElementById(id);
  const rows = [];
  function buildPanel() {
    document.title = DATA.title;
    $("title").textContent = DATA.title;
    $("sub").textContent = DATA.subtitle;
    const tbody = $("readout").querySelector("tbody");
    DATA.cars.forEach((c, i) => {
      // Built from nodes, every string as text: a name or a description from a plug-in or
      // a hand-edited summary.json is never parsed as HTML.
      const tr = document.createElement("tr");
      const cell = (cls, text) => {
        const td = document.createElement("td");
        td.className = cls;
        if (text !== undefined) td.textContent = text;
        tr.appendChild(td);
        return td;
      };
      const name = cell("name");
      const swatch = document.createElement("span");
      swatch.className = "swatch";
      swatch.style.background = String(c.colour);
      name.appendChild(swatch);
      name.appendChild(document.createTextNode(c.name));
      cell("name desc", c.description);
      for (const cls of ["v", "ey", "epsi", "st"]) cell(cls);
      tr.addEventListener("click", () => select(i));
      tbody.appendChild(tr);
      rows.push(tr);
      const opt = document.createElement("option");
      opt.value = String(i);
      opt.textContent = c.name;
      $("car").appendChild(opt);
    });
    const ul = $("legend-items");
    for (const text of DATA.legend) {
      const li = document.createElement("li");
      li.textContent = text;
      ul.appendChild(li);
    }
    const ev = $("events");
    for (const c of DATA.cars) {
      if (!c.event) continue;
      const li = document.createElement("li");
      li.textContent = `${c.name}: ${c.status} at t = ${c.event.t_s.toFixed(1)} s (red ring): ` +
        (c.error || "no reason logged");
      ev.appendChild(li);
    }
    $("slider").min = t0; $("slider").max = t1; $("slider").step = 0.01;
  }

  let t = t0, playing = true, speed = 1.0, lastFrame = null;
  // A value that rounds to zero reads 0.00, never -0.00.
  function fmt(x, digits) {
    if (!Number.isFinite(x)) return "-";
    const text = x.toFixed(digits);
    return /^-0\.?0*$/.test(text) ? text.slice(1) : text;
  }
  function update() {
    let dist;
    const states = cars.map((car) => sample(car.data, t));
    cars.forEach((car, i) => {
      const s = states[i];
      const tr = rows[i];
      if (!s) { tr.querySelector(".st").textContent = "no data"; return; }
      car.grp.position.set(s.x, s.y, 0);
      car.grp.rotation.set(0, 0, s.psi);
      const [dl, dr] = ackermann(s.delta, G.wheelbase_m, G.track_m);
      car.wheels.fl.rotation.z = dl;
      car.wheels.fr.rotation.z = dr;
      car.trace.showUpTo(s.k + 1);
      const ended = s.ended || (t >= car.data.t[car.data.t.length - 1] - 1e-9);
      const status = ended ? car.data.status : "running";
      tr.querySelector(".v").textContent = fmt(s.v, 2);
      tr.querySelector(".ey").textContent = fmt(100 * s.e_y, 2);
      tr.querySelector(".epsi").textContent = fmt(s.e_psi, 3);
      const st = tr.querySelector(".st");
      st.textContent = status;
      st.className = `st status-${status}`;
      tr.classList.toggle("selected", i === selected);
      if (car.marker) car.marker.visible = ended;
    });
    const s = states[selected];
    if (s && view === "chase") follow(s);
    dist = camera().position.distanceTo(controls().target);
    // Keep the reference, the traces and the beacons a few pixels wide at any distance.
    const px = dist * 2 * Math.tan(0.5 * (camera().fov || 75) * Math.PI / 180) /
      Math.max(pane.clientHeight, 1);
    widthScaled.forEach((r) => r.setWidth((r.factor || 1) * Math.max(0.003, 2.0 * px)));
    cars.forEach((car, i) => {
      const st = states[i];
      const r = 5 * px;
      car.beacon.visible = !!st && r > 0.03;
      if (st) {
        car.beacon.position.set(st.x, st.y, 0.15 + 0.01 * i);
        car.beacon.scale.set(r * Math.pow(0.8, i), r * Math.pow(0.8, i), 1);
      }
    });
    cars.forEach((car) => {
      if (!car.label) return;
      if (!car.marker.visible) { car.label.style.display = "none"; return; }
      const p = toCam(car.data.event.x_m, car.data.event.y_m, 0.3);
      camera().updateMatrixWorld();  // toCam is the scene's own rotation: p is in world frame
      const v = p.project(camera());
      const onScreen = v.z < 1 && Math.abs(v.x) < 1.1 && Math.abs(v.y) < 1.1;
      car.label.style.display = onScreen ? "block" : "none";
      car.label.style.left = `${(0.5 + 0.5 * v.x) * pane.clientWidth}px`;
      car.label.style.top = `${(0.5 - 0.5 * v.y) * pane.clientHeight}px`;
    });
    $("clock").textContent = `t = ${t.toFixed(1)} s of ${t1.toFixed(1)} s` +
      (playing ? "" : " (paused)");
    $("slider").value = t;
    $("play").textContent = playing ? "pause" : "play";
    $("chase").classList.toggle("on", view === "chase");
    $("overview").classList.toggle("on", view === "overview");
    $("car").value = String(selected);
    viewer.set_dirty();
  }

  function frame(now) {
    if (lastFrame !== null && playing) {
      t = Math.min(t + speed * (now - lastFrame) / 1000, t1);
      if (t >= t1) playing = false;
    }
    lastFrame = now;
    update();
    requestAnimationFrame(frame);
  }

  function seek(x) { t = Math.max(t0, Math.min(t1, Number(x))); update(); }
  function setView(v) {
    view = v === "overview" ? "overview" : "chase";
    if (view === "overview") setOverview();
    else { const s = sample(cars[selected].data, t); if (s) setChase(s); }
    update();
  }
  function select(i) {
    selected = Math.max(0, Math.min(cars.length - 1, i));
    if (view !== "chase") view = "chase";
    const s = sample(cars[selected].data, t);
    if (s) setChase(s);
    update();
  }

  // ------------------------------------------------------------------ wiring
  buildPanel();
  fitClipping();
  const opts = new URLSearchParams(location.hash.replace(/^#/, ""));
  if (opts.has("t")) t = Math.max(t0, Math.min(t1, Number(opts.get("t")) || t0));
  if (opts.has("play")) playing = opts.get("play") !== "0";
  if (opts.has("speed")) speed = Math.max(0.1, Number(opts.get("speed")) || 1);
  if (opts.has("car")) {
    const i = DATA.cars.findIndex((c) => c.name === opts.get("car"));
    if (i >= 0) selected = i;
  }
  $("speed").value = String(speed);
  $("play").addEventListener("click", () => {
    if (!playing && t >= t1) t = t0;
    playing = !playing; update();
  });
  $("slider").addEventListener("input", (e) => { seek(e.target.value); });
  $("speed").addEventListener("change", (e) => { speed = Number(e.target.value); });
  $("chase").addEventListener("click", () => setView("chase"));
  $("overview").addEventListener("click", () => setView("overview"));
  $("car").addEventListener("change", (e) => select(Number(e.target.value)));
  window.addEventListener("keydown", (e) => {
    if (e.target.tagName === "INPUT" || e.target.tagName === "SELECT") return;
    if (e.key === " ") { playing = !playing; e.preventDefault(); }
    else if (e.key === "c") setView("chase");
    else if (e.key === "o") setView("overview");
    else if (e.key === "ArrowRight") seek(t + 1);
    else if (e.key === "ArrowLeft") seek(t - 1);
    else if (/^[1-9]$/.test(e.key)) select(Number(e.key) - 1);
    update();
  });
  window.addEventListener("resize", () => { if (view === "overview") setOverview(); });
  setView(opts.get("view") === "overview" ? "overview" : "chase");
  requestAnimationFrame(frame);

  window.replay = {
    seek, setView, select: (name) => select(DATA.cars.findIndex((c) => c.name === name)),
    play: () => { playing = true; }, pause: () => { playing = false; },
    state: () => ({ t, view, selected: DATA.cars[selected].name, playing }),
  };
})();
