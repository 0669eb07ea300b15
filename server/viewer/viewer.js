// CloudVision viewer: plain JS, no dependencies. Talks to /v1 (list, localize) and
// /viewer/api (bird's-eye view). The API key stays in this tab (sessionStorage).
"use strict";
(function () {
  const $ = (id) => document.getElementById(id);
  const state = { mapId: null, bev: null, image: null, imageFile: null, pose: null };

  function setStatus(text, isError) {
    const s = $("status");
    s.textContent = text;
    s.className = isError ? "err" : "";
  }

  function headers() {
    return { Authorization: "Bearer " + $("key").value.trim() };
  }

  async function api(path, options) {
    const r = await fetch(path, Object.assign({ headers: headers() }, options || {}));
    const text = await r.text();
    let body = null;
    try { body = JSON.parse(text); } catch (e) { body = null; }
    if (!r.ok) {
      const msg = body && (body.message || (body.error && body.error.message)) || text;
      throw new Error(r.status + ": " + msg);
    }
    return body;
  }

  // ------------------------------------------------------------------ maps
  async function listMaps() {
    sessionStorage.setItem("cloudvision-key", $("key").value.trim());
    setStatus("loading maps...");
    try {
      const body = await api("/v1/maps");
      const ul = $("maps");
      ul.textContent = "";
      for (const m of body.maps) {
        const li = document.createElement("li");
        li.dataset.mapId = m.map_id;
        li.innerHTML = "";
        li.appendChild(document.createTextNode(m.name + " "));
        const st = document.createElement("span");
        st.className = "st";
        st.textContent = "(" + m.state + ", " + m.num_points + " pts, " + m.num_images + " img)";
        li.appendChild(st);
        li.addEventListener("click", () => selectMap(m.map_id, li));
        ul.appendChild(li);
      }
      setStatus(body.maps.length + " map(s)");
    } catch (e) {
      setStatus(e.message, true);
    }
  }

  async function selectMap(mapId, li) {
    for (const x of document.querySelectorAll("#maps li")) x.classList.remove("sel");
    if (li) li.classList.add("sel");
    state.mapId = mapId;
    state.pose = null;
    setStatus("loading map " + mapId + "...");
    try {
      state.bev = await api("/viewer/api/maps/" + encodeURIComponent(mapId) + "/bev");
      $("bev-title").textContent = "Bird's-eye view: " + mapId + " (" + state.bev.num_points +
        " points, " + state.bev.cameras.length + " cameras)";
      drawBev();
      setStatus("map " + mapId + " loaded");
      updateButton();
    } catch (e) {
      setStatus(e.message, true);
    }
  }

  // ------------------------------------------------------------------ geometry
  function quatToR(q) {  // {x,y,z,w} -> row-major 3x3
    const { x, y, z, w } = q;
    return [
      [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
      [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
      [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ];
  }

  function bevTransform(canvas) {
    const b = state.bev.bounds || { min: [-1, -1, 0], max: [1, 1, 0] };
    const xs = [b.min[0], b.max[0]], ys = [b.min[1], b.max[1]];
    for (const c of state.bev.cameras) { xs.push(c.T_map_cam.translation[0]); ys.push(c.T_map_cam.translation[1]); }
    if (state.pose) { xs.push(state.pose.translation[0]); ys.push(state.pose.translation[1]); }
    const x0 = Math.min(...xs), x1 = Math.max(...xs), y0 = Math.min(...ys), y1 = Math.max(...ys);
    const pad = 20, w = canvas.width - 2 * pad, h = canvas.height - 2 * pad;
    const s = Math.min(w / Math.max(x1 - x0, 1e-6), h / Math.max(y1 - y0, 1e-6));
    const ox = pad + (w - s * (x1 - x0)) / 2, oy = pad + (h - s * (y1 - y0)) / 2;
    // map x to the right, map y up (z up: a top-down view)
    return (x, y) => [ox + s * (x - x0), canvas.height - (oy + s * (y - y0))];
  }

  function drawCamera(ctx, T, toPx, color) {
    const R = quatToR(T.rotation), t = T.translation;
    const [px, py] = toPx(t[0], t[1]);
    // viewing direction = camera z axis in the map frame (third column of R)
    let dx = R[0][2], dy = R[1][2];
    const n = Math.hypot(dx, dy) || 1;
    dx /= n; dy /= n;
    const L = 14, a = 0.45;
    const tip = [px + L * dx, py - L * dy];
    const l = [px + L * 0.6 * (dx * Math.cos(a) - dy * Math.sin(a)), py - L * 0.6 * (dx * Math.sin(a) + dy * Math.cos(a))];
    const r = [px + L * 0.6 * (dx * Math.cos(-a) - dy * Math.sin(-a)), py - L * 0.6 * (dx * Math.sin(-a) + dy * Math.cos(-a))];
    ctx.strokeStyle = color; ctx.fillStyle = color; ctx.lineWidth = 2;
    ctx.beginPath(); ctx.arc(px, py, 3.5, 0, 2 * Math.PI); ctx.fill();
    ctx.beginPath(); ctx.moveTo(px, py); ctx.lineTo(tip[0], tip[1]); ctx.stroke();
    ctx.beginPath(); ctx.moveTo(l[0], l[1]); ctx.lineTo(tip[0], tip[1]); ctx.lineTo(r[0], r[1]); ctx.stroke();
  }

  function drawBev() {
    const canvas = $("bev"), ctx = canvas.getContext("2d");
    ctx.fillStyle = "#111"; ctx.fillRect(0, 0, canvas.width, canvas.height);
    if (!state.bev) return;
    const toPx = bevTransform(canvas), pts = state.bev.points, cols = state.bev.colors;
    const b = state.bev.bounds;
    const zr = b ? Math.max(b.max[2] - b.min[2], 1e-6) : 1;
    for (let i = 0; i < pts.length; i++) {
      const [x, y] = toPx(pts[i][0], pts[i][1]);
      if (cols) ctx.fillStyle = "rgb(" + cols[i][0] + "," + cols[i][1] + "," + cols[i][2] + ")";
      else { const g = Math.round(80 + 175 * (pts[i][2] - (b ? b.min[2] : 0)) / zr); ctx.fillStyle = "rgb(" + g + "," + g + "," + g + ")"; }
      ctx.fillRect(x - 1, y - 1, 2, 2);
    }
    for (const c of state.bev.cameras) drawCamera(ctx, c.T_map_cam, toPx, "#4fc3f7");
    if (state.pose) drawCamera(ctx, state.pose, toPx, "#ff5252");
  }

  // ------------------------------------------------------------------ query image
  function loadFile(file) {
    state.imageFile = file;
    const img = new Image();
    img.onload = () => {
      state.image = img;
      const w = img.naturalWidth, h = img.naturalHeight;
      if (!$("params").value.trim()) {  // a guess the user should replace: 60 deg HFOV
        const f = (0.5 * w / Math.tan(Math.PI / 6)).toFixed(2);
        $("params").value = [f, f, ((w - 1) / 2).toFixed(2), ((h - 1) / 2).toFixed(2)].join(", ");
      }
      drawOverlay();
      updateButton();
      setStatus("image " + file.name + " (" + w + "x" + h + ")");
    };
    img.onerror = () => setStatus("could not read " + file.name + " as an image", true);
    img.src = URL.createObjectURL(file);
  }

  function updateButton() {
    $("localize").disabled = !(state.mapId && state.imageFile);
  }

  function cameraDoc() {
    const params = $("params").value.split(/[\s,]+/).filter((s) => s).map(Number);
    if (!params.length || params.some((p) => !isFinite(p))) throw new Error("params: enter numbers separated by commas");
    return { model: $("model").value, width: state.image.naturalWidth, height: state.image.naturalHeight, params };
  }

  function pinhole(cam) {  // fx, fy, cx, cy of any COLMAP model (distortion ignored in the overlay)
    const p = cam.params;
    if (cam.model === "SIMPLE_PINHOLE" || cam.model === "SIMPLE_RADIAL" || cam.model === "RADIAL") return [p[0], p[0], p[1], p[2]];
    return [p[0], p[1], p[2], p[3]];
  }

  function drawOverlay() {
    const canvas = $("overlay"), ctx = canvas.getContext("2d"), img = state.image;
    if (!img) return;
    canvas.width = img.naturalWidth; canvas.height = img.naturalHeight;
    ctx.drawImage(img, 0, 0);
    if (!state.pose || !state.bev) return;
    const cam = state.camera, [fx, fy, cx, cy] = pinhole(cam);
    const R = quatToR(state.pose.rotation), t = state.pose.translation;
    let drawn = 0;
    for (const p of state.bev.points) {
      // p_cam = R^T (p_map - t)  (T_map_cam maps camera points into the map)
      const d = [p[0] - t[0], p[1] - t[1], p[2] - t[2]];
      const xc = R[0][0] * d[0] + R[1][0] * d[1] + R[2][0] * d[2];
      const yc = R[0][1] * d[0] + R[1][1] * d[1] + R[2][1] * d[2];
      const zc = R[0][2] * d[0] + R[1][2] * d[1] + R[2][2] * d[2];
      if (zc <= 1e-3) continue;
      const u = fx * xc / zc + cx, v = fy * yc / zc + cy;  // pixel centre (0, 0): OpenCV
      if (u < -0.5 || v < -0.5 || u > canvas.width - 0.5 || v > canvas.height - 0.5) continue;
      ctx.fillStyle = "#00e676";
      ctx.fillRect(u - 1, v - 1, 2, 2);
      drawn++;
    }
    canvas.dataset.reprojected = String(drawn);
  }

  async function localize() {
    let cam;
    try { cam = cameraDoc(); } catch (e) { setStatus(e.message, true); return; }
    const form = new FormData();
    form.append("image", state.imageFile, state.imageFile.name || "query.png");
    form.append("request", JSON.stringify({ camera: cam }));
    setStatus("localizing...");
    try {
      const body = await api("/v1/maps/" + encodeURIComponent(state.mapId) + "/localize", { method: "POST", body: form });
      $("result").textContent = JSON.stringify(body, null, 2);
      state.camera = cam;
      state.pose = body.T_map_cam;
      drawBev();
      drawOverlay();
      setStatus(body.status + (body.status === "localized" ? " (confidence " + body.confidence.toFixed(2) + ")" : ": " + body.message));
      document.body.dataset.localized = body.status;
    } catch (e) {
      setStatus(e.message, true);
    }
  }

  // ------------------------------------------------------------------ wiring
  $("key").value = sessionStorage.getItem("cloudvision-key") || "";
  $("load").addEventListener("click", listMaps);
  $("key").addEventListener("keydown", (e) => { if (e.key === "Enter") listMaps(); });
  $("file").addEventListener("change", (e) => { if (e.target.files[0]) loadFile(e.target.files[0]); });
  const drop = $("drop");
  drop.addEventListener("dragover", (e) => { e.preventDefault(); drop.classList.add("over"); });
  drop.addEventListener("dragleave", () => drop.classList.remove("over"));
  drop.addEventListener("drop", (e) => {
    e.preventDefault(); drop.classList.remove("over");
    if (e.dataTransfer.files[0]) loadFile(e.dataTransfer.files[0]);
  });
  $("localize").addEventListener("click", localize);
})();
