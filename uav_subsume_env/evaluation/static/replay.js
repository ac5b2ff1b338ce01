/* 3-D episode replay (uav_subsume_env.evaluation.replay_html): reads the JSON payload
 * of the page (#replay-data) and draws it with three.js (global THREE, inlined above).
 *
 * World frame of the scene: x = East, y = up (altitude above the page's ground
 * level), z = -North, metres, relative to the payload's centre. The cursor is a
 * fractional sample index; sample k covers the time interval (t[k-1], t[k]].
 */
(function () {
  "use strict";
  const D = JSON.parse(document.getElementById("replay-data").textContent);
  const $ = (id) => document.getElementById(id);
  const N = D.t.length;
  const U = D.agents.length;
  const G = D.ground;
  const [CE, CN] = D.center;

  function fatal(msg) {
    const el = $("fatal");
    el.textContent = msg;
    el.hidden = false;
    window.__replay = { ready: false, error: msg };
  }
  if (typeof THREE === "undefined") {
    fatal("The replay's 3-D library did not load.");
    return;
  }
  const T = THREE;
  const proj = new T.Vector3();

  // ------------------------------------------------------------------ helpers
  const toX = (e) => e - CE;
  const toY = (h) => h - G;
  const toZ = (n) => -(n - CN);
  function vec(p, k) {
    // sample k of a flat [E, N, h, E, N, h, ...] array -> scene Vector3
    return new T.Vector3(toX(p[3 * k]), toY(p[3 * k + 2]), toZ(p[3 * k + 1]));
  }
  const fmt = (v, d = 1) => (v === null || v === undefined ? "\u2013" : v.toFixed(d));
  const colorOf = (code) => (code >= 0 ? D.layerColors[code] : D.noneColor);
  const esc = (s) =>
    String(s).replace(/[&<>"]/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;" })[c]);

  function indexAtTime(t) {
    // fractional sample index of time t (clamped)
    const a = D.t;
    if (t <= a[0]) return 0;
    if (t >= a[N - 1]) return N - 1;
    let lo = 0;
    let hi = N - 1;
    while (hi - lo > 1) {
      const mid = (lo + hi) >> 1;
      if (a[mid] <= t) lo = mid;
      else hi = mid;
    }
    return lo + (t - a[lo]) / Math.max(a[hi] - a[lo], 1e-9);
  }

  // ------------------------------------------------------------------ renderer
  let renderer;
  try {
    renderer = new T.WebGLRenderer({ antialias: true, alpha: true, preserveDrawingBuffer: true });
  } catch (err) {
    fatal("This replay needs WebGL, which this browser could not start (" + err.message + ").");
    return;
  }
  const view = $("view");
  renderer.setPixelRatio(Math.min(window.devicePixelRatio || 1, 2));
  renderer.setClearColor(0x000000, 0);
  renderer.shadowMap.enabled = true;
  renderer.shadowMap.type = T.PCFShadowMap;
  renderer.shadowMap.autoUpdate = false; // buildings and sun are static: draw it once
  renderer.shadowMap.needsUpdate = true;
  view.appendChild(renderer.domElement);
  renderer.domElement.tabIndex = 0;

  const scene = new T.Scene();
  const ext = D.extent; // [Emin, Emax, Nmin, Nmax, hmax]
  const spanE = ext[1] - ext[0];
  const spanN = ext[3] - ext[2];
  const size = Math.max(spanE, spanN, ext[4] - G, 50);
  const camera = new T.PerspectiveCamera(32, 1, Math.max(0.5, size / 4000), size * 30);
  const FOG = 0x131c27;
  scene.fog = new T.Fog(FOG, size * 2.2, size * 7);

  scene.add(new T.HemisphereLight(0xe4eefa, 0x2c3542, 1.7));
  const sun = new T.DirectionalLight(0xfff4e5, 2.6);
  sun.position.set(-0.45 * size, 0.9 * size, 0.6 * size);
  sun.castShadow = true;
  sun.shadow.mapSize.set(2048, 2048);
  const sc = sun.shadow.camera;
  const half = 0.75 * Math.hypot(spanE, spanN) + 50;
  sc.left = -half;
  sc.right = half;
  sc.top = half;
  sc.bottom = -half;
  sc.near = 1;
  sc.far = size * 4;
  sun.shadow.bias = -0.0004;
  sun.shadow.normalBias = size / 2000;
  scene.add(sun);
  scene.add(sun.target);

  // ------------------------------------------------------------------ ground
  {
    const pad = Math.max(0.35 * Math.max(spanE, spanN), 200);
    const w = spanE + 2 * pad;
    const d = spanN + 2 * pad;
    const cx = toX((ext[0] + ext[1]) / 2);
    const cz = toZ((ext[2] + ext[3]) / 2);
    const ground = new T.Mesh(
      new T.PlaneGeometry(w * 3, d * 3),
      new T.MeshStandardMaterial({ color: 0x1b2430, roughness: 1, metalness: 0 })
    );
    ground.rotation.x = -Math.PI / 2;
    ground.position.set(cx, -0.3, cz);
    ground.receiveShadow = true;
    scene.add(ground);
    // grid with "nice" spacing, major lines every 5
    const raw = Math.max(w, d) / 30;
    const mag = Math.pow(10, Math.floor(Math.log10(raw)));
    const step = [1, 2, 2.5, 5, 10].map((m) => m * mag).find((s) => s >= raw);
    const minor = [];
    const major = [];
    const x0 = Math.floor((ext[0] - pad) / step) * step;
    const x1 = Math.ceil((ext[1] + pad) / step) * step;
    const n0 = Math.floor((ext[2] - pad) / step) * step;
    const n1 = Math.ceil((ext[3] + pad) / step) * step;
    for (let e = x0; e <= x1 + 1e-6; e += step) {
      const arr = Math.round(e / step) % 5 === 0 ? major : minor;
      arr.push(toX(e), 0, toZ(n0), toX(e), 0, toZ(n1));
    }
    for (let n = n0; n <= n1 + 1e-6; n += step) {
      const arr = Math.round(n / step) % 5 === 0 ? major : minor;
      arr.push(toX(x0), 0, toZ(n), toX(x1), 0, toZ(n));
    }
    for (const [arr, col, op] of [[minor, 0x3a4a5e, 0.35], [major, 0x5a6f88, 0.55]]) {
      const g = new T.BufferGeometry();
      g.setAttribute("position", new T.Float32BufferAttribute(arr, 3));
      const m = new T.LineBasicMaterial({ color: col, transparent: true, opacity: op, depthWrite: false });
      scene.add(new T.LineSegments(g, m));
    }
    D.gridStep = step;
  }

  // ------------------------------------------------------------------ buildings
  {
    const pos = [];
    const nrm = [];
    const col = [];
    const edges = [];
    const wall = new T.Color(D.buildingColors.face);
    const roof = wall.clone().lerp(new T.Color(0xffffff), 0.35);
    const hmax = Math.max(...D.buildings.map((b) => b.top - G), 1);
    const base = -0.3;
    const c = new T.Color();
    for (const b of D.buildings) {
      let pts = [];
      for (let i = 0; i < b.fp.length; i += 2) pts.push([b.fp[i], b.fp[i + 1]]); // (E, N)
      if (pts.length > 2) {
        const f = pts[0];
        const l = pts[pts.length - 1];
        if (Math.abs(f[0] - l[0]) < 1e-6 && Math.abs(f[1] - l[1]) < 1e-6) pts.pop();
      }
      if (pts.length < 3) continue;
      let area = 0;
      for (let i = 0; i < pts.length; i++) {
        const a = pts[i];
        const q = pts[(i + 1) % pts.length];
        area += a[0] * q[1] - q[0] * a[1];
      }
      const sgn = area >= 0 ? 1 : -1;
      const top = Math.max(b.top - G, 0.5);
      // walls, shaded a little darker at the foot
      const shade = 0.82 + 0.18 * (top / hmax);
      for (let i = 0; i < pts.length; i++) {
        const a = pts[i];
        const q = pts[(i + 1) % pts.length];
        const dE = q[0] - a[0];
        const dN = q[1] - a[1];
        const L = Math.hypot(dE, dN) || 1;
        const nE = (sgn * dN) / L;
        const nN = (-sgn * dE) / L;
        const ax = toX(a[0]);
        const az = toZ(a[1]);
        const qx = toX(q[0]);
        const qz = toZ(q[1]);
        pos.push(ax, base, az, qx, base, qz, qx, top, qz, ax, base, az, qx, top, qz, ax, top, az);
        for (let k = 0; k < 6; k++) {
          nrm.push(nE, 0, -nN);
          const lo = k === 0 || k === 1 || k === 3;
          c.copy(wall).multiplyScalar(lo ? 0.62 : shade);
          col.push(c.r, c.g, c.b);
        }
        edges.push(ax, top, az, qx, top, qz);
        if (pts.length <= 12) edges.push(ax, base, az, ax, top, az);
      }
      // roof
      const contour = pts.map((p) => new T.Vector2(p[0], p[1]));
      const tris = T.ShapeUtils.triangulateShape(contour, []);
      for (const tri of tris) {
        for (const k of tri) {
          pos.push(toX(pts[k][0]), top, toZ(pts[k][1]));
          nrm.push(0, 1, 0);
          col.push(roof.r, roof.g, roof.b);
        }
      }
    }
    if (pos.length) {
      const g = new T.BufferGeometry();
      g.setAttribute("position", new T.Float32BufferAttribute(pos, 3));
      g.setAttribute("normal", new T.Float32BufferAttribute(nrm, 3));
      g.setAttribute("color", new T.Float32BufferAttribute(col, 3));
      const m = new T.MeshStandardMaterial({
        vertexColors: true, roughness: 0.78, metalness: 0.05, side: T.DoubleSide,
      });
      const mesh = new T.Mesh(g, m);
      mesh.castShadow = true;
      mesh.receiveShadow = true;
      scene.add(mesh);
      const eg = new T.BufferGeometry();
      eg.setAttribute("position", new T.Float32BufferAttribute(edges, 3));
      scene.add(
        new T.LineSegments(eg, new T.LineBasicMaterial({
          color: D.buildingColors.edge, transparent: true, opacity: 0.85,
        }))
      );
    }
  }

  // ------------------------------------------------------------------ labels
  const labelLayer = $("labels");
  function makeLabel(html, cls, color) {
    const el = document.createElement("div");
    el.className = "label " + (cls || "");
    el.innerHTML = html;
    if (color) el.style.color = color;
    labelLayer.appendChild(el);
    return el;
  }
  const labels = []; // {el, obj: Vector3 getter}

  // ------------------------------------------------------------------ waypoints
  const scaled = []; // objects rescaled with the camera distance: {obj, k}
  const wpR = Math.min(Math.max(size / 110, 12), 90);
  {
    const ringM = new T.MeshStandardMaterial({
      color: 0xf4f7fb, emissive: 0x8899aa, emissiveIntensity: 0.35, roughness: 0.4,
    });
    const poleM = new T.LineBasicMaterial({ color: 0xdfe6ee, transparent: true, opacity: 0.5 });
    D.waypoints.forEach((w, j) => {
      const p = new T.Vector3(toX(w.p[0]), Math.max(toY(w.p[2]), 0) + 0.6, toZ(w.p[1]));
      const ring = new T.Mesh(new T.TorusGeometry(wpR, wpR * 0.11, 12, 48), ringM);
      ring.rotation.x = Math.PI / 2;
      ring.position.copy(p);
      scene.add(ring);
      if (p.y > 2) {
        const g = new T.BufferGeometry().setFromPoints([p.clone().setY(0), p]);
        scene.add(new T.Line(g, poleM));
      }
      const txt = `WP${j + 1}${w.goal ? " (goal)" : ""} \u00b7 ${fmt(w.p[2], 0)} m`;
      labels.push({ el: makeLabel(esc(txt), "wp"), at: () => p, show: () => true });
    });
  }

  // ------------------------------------------------------------------ paths
  const lineMats = [];
  function lineMaterial(width, opacity) {
    const m = new T.LineMaterial({
      linewidth: width, vertexColors: true, transparent: opacity < 1, opacity,
      depthWrite: opacity >= 1, worldUnits: false,
    });
    lineMats.push(m);
    return m;
  }
  const uavs = D.uavs.map((u, i) => {
    const last = u.last; // final flown sample
    const nseg = Math.max(last, 0);
    const P = new Float32Array(Math.max(nseg, 1) * 6);
    const Cl = new Float32Array(Math.max(nseg, 1) * 6);
    const Cu = new Float32Array(Math.max(nseg, 1) * 6);
    const cu = new T.Color(D.uavColors[i]);
    const c = new T.Color();
    for (let j = 1; j <= last; j++) {
      const a = vec(u.p, j - 1);
      const b = vec(u.p, j);
      const o = (j - 1) * 6;
      P.set([a.x, a.y, a.z, b.x, b.y, b.z], o);
      c.set(colorOf(u.code[j]));
      Cl.set([c.r, c.g, c.b, c.r, c.g, c.b], o);
      Cu.set([cu.r, cu.g, cu.b, cu.r, cu.g, cu.b], o);
    }
    const ghostG = new T.LineSegmentsGeometry();
    ghostG.setPositions(P);
    ghostG.setColors(Cl);
    const ghost = new T.LineSegments2(ghostG, lineMaterial(1.6, 0.3));
    ghost.visible = nseg > 0;
    scene.add(ghost);
    const flownG = new T.LineSegmentsGeometry();
    flownG.setPositions(P);
    flownG.setColors(Cl);
    const flown = new T.LineSegments2(flownG, lineMaterial(3.4, 1));
    flown.visible = nseg > 0;
    scene.add(flown);
    // start marker
    const s0 = vec(u.p, 0);
    const start = new T.Mesh(
      new T.SphereGeometry(1, 16, 12),
      new T.MeshStandardMaterial({ color: cu, emissive: cu, emissiveIntensity: 0.3 })
    );
    start.position.copy(s0);
    scene.add(start);
    scaled.push({ obj: start, k: 0.0045 });
    // aircraft glyph: a delta wing with a fin, nose along +z
    const gg = new T.BufferGeometry();
    gg.setAttribute("position", new T.Float32BufferAttribute([
      0, 0, 1.2, -0.95, 0, -0.7, 0, 0, -0.35,
      0, 0, 1.2, 0, 0, -0.35, 0.95, 0, -0.7,
      0, 0, 0.2, 0, 0, -0.62, 0, 0.45, -0.7,
    ], 3));
    gg.computeVertexNormals();
    const glyph = new T.Mesh(gg, new T.MeshStandardMaterial({
      color: cu, emissive: cu, emissiveIntensity: 0.45, side: T.DoubleSide, roughness: 0.5,
      transparent: true,
    }));
    scene.add(glyph);
    scaled.push({ obj: glyph, k: 0.017 });
    const dropG = new T.BufferGeometry();
    dropG.setAttribute("position", new T.Float32BufferAttribute([0, 0, 0, 0, 0, 0], 3));
    const drop = new T.Line(dropG, new T.LineBasicMaterial({ color: cu, transparent: true, opacity: 0.45 }));
    scene.add(drop);
    const shadow = new T.Mesh(
      new T.CircleGeometry(1, 24),
      new T.MeshBasicMaterial({ color: cu, transparent: true, opacity: 0.45, depthWrite: false })
    );
    shadow.rotation.x = -Math.PI / 2;
    scene.add(shadow);
    scaled.push({ obj: shadow, k: 0.006 });
    const head = new T.Vector3();
    const label = makeLabel(esc(D.agents[i]), "", D.uavColors[i]);
    labels.push({ el: label, at: () => head, show: () => glyph.visible });
    return { u, i, last, ghost, flown, Cl, Cu, glyph, drop, shadow, head, label };
  });

  // ------------------------------------------------------------------ collisions
  const crashes = D.collisions.map((c) => {
    const p = new T.Vector3(toX(c.p[0]), toY(c.p[2]), toZ(c.p[1]));
    const grp = new T.Group();
    // drawn over everything: a crash point is often inside a wall
    const red = new T.MeshBasicMaterial({ color: 0xff4d4d, depthTest: false, transparent: true });
    const core = new T.Mesh(new T.OctahedronGeometry(0.55), red);
    grp.add(core);
    for (const r of [Math.PI / 4, -Math.PI / 4]) {
      const bar = new T.Mesh(new T.BoxGeometry(0.28, 2.3, 0.28), red);
      bar.rotation.z = r;
      grp.add(bar);
    }
    const halo = new T.Mesh(
      new T.SphereGeometry(1.25, 20, 14),
      new T.MeshBasicMaterial({
        color: 0xff4d4d, transparent: true, opacity: 0.22, depthWrite: false, depthTest: false,
      })
    );
    halo.renderOrder = 9;
    grp.add(halo);
    grp.children.forEach((m) => m !== halo && (m.renderOrder = 10));
    grp.position.copy(p);
    scene.add(grp);
    scaled.push({ obj: grp, k: 0.016, billboard: true });
    const txt = `\u2715 ${D.agents[c.uav]}: ${c.name} \u00b7 t = ${fmt(c.t)} s`;
    const el = makeLabel(esc(txt), "crash");
    const item = { c, grp, el };
    labels.push({ el, at: () => p, show: () => grp.visible });
    return item;
  });

  // ------------------------------------------------------------------ camera
  const controls = new T.OrbitControls(camera, renderer.domElement);
  controls.enableDamping = true;
  controls.dampingFactor = 0.14;
  controls.zoomToCursor = true;
  controls.maxPolarAngle = Math.PI / 2 - 0.015;
  controls.minDistance = size / 400;
  controls.maxDistance = size * 8;
  const centre = new T.Vector3(
    toX((ext[0] + ext[1]) / 2), Math.max(0, (ext[4] - G) / 2), toZ((ext[2] + ext[3]) / 2)
  );
  // points of everything drawn (paths thinned, building corners, waypoints) to fit
  const corners = [];
  for (const u of D.uavs) {
    const step = Math.max(1, Math.floor(u.last / 150));
    for (let k = 0; k <= u.last; k += step) corners.push(vec(u.p, k));
    corners.push(vec(u.p, u.last));
  }
  for (const b of D.buildings) {
    for (let i = 0; i < b.fp.length; i += 2) {
      for (const h of [G, b.top]) corners.push(new T.Vector3(toX(b.fp[i]), toY(h), toZ(b.fp[i + 1])));
    }
  }
  for (const w of D.waypoints) corners.push(new T.Vector3(toX(w.p[0]), Math.max(toY(w.p[2]), 0), toZ(w.p[1])));
  // the free part of the screen (NDC) between the panels
  const WIN = { x0: -0.92, x1: 0.92, y0: -0.6, y1: 0.9 };
  function ndcBox() {
    camera.updateMatrixWorld();
    const b = { x0: Infinity, x1: -Infinity, y0: Infinity, y1: -Infinity, behind: false };
    for (const c of corners) {
      const q = proj.copy(c).project(camera);
      if (q.z > 1 || q.z < -1) b.behind = true;
      b.x0 = Math.min(b.x0, q.x);
      b.x1 = Math.max(b.x1, q.x);
      b.y0 = Math.min(b.y0, q.y);
      b.y1 = Math.max(b.y1, q.y);
    }
    return b;
  }
  function place(target, dir, r) {
    camera.position.copy(target).addScaledVector(dir, r);
    camera.lookAt(target);
  }
  function fitView(az, el) {
    // distance (bisection) and a sideways shift so that the box fills WIN
    const dir = new T.Vector3(Math.sin(az) * Math.cos(el), Math.sin(el), Math.cos(az) * Math.cos(el));
    const target = centre.clone();
    let r = size;
    for (let pass = 0; pass < 3; pass++) {
      let lo = size / 50;
      let hi = size * 20;
      for (let it = 0; it < 40; it++) {
        r = Math.sqrt(lo * hi);
        place(target, dir, r);
        const b = ndcBox();
        const fits = !b.behind && b.x1 - b.x0 <= WIN.x1 - WIN.x0 && b.y1 - b.y0 <= WIN.y1 - WIN.y0;
        if (fits) hi = r;
        else lo = r;
      }
      r = hi;
      place(target, dir, r);
      const b = ndcBox();
      const dx = (b.x0 + b.x1) / 2 - (WIN.x0 + WIN.x1) / 2;
      const dy = (b.y0 + b.y1) / 2 - (WIN.y0 + WIN.y1) / 2;
      const th = Math.tan(T.MathUtils.degToRad(camera.fov) / 2) * r;
      const right = new T.Vector3().setFromMatrixColumn(camera.matrixWorld, 0);
      const up = new T.Vector3().setFromMatrixColumn(camera.matrixWorld, 1);
      target.addScaledVector(right, dx * th * camera.aspect).addScaledVector(up, dy * th);
    }
    place(target, dir, r);
    return target;
  }
  let follow = -1;
  function setView(kind) {
    follow = -1;
    markFollowed();
    const top = kind === "top";
    const target = fitView(top ? 0 : -0.5, top ? Math.PI / 2 - 0.001 : 0.42);
    controls.target.copy(target);
    controls.update();
    dirty = true;
  }

  // ------------------------------------------------------------------ state & UI
  let cursor = N - 1; // open on the whole flight
  let playing = false;
  let simT = D.t[N - 1];
  let speed = D.defaultSpeed;
  let colorBy = "layer";
  let dirty = true;
  const slider = $("slider");
  slider.max = String(N - 1);
  slider.value = String(N - 1);
  const playBtn = $("play");

  function sampleAt(c) {
    return Math.min(N - 1, Math.max(0, Math.ceil(c - 1e-9)));
  }

  const rows = [];
  {
    const tb = $("readout-body");
    D.agents.forEach((name, i) => {
      const tr = document.createElement("tr");
      tr.innerHTML =
        `<td><span class="sw" style="background:${D.uavColors[i]}"></span>${esc(name)}</td>` +
        '<td class="task"></td><td class="du"></td><td class="dw"></td><td class="agl"></td><td class="va"></td>';
      tr.title = "click: follow this UAV (again: stop)";
      tr.addEventListener("click", () => {
        follow = follow === i ? -1 : i;
        if (follow >= 0) {
          // close in on the aircraft, keeping the viewing direction
          const off = camera.position.clone().sub(controls.target);
          off.setLength(Math.min(off.length(), Math.min(Math.max(size / 6, 150), 1500)));
          controls.target.copy(uavs[i].head);
          camera.position.copy(uavs[i].head).add(off);
          followPrev.copy(uavs[i].head);
          controls.update();
        }
        markFollowed();
        dirty = true;
      });
      tb.appendChild(tr);
      rows.push({
        tr, task: tr.querySelector(".task"), du: tr.querySelector(".du"), dw: tr.querySelector(".dw"),
        agl: tr.querySelector(".agl"), va: tr.querySelector(".va"),
      });
    });
  }
  function markFollowed() {
    rows.forEach((r, i) => r.tr.classList.toggle("followed", i === follow));
  }
  function cell(el, v, warnBelow, cautionBelow) {
    el.textContent = fmt(v);
    el.className = el.className.split(" ")[0];
    if (v === null || v === undefined) el.classList.add("na");
    else if (warnBelow !== undefined && v < warnBelow) el.classList.add("warn");
    else if (cautionBelow !== undefined && v < cautionBelow) el.classList.add("caution");
  }
  function updateReadout(k) {
    $("clock").textContent = `t = ${fmt(D.t[k] - D.t[0])} / ${fmt(D.t[N - 1] - D.t[0])} s`;
    $("readout-t").textContent = `t = ${fmt(D.t[k] - D.t[0])} s`;
    uavs.forEach((a, i) => {
      const u = a.u;
      const r = rows[i];
      const ended = k >= a.last && u.end !== "flying";
      if (!ended) {
        const code = u.code[k];
        const name = code >= 0 ? D.layers[code] : "none";
        r.task.innerHTML = `<span class="pill" style="background:${colorOf(code)}">${esc(name)}</span>`;
        cell(r.du, u.du[k], D.limits.uav_distance);
        cell(r.dw, u.dw[k], D.limits.wall_clearance);
        cell(r.agl, u.agl[k], 0, D.limits.agl);
        cell(r.va, u.va[k]);
      } else {
        r.task.innerHTML = u.end === "crash"
          ? `<span class="pill end-bad">crash: ${esc(u.endName)}</span>`
          : `<span class="pill end-ok">\u2713 arrived</span>`;
        for (const key of ["du", "dw", "agl", "va"]) cell(r[key], null);
        if (u.end === "crash") {
          cell(r.du, u.du[a.last], D.limits.uav_distance);
          cell(r.dw, u.dw[a.last], D.limits.wall_clearance);
          cell(r.agl, u.agl[a.last], 0, D.limits.agl);
        }
      }
    });
  }

  const tmpA = new T.Vector3();
  const followPrev = new T.Vector3();
  const tmpB = new T.Vector3();
  function placeUavs(c) {
    const k0 = Math.floor(c);
    const f = c - k0;
    uavs.forEach((a) => {
      const u = a.u;
      const kk = Math.min(k0, a.last);
      const frac = k0 >= a.last ? 0 : f;
      const pa = vec(u.p, kk);
      const pb = vec(u.p, Math.min(kk + 1, a.last));
      a.head.copy(pa).lerp(pb, frac);
      // heading from the local displacement
      tmpA.set(0, 0, 0);
      if (a.last >= 1) {
        const j = Math.max(1, Math.min(kk + 1, a.last));
        tmpA.copy(vec(u.p, j)).sub(vec(u.p, j - 1));
        if (tmpA.lengthSq() < 1e-6) tmpA.copy(vec(u.p, a.last)).sub(vec(u.p, a.last - 1));
      }
      if (!(tmpA.lengthSq() >= 1e-6)) tmpA.set(1, 0, 0);
      a.glyph.position.copy(a.head);
      a.glyph.lookAt(tmpB.copy(a.head).add(tmpA));
      const ended = c >= a.last && u.end !== "flying";
      a.glyph.visible = !(ended && u.end === "crash");
      a.glyph.material.opacity = ended ? 0.45 : 1;
      const dp = a.drop.geometry.attributes.position;
      dp.setXYZ(0, a.head.x, a.head.y, a.head.z);
      dp.setXYZ(1, a.head.x, 0.2, a.head.z);
      dp.needsUpdate = true;
      a.drop.visible = a.glyph.visible;
      a.shadow.position.set(a.head.x, 0.15, a.head.z);
      a.shadow.visible = a.glyph.visible;
      a.flown.geometry.instanceCount = Math.min(kk, a.last);
      a.flown.visible = a.flown.geometry.instanceCount > 0;
    });
    crashes.forEach((x) => (x.grp.visible = c >= x.c.j - 1e-9));
  }

  function setCursor(c, fromSlider) {
    cursor = Math.max(0, Math.min(N - 1, c));
    const k0 = Math.floor(cursor);
    const k1 = Math.min(k0 + 1, N - 1);
    simT = D.t[k0] + (cursor - k0) * (D.t[k1] - D.t[k0]);
    if (!fromSlider) slider.value = String(Math.round(cursor));
    placeUavs(cursor);
    updateReadout(sampleAt(cursor));
    drawTimeline();
    dirty = true;
  }
  function setPlaying(on) {
    playing = on;
    playBtn.textContent = on ? "\u275a\u275a" : "\u25b6";
    playBtn.title = on ? "pause (space)" : "play (space)";
    if (on && cursor >= N - 1 - 1e-9) setCursor(0);
    lastFrame = performance.now();
  }
  playBtn.addEventListener("click", () => setPlaying(!playing));
  slider.addEventListener("input", () => setCursor(Number(slider.value), true));
  const speedSel = $("speed");
  for (const s of [0.5, 1, 2, 5, 10, 20, 50]) {
    const o = document.createElement("option");
    o.value = String(s);
    o.textContent = `${s}\u00d7`;
    if (s === speed) o.selected = true;
    speedSel.appendChild(o);
  }
  speedSel.addEventListener("change", () => (speed = Number(speedSel.value)));
  $("view-3d").addEventListener("click", () => setView("3d"));
  $("view-top").addEventListener("click", () => setView("top"));
  const colBtn = $("color-by");
  colBtn.addEventListener("click", () => {
    colorBy = colorBy === "layer" ? "uav" : "layer";
    colBtn.textContent = colorBy === "layer" ? "colour: task" : "colour: UAV";
    uavs.forEach((a) => {
      const arr = colorBy === "layer" ? a.Cl : a.Cu;
      a.ghost.geometry.setColors(arr);
      a.flown.geometry.setColors(arr);
      a.flown.geometry.instanceCount = Math.min(Math.floor(cursor), a.last);
    });
    placeUavs(cursor);
    dirty = true;
  });
  const panelBtn = $("panels");
  function togglePanels() {
    const hide = !document.body.classList.contains("bare");
    document.body.classList.toggle("bare", hide);
    panelBtn.classList.toggle("on", !hide);
    dirty = true;
  }
  panelBtn.addEventListener("click", togglePanels);
  const ghostBtn = $("ghost");
  ghostBtn.addEventListener("click", () => {
    const on = !ghostBtn.classList.contains("on");
    ghostBtn.classList.toggle("on", on);
    uavs.forEach((a) => (a.ghost.visible = on && a.last > 0));
    dirty = true;
  });
  window.addEventListener("keydown", (ev) => {
    if (ev.target && ev.target.tagName === "SELECT") return;
    if (ev.code === "Space") {
      setPlaying(!playing);
      ev.preventDefault();
    } else if (ev.code === "ArrowRight" || ev.code === "ArrowLeft") {
      const step = (ev.shiftKey ? 10 : 1) * (ev.code === "ArrowRight" ? 1 : -1);
      setCursor(Math.round(cursor) + step);
      ev.preventDefault();
    } else if (ev.code === "KeyH") togglePanels();
    else if (ev.code === "Home") setCursor(0);
    else if (ev.code === "End") setCursor(N - 1);
  });

  // ------------------------------------------------------------------ timeline strip
  const tl = $("timeline");
  const rowH = U > 12 ? 4 : 7;
  const gap = U > 12 ? 1 : 2;
  const AXIS = 13; // px of time labels under the rows
  const tlH = U * (rowH + gap) + 4 + AXIS;
  let tlBack = null;
  function buildTimeline() {
    const dpr = window.devicePixelRatio || 1;
    const w = Math.max(tl.clientWidth, 100);
    tl.style.height = tlH + "px";
    tl.width = Math.round(w * dpr);
    tl.height = Math.round(tlH * dpr);
    const off = document.createElement("canvas");
    off.width = tl.width;
    off.height = tl.height;
    const g = off.getContext("2d");
    g.scale(dpr, dpr);
    g.fillStyle = "rgba(255,255,255,0.04)";
    g.fillRect(0, 0, w, tlH);
    const t0 = D.t[0];
    const span = Math.max(D.t[N - 1] - t0, 1e-9);
    const X = (t) => ((t - t0) / span) * w;
    uavs.forEach((a, i) => {
      const y = 2 + i * (rowH + gap);
      for (let j = 1; j <= a.last; j++) {
        g.fillStyle = colorOf(a.u.code[j]);
        const x0 = X(D.t[j - 1]);
        g.fillRect(x0, y, Math.max(X(D.t[j]) - x0 + 0.6, 0.6), rowH);
      }
      g.fillStyle = D.uavColors[i];
      g.fillRect(0, y, 3, rowH);
      if (a.u.end === "arrived") {
        g.fillStyle = "#ffffff";
        g.fillRect(X(D.t[a.last]) - 1, y - 1, 2, rowH + 2);
      }
    });
    // time axis: "nice" ticks
    const raw = span / 8;
    const mag = Math.pow(10, Math.floor(Math.log10(raw)));
    const tick = [1, 2, 5, 10].map((m) => m * mag).find((s) => s >= raw);
    g.font = "10px system-ui, sans-serif";
    g.textBaseline = "bottom";
    const yAx = tlH - AXIS + 1;
    for (let tk = 0; tk <= span + 1e-9; tk += tick) {
      const x = X(t0 + tk);
      g.fillStyle = "rgba(200,210,225,0.35)";
      g.fillRect(x, yAx, 1, 3);
      g.fillStyle = "#93a1b3";
      g.textAlign = x < 10 ? "left" : x > w - 20 ? "right" : "center";
      g.fillText(`${+tk.toFixed(3)} s`, x, tlH);
    }
    for (const c of D.collisions) {
      const x = X(c.t);
      const y = 2 + c.uav * (rowH + gap) + rowH / 2;
      g.fillStyle = "#ff4d4d";
      g.beginPath();
      g.arc(x, y, rowH * 0.75 + 1, 0, 2 * Math.PI);
      g.fill();
    }
    tlBack = off;
  }
  function drawTimeline() {
    if (!tlBack) return;
    const g = tl.getContext("2d");
    const dpr = window.devicePixelRatio || 1;
    g.setTransform(1, 0, 0, 1, 0, 0);
    g.clearRect(0, 0, tl.width, tl.height);
    g.drawImage(tlBack, 0, 0);
    const w = tl.width / dpr;
    const x = ((D.t[Math.floor(cursor)] - D.t[0]) / Math.max(D.t[N - 1] - D.t[0], 1e-9)) * w;
    g.scale(dpr, dpr);
    g.fillStyle = "rgba(0,0,0,0.35)";
    g.fillRect(x, 0, w - x, tlH - AXIS);
    g.fillStyle = "#ffffff";
    g.fillRect(x - 1, 0, 2, tlH - AXIS + 2);
  }
  let tlDrag = false;
  function seekTimeline(ev) {
    const r = tl.getBoundingClientRect();
    const f = Math.min(Math.max((ev.clientX - r.left) / r.width, 0), 1);
    setCursor(indexAtTime(D.t[0] + f * (D.t[N - 1] - D.t[0])));
  }
  tl.addEventListener("pointerdown", (ev) => {
    tlDrag = true;
    tl.setPointerCapture(ev.pointerId);
    seekTimeline(ev);
  });
  tl.addEventListener("pointermove", (ev) => tlDrag && seekTimeline(ev));
  tl.addEventListener("pointerup", () => (tlDrag = false));

  // ------------------------------------------------------------------ legend
  {
    const lg = $("legend");
    let html = '<div class="hd">path colour: highest active task</div>';
    for (const code of D.colorLayers) {
      const pct = D.layerShare[code];
      const muted = pct === 0 ? ' style="opacity:0.45"' : "";
      html += `<div class="row"${muted}><span class="line" style="background:${D.layerColors[code]}"></span>` +
        `${esc(D.layers[code])}<span class="pct">${pct === null ? "" : fmt(pct) + " %"}</span></div>`;
    }
    if (D.noneShare > 0) {
      html += `<div class="row"><span class="line" style="background:${D.noneColor}"></span>` +
        `no task active<span class="pct">${fmt(D.noneShare)} %</span></div>`;
    }
    if (D.overlayNote) html += `<div class="note">${esc(D.overlayNote)}</div>`;
    const nc = D.collisions.length;
    html += '<div class="marks">' +
      '<span><b style="color:#cfd8e3">\u25b2</b> UAV</span>' +
      '<span><b style="color:#cfd8e3">\u25cf</b> start</span>' +
      '<span><b style="color:#f4f7fb">\u25ef</b> waypoint</span>' +
      `<span><b style="color:#ff4d4d">\u2715</b> collision (${nc || "none"})</span></div>`;
    lg.innerHTML = html;
  }

  // ------------------------------------------------------------------ frame loop
  const compass = $("compass-needle");
  function layoutLabels() {
    const w = renderer.domElement.clientWidth;
    const h = renderer.domElement.clientHeight;
    for (const l of labels) {
      if (!l.show()) {
        l.el.style.display = "none";
        continue;
      }
      proj.copy(l.at()).project(camera);
      if (proj.z > 1 || proj.z < -1 || Math.abs(proj.x) > 1.05 || Math.abs(proj.y) > 1.05) {
        l.el.style.display = "none";
        continue;
      }
      l.el.style.display = "";
      const x = ((proj.x + 1) / 2) * w;
      const y = ((1 - proj.y) / 2) * h;
      l.el.style.left = x.toFixed(1) + "px";
      l.el.style.top = y.toFixed(1) + "px";
    }
  }
  function refog() {
    // fog starts beyond what the camera looks at, whatever the zoom
    const d = camera.position.distanceTo(controls.target);
    scene.fog.near = d * 1.5 + size * 0.3;
    scene.fog.far = scene.fog.near + size * 5;
  }
  function rescale() {
    for (const s of scaled) {
      const d = camera.position.distanceTo(s.obj.position);
      s.obj.scale.setScalar(Math.max(d * s.k, 0.05));
      if (s.billboard) s.obj.quaternion.copy(camera.quaternion);
    }
  }
  function resize() {
    const w = view.clientWidth || window.innerWidth;
    const h = view.clientHeight || window.innerHeight;
    renderer.setSize(w, h, false);
    camera.aspect = w / Math.max(h, 1);
    camera.updateProjectionMatrix();
    const res = new T.Vector2();
    renderer.getDrawingBufferSize(res);
    for (const m of lineMats) m.resolution.set(res.x, res.y);
    buildTimeline();
    drawTimeline();
    $("readout").style.bottom = $("controls").offsetHeight + 22 + "px";
    dirty = true;
  }
  window.addEventListener("resize", resize);
  controls.addEventListener("change", () => (dirty = true));

  let lastFrame = performance.now();
  let frames = 0;
  function frame(now) {
    const dt = Math.min((now - lastFrame) / 1000, 0.25);
    lastFrame = now;
    if (playing) {
      simT += dt * speed;
      if (simT >= D.t[N - 1]) {
        setCursor(N - 1);
        setPlaying(false);
      } else {
        setCursor(indexAtTime(simT));
      }
    }
    if (follow >= 0) {
      const h = uavs[follow].head;
      if (!followPrev.equals(h)) {
        const delta = tmpA.copy(h).sub(controls.target);
        controls.target.add(delta);
        camera.position.add(delta);
        followPrev.copy(h);
        dirty = true;
      }
    }
    controls.update();
    if (dirty) {
      refog();
      rescale();
      renderer.render(scene, camera);
      layoutLabels();
      const az = controls.getAzimuthalAngle();
      compass.setAttribute("transform", `rotate(${(az * 180) / Math.PI} 23 23)`);
      dirty = false;
      frames += 1;
      window.__replay.frames = frames;
    }
    requestAnimationFrame(frame);
  }

  // public hooks (also used by the tests)
  window.__replay = {
    ready: false,
    frames: 0,
    samples: N,
    uavs: U,
    cursor: () => cursor,
    setCursor: (c) => setCursor(c),
    setView,
    play: () => setPlaying(true),
    pause: () => setPlaying(false),
  };
  resize();
  setView("3d");
  setCursor(cursor);
  refog();
  rescale();
  renderer.render(scene, camera);
  layoutLabels();
  window.__replay.ready = true;
  window.__replay.frames = 1;
  requestAnimationFrame(frame);
})();
