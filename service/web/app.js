// ridgevalley operator page: plain JavaScript, no framework, nothing fetched from outside.
//
// The map is a canvas in an equirectangular view of the tile: world coordinates are
// u = (lon - west) * cos(lat_mid) and v = north - lat (degrees), so the server's lon/lat
// hillshade image, the GeoJSON lines and the clicks all go through one linear map, and the
// picture keeps its shape (the cos(lat) stretch varies by < 0.5 % across a tile).
"use strict";

(() => {
  const $ = (id) => document.getElementById(id);
  const COLOURS = { ridge: "#d7191c", valley: "#1f5fd6", path: "#ffd60a", casing: "#111111",
                    start: "#00c853", goal: "#ffffff", observer: "#ff3d00", seen: "#ff3d00",
                    nogo: "#b42318", nogoFill: "rgba(180, 35, 24, 0.28)", old: "#6b7280",
                    revision: "#7b2cbf" };
  const STAGE_NAMES = { mesh: "terrain mesh", features: "ridge and valley lines",
                        fields: "distance fields", sight: "sight-line grid",
                        visibility: "visibility index", viewsheds: "observers' viewsheds",
                        path: "path", mission: "mission" };

  const state = {
    auth: "open",
    profiles: {},        // name -> {name, description, vehicle_class} from /ui/config.json
    tiles: [],
    tile: null,          // TilePublic
    image: null,         // ImageBitmap / HTMLImageElement of the hillshade
    bounds: null,        // {west, south, east, north} of the image
    k: 1,                // cos(mid latitude)
    lines: null,         // {ridge: [Path2D x3], valley: [...]} in world coordinates
    lineCount: 0,
    start: null,         // [lon, lat]
    goal: null,
    observers: [],       // [{lonlat: [lon, lat], eye_m, range_m (null: unlimited)}]
    exposedWorld: null,  // Path2D of the path's stretches in an observer's sight
    pick: "start",
    plan: null,          // PlanPublic
    path: null,          // [[lon, lat, z], ...]
    pathWorld: null,     // Path2D
    view: { scale: 1, ox: 0, oy: 0 },
    loadToken: 0,
    tactics: {},         // TacticPublic by name, from /ui/config.json
    slopeUrl: null,      // the tile's slope PNG (whole degrees per hillshade pixel)
    slope: null,         // its ImageData, once loaded
    steep: null,         // canvas: the pixels steeper than the limit, tinted
    steepShare: 0,       // share of the terrain's pixels steeper than the limit
    viewsheds: new Map(),  // observer key -> {canvas, seen: share of pixels in sight}
    viewshedsShown: 0,   // how many observers' viewsheds are drawn now
    vehicles: [],        // VehiclePublic of the operator's configured vehicles
    upload: null,        // UploadPublic of the last upload from this page
    noGo: [],            // closed no-go rings, each [[lon, lat], ...] (3 or more corners)
    drawing: [],         // the no-go ring being drawn, corners so far
    kbd: null,           // [lon, lat] of the keyboard's cross on the map, once used
    schemas: null,       // components.schemas of the OpenAPI document
    altitude: null,      // {along_m, terrain_m, flown_m (null: ground vehicle)} of the route
    revision: null,      // {old: Path2D | null, new: Path2D} of the standing revision shown
  };

  // -- API ----------------------------------------------------------------------------

  function headers(extra) {
    const h = Object.assign({}, extra || {});
    const token = $("token").value.trim();
    if (token) h.Authorization = "Bearer " + token;
    return h;
  }

  async function api(path, options) {
    const opts = Object.assign({}, options || {});
    opts.headers = headers(opts.headers);
    const response = await fetch(path, opts);
    if (!response.ok) {
      let detail = response.status + " " + response.statusText;
      try {
        const body = await response.json();
        detail = body.detail || detail;
        if (body.code) detail += " (" + body.code + ")";
      } catch (e) { /* not JSON */ }
      const error = new Error(detail);
      error.status = response.status;
      throw error;
    }
    return response;
  }

  function say(text, kind) {
    const el = $("message");
    el.textContent = text || "";
    el.className = "small " + (kind || "");
  }

  // -- map geometry -------------------------------------------------------------------

  const canvas = $("map");
  const ctx = canvas.getContext("2d");

  function toWorld(lon, lat) {
    return [(lon - state.bounds.west) * state.k, state.bounds.north - lat];
  }
  function fromWorld(u, v) {
    return [state.bounds.west + u / state.k, state.bounds.north - v];
  }
  function toScreen(lon, lat) {
    const [u, v] = toWorld(lon, lat);
    return [u * state.view.scale + state.view.ox, v * state.view.scale + state.view.oy];
  }
  function fromScreen(x, y) {
    return fromWorld((x - state.view.ox) / state.view.scale, (y - state.view.oy) / state.view.scale);
  }

  function fit() {
    if (!state.bounds) return;
    const rect = canvas.getBoundingClientRect();
    const w = (state.bounds.east - state.bounds.west) * state.k;
    const h = state.bounds.north - state.bounds.south;
    const scale = 0.96 * Math.min(rect.width / w, rect.height / h);
    state.view = { scale, ox: (rect.width - w * scale) / 2, oy: (rect.height - h * scale) / 2 };
    draw();
  }

  function resize() {
    const rect = canvas.getBoundingClientRect();
    const dpr = window.devicePixelRatio || 1;
    canvas.width = Math.max(1, Math.round(rect.width * dpr));
    canvas.height = Math.max(1, Math.round(rect.height * dpr));
    draw();
  }

  // -- drawing ------------------------------------------------------------------------

  function draw() {
    const dpr = window.devicePixelRatio || 1;
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    ctx.fillStyle = "#d9d9d9";
    ctx.fillRect(0, 0, canvas.width, canvas.height);
    if (!state.bounds) return;
    const { scale, ox, oy } = state.view;
    // world -> device pixels
    ctx.setTransform(dpr * scale, 0, 0, dpr * scale, dpr * ox, dpr * oy);
    const w = (state.bounds.east - state.bounds.west) * state.k;
    const h = state.bounds.north - state.bounds.south;
    if (state.image) {
      ctx.imageSmoothingEnabled = true;
      ctx.drawImage(state.image, 0, 0, w, h);
    }
    if (state.steep && $("show-steep").checked) {
      ctx.imageSmoothingEnabled = false;  // a pixel is steep or not
      ctx.drawImage(state.steep, 0, 0, w, h);
    }
    if ($("show-viewsheds").checked) {
      ctx.imageSmoothingEnabled = false;
      for (const o of state.observers) {
        const shade = state.viewsheds.get(viewshedKey(o));
        if (shade && shade.canvas) ctx.drawImage(shade.canvas, 0, 0, w, h);
      }
    }
    const px = 1 / scale; // one CSS pixel in world units
    ctx.lineCap = "round";
    ctx.lineJoin = "round";
    drawNoGo(px);
    if (state.lines) {
      for (const kind of ["valley", "ridge"]) {
        state.lines[kind].forEach((path, level) => {
          ctx.strokeStyle = COLOURS[kind];
          ctx.globalAlpha = 0.35 + 0.3 * level;
          ctx.lineWidth = (0.6 + 0.6 * level) * px;
          ctx.stroke(path);
        });
      }
      ctx.globalAlpha = 1;
    }
    if (state.exposedWorld) {
      ctx.strokeStyle = COLOURS.seen;
      ctx.lineWidth = 12 * px;
      ctx.stroke(state.exposedWorld);
    }
    if (state.pathWorld) {
      ctx.strokeStyle = COLOURS.casing;
      ctx.lineWidth = 6.5 * px;
      ctx.stroke(state.pathWorld);
      const tactic = state.plan && state.tactics[state.plan.request.tactic];
      ctx.strokeStyle = (tactic && tactic.path_colour) || COLOURS.path;
      ctx.lineWidth = 3.8 * px;
      ctx.stroke(state.pathWorld);
    }
    // a standing mission's revision over the plan: the newer solid, the older dashed on top
    if (state.revision) {
      ctx.strokeStyle = COLOURS.revision;
      ctx.lineWidth = 3.5 * px;
      ctx.stroke(state.revision.new);
      if (state.revision.old) {
        ctx.setLineDash([8 * px, 6 * px]);
        ctx.strokeStyle = COLOURS.old;
        ctx.lineWidth = 3 * px;
        ctx.stroke(state.revision.old);
        ctx.setLineDash([]);
      }
    }
    // markers in CSS pixels
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    if (state.start) marker(state.start, "start");
    if (state.goal) marker(state.goal, "goal");
    state.observers.forEach((o, i) => observerMarker(o.lonlat, i + 1));
    // the cross shows when the keyboard has the map (not after a mouse click on it)
    if (state.kbd && canvas.matches(":focus-visible")) crossMarker(state.kbd);
  }

  // The no-go areas (hatched red) and the corners of the one being drawn, in world units.
  function drawNoGo(px) {
    for (const area of state.noGo) {
      const path = worldPath(area, true);
      ctx.fillStyle = COLOURS.nogoFill;
      ctx.fill(path);
      ctx.strokeStyle = COLOURS.nogo;
      ctx.lineWidth = 2 * px;
      ctx.stroke(path);
    }
    if (state.drawing.length) {
      ctx.strokeStyle = COLOURS.nogo;
      ctx.lineWidth = 2 * px;
      ctx.setLineDash([6 * px, 4 * px]);
      ctx.stroke(worldPath(state.drawing, false));
      ctx.setLineDash([]);
      for (const p of state.drawing) {
        const [u, v] = toWorld(p[0], p[1]);
        ctx.fillStyle = COLOURS.nogo;
        ctx.fillRect(u - 3 * px, v - 3 * px, 6 * px, 6 * px);
      }
    }
  }

  function crossMarker(lonlat) {
    const [x, y] = toScreen(lonlat[0], lonlat[1]);
    ctx.lineWidth = 3;
    ctx.strokeStyle = "#fff";
    for (const pass of [["#fff", 4], ["#000", 1.6]]) {
      ctx.strokeStyle = pass[0];
      ctx.lineWidth = pass[1];
      ctx.beginPath();
      ctx.moveTo(x - 12, y); ctx.lineTo(x - 4, y); ctx.moveTo(x + 4, y); ctx.lineTo(x + 12, y);
      ctx.moveTo(x, y - 12); ctx.lineTo(x, y - 4); ctx.moveTo(x, y + 4); ctx.lineTo(x, y + 12);
      ctx.stroke();
    }
  }

  function observerMarker(lonlat, n) {
    const [x, y] = toScreen(lonlat[0], lonlat[1]);
    ctx.beginPath();
    ctx.moveTo(x, y - 9);
    ctx.lineTo(x + 8, y + 6);
    ctx.lineTo(x - 8, y + 6);
    ctx.closePath();
    ctx.fillStyle = COLOURS.observer;
    ctx.fill();
    ctx.lineWidth = 1.6;
    ctx.strokeStyle = "#000";
    ctx.stroke();
    ctx.font = "bold 12px system-ui, sans-serif";
    ctx.lineWidth = 4;
    ctx.strokeStyle = "#fff";
    ctx.strokeText(String(n), x + 10, y + 4);
    ctx.fillStyle = "#000";
    ctx.fillText(String(n), x + 10, y + 4);
  }

  function marker(lonlat, kind) {
    const [x, y] = toScreen(lonlat[0], lonlat[1]);
    ctx.lineWidth = 2;
    ctx.strokeStyle = "#000";
    if (kind === "start") {
      ctx.beginPath();
      ctx.arc(x, y, 8, 0, 2 * Math.PI);
      ctx.fillStyle = COLOURS.start;
      ctx.fill();
      ctx.stroke();
    } else {
      ctx.fillStyle = COLOURS.goal;
      ctx.fillRect(x - 7.5, y - 7.5, 15, 15);
      ctx.strokeRect(x - 7.5, y - 7.5, 15, 15);
      ctx.fillStyle = "#000";
      ctx.fillRect(x - 3, y - 3, 6, 6);
    }
    ctx.font = "bold 13px system-ui, sans-serif";
    ctx.lineWidth = 4;
    ctx.strokeStyle = "#fff";
    const label = kind === "start" ? "Start" : "Goal";
    ctx.strokeText(label, x + 11, y - 9);
    ctx.fillStyle = "#000";
    ctx.fillText(label, x + 11, y - 9);
  }

  function buildLines(geojson) {
    // three strength classes per kind, each one Path2D: fast to redraw on pan and zoom
    const features = (geojson.features || []).filter((f) => f.geometry && f.geometry.type === "LineString");
    const strengths = features.map((f) => (f.properties && f.properties.strength) || 0).sort((a, b) => a - b);
    const p90 = strengths.length ? strengths[Math.floor(0.9 * (strengths.length - 1))] || 1 : 1;
    const lines = { ridge: [new Path2D(), new Path2D(), new Path2D()],
                    valley: [new Path2D(), new Path2D(), new Path2D()] };
    for (const f of features) {
      const kind = f.properties.kind === "ridge" ? "ridge" : "valley";
      const level = Math.min(2, Math.floor(3 * Math.min(1, (f.properties.strength || 0) / p90)));
      const path = lines[kind][level];
      f.geometry.coordinates.forEach((c, i) => {
        const [u, v] = toWorld(c[0], c[1]);
        if (i === 0) path.moveTo(u, v); else path.lineTo(u, v);
      });
    }
    state.lines = lines;
    state.lineCount = features.length;
  }

  // A polyline (or, `closed`, a polygon) of [lon, lat, ...] points in world coordinates.
  function worldPath(coords, closed) {
    const path = new Path2D();
    coords.forEach((c, i) => {
      const [u, v] = toWorld(c[0], c[1]);
      if (i === 0) path.moveTo(u, v); else path.lineTo(u, v);
    });
    if (closed) path.closePath();
    return path;
  }

  function buildPath(coords) {
    state.path = coords;
    state.pathWorld = worldPath(coords, false);
  }

  // -- tiles --------------------------------------------------------------------------

  function tileLabel(t) {
    const size = t.size.rows ? `${t.size.rows}×${t.size.cols}` : `${t.size.vertices} vertices`;
    return `${t.name} (${size})`;
  }

  async function loadTiles(selectId) {
    const response = await api("/v1/tiles?limit=1000");
    const body = await response.json();
    state.tiles = body.items;
    const select = $("tile-select");
    select.innerHTML = "";
    const none = document.createElement("option");
    none.value = "";
    none.textContent = state.tiles.length ? "— choose a tile —" : "no tiles yet: upload one";
    select.appendChild(none);
    for (const t of state.tiles) {
      const o = document.createElement("option");
      o.value = t.id;
      o.textContent = tileLabel(t);
      select.appendChild(o);
    }
    if (selectId) {
      select.value = selectId;
      await selectTile(selectId);
    }
  }

  async function selectTile(id) {
    const token = ++state.loadToken;
    state.tile = state.tiles.find((t) => t.id === id) || null;
    setURL(state.tile && state.tile.id, null);
    Object.assign(state, { image: null, bounds: null, lines: null, lineCount: 0, start: null,
                           goal: null, path: null, pathWorld: null, plan: null,
                           observers: [], exposedWorld: null, slopeUrl: null, slope: null,
                           steep: null, steepShare: 0, viewshedsShown: 0, noGo: [],
                           drawing: [], kbd: null, revision: null, altitude: null });
    state.viewsheds = new Map();
    renderNoGo();
    $("revision-view").hidden = true;
    $("legend-old").hidden = true;
    $("hint-action").hidden = true;
    $("vehicle-upload").hidden = true;
    renderObservers();
    document.body.dataset.tileLoaded = "0";
    document.body.dataset.features = "0";
    document.body.dataset.state = "idle";
    $("result").hidden = true;
    $("progress").hidden = true;
    setPick("start");
    updatePoints();
    draw();
    if (!state.tile) {
      $("map-empty").hidden = false;
      $("tile-info").textContent = "";
      $("tile-rename").hidden = true;
      return;
    }
    const t = state.tile;
    $("tile-rename").hidden = false;
    $("tile-name").value = t.name;
    const res = t.resolution_m || {};
    const resText = res.x ? `${res.x.toFixed(0)} m cells` : "";
    $("tile-info").textContent = `${t.format}, ${t.crs || "no CRS"}, ${resText} · ` +
      `${t.elevation_m.min.toFixed(0)}–${t.elevation_m.max.toFixed(0)} m (${t.vertical_datum})`;
    $("map-empty").hidden = false;
    $("map-empty").textContent = "Rendering the terrain…";
    try {
      const info = await (await api(`/v1/tiles/${id}/hillshade.json`)).json();
      const blob = await (await api(info.image)).blob();
      const image = await loadImage(blob);
      if (token !== state.loadToken) return;
      state.bounds = info.bounds_lonlat;
      state.slopeUrl = info.slope_image;
      state.k = Math.cos(((state.bounds.south + state.bounds.north) / 2) * Math.PI / 180);
      state.image = image;
      $("map-empty").hidden = true;
      document.body.dataset.tileLoaded = "1";
      fit();
      updateSteep();
    } catch (e) {
      $("map-empty").textContent = "Could not render the tile: " + e.message;
      return;
    }
    say("Finding the ridge and valley lines… (the first time on a big tile takes a minute)");
    try {
      const geojson = await (await api(`/v1/tiles/${id}/features`)).json();
      if (token !== state.loadToken) return;
      buildLines(geojson);
      document.body.dataset.features = String(state.lineCount);
      say(`${state.lineCount.toLocaleString()} ridge and valley lines. Click the map to set the start.`);
      draw();
    } catch (e) {
      if (token === state.loadToken) say("Ridge and valley lines unavailable: " + e.message, "error");
    }
  }

  // The display name only: the tile keeps its id and is still read as it was uploaded.
  async function renameTile() {
    const t = state.tile;
    const name = $("tile-name").value.trim();
    if (!t || !name || name === t.name) return;
    try {
      const response = await api(`/v1/tiles/${t.id}`, {
        method: "PATCH", headers: { "Content-Type": "application/json" },
        body: JSON.stringify({ name }),
      });
      const tile = await response.json();
      Object.assign(t, tile);
      const option = [...$("tile-select").options].find((o) => o.value === t.id);
      if (option) option.textContent = tileLabel(t);
      say(`Renamed to ${tile.name}.`, "ok");
    } catch (e) {
      say("Could not rename the tile: " + e.message, "error");
    }
  }

  function loadImage(blob) {
    if (window.createImageBitmap) return createImageBitmap(blob);
    return new Promise((resolve, reject) => {
      const img = new Image();
      img.onload = () => resolve(img);
      img.onerror = reject;
      img.src = URL.createObjectURL(blob);
    });
  }

  async function uploadTile(file) {
    const form = new FormData();
    form.append("file", file, file.name);
    form.append("name", file.name);
    const crs = $("upload-crs").value.trim();
    const datum = $("upload-datum").value.trim();
    if (crs) form.append("crs", crs);
    if (datum) form.append("vertical_datum", datum);
    say(`Uploading ${file.name}…`);
    try {
      const response = await api("/v1/tiles", { method: "POST", body: form });
      const tile = await response.json();
      say(response.status === 201 ? `Uploaded ${tile.name}.` : `${tile.name} was uploaded before.`, "ok");
      await loadTiles(tile.id);
    } catch (e) {
      say("Upload failed: " + e.message, "error");
    }
  }

  // -- start, goal, plan --------------------------------------------------------------

  function setPick(which) {
    state.pick = which;
    for (const b of document.querySelectorAll("button.pick")) {
      b.classList.toggle("active", b.dataset.pick === which);
      b.setAttribute("aria-pressed", String(b.dataset.pick === which));
    }
  }

  function fmt(p) {
    return p ? `${p[1].toFixed(5)}°, ${p[0].toFixed(5)}°` : "click the map";
  }

  function updatePoints() {
    $("start-text").textContent = fmt(state.start);
    $("goal-text").textContent = fmt(state.goal);
    $("plan-button").disabled = !(state.tile && state.start && state.goal) ||
      document.body.dataset.state === "planning";
  }

  function inside(p) {
    const b = state.bounds;
    return b && p[0] >= b.west && p[0] <= b.east && p[1] >= b.south && p[1] <= b.north;
  }

  function renderObservers() {
    const list = $("observer-list");
    list.innerHTML = "";
    state.observers.forEach((o, i) => {
      const item = document.createElement("li");
      item.append(`${o.lonlat[1].toFixed(4)}°, ${o.lonlat[0].toFixed(4)}° · eye `);
      const eye = document.createElement("input");
      eye.type = "number"; eye.step = "any"; eye.value = o.eye_m;
      eye.dataset.schema = "ObserverIn.eye_m";
      eye.setAttribute("aria-label", `observer ${i + 1} eye height, metres`);
      // a value out of the API's range is named and kept out of the observer (and its view)
      const valid = (input) => {
        if (input.checkValidity()) return true;
        say(`${input.getAttribute("aria-label")}: ${input.validationMessage}`, "error");
        return false;
      };
      eye.addEventListener("change", () => {
        if (!valid(eye)) return;
        o.eye_m = Number(eye.value) || 0;
        dropResult();
        updateViewsheds();
      });
      const range = document.createElement("input");
      range.type = "number"; range.step = "any"; range.placeholder = "∞";
      range.dataset.schema = "ObserverIn.range_m";
      range.dataset.scale = "0.001";  // typed in km, the API's metres
      range.value = o.range_m == null ? "" : o.range_m / 1000;
      range.setAttribute("aria-label", `observer ${i + 1} range, km (empty: unlimited)`);
      range.addEventListener("change", () => {
        if (!valid(range)) return;
        o.range_m = range.value === "" ? null : 1000 * Number(range.value);
        dropResult();
        updateViewsheds();
      });
      const remove = document.createElement("button");
      remove.type = "button"; remove.textContent = "×";
      remove.setAttribute("aria-label", `remove observer ${i + 1}`);
      remove.addEventListener("click", () => {
        dropResult();
        state.observers.splice(i, 1);
        renderObservers();
        draw();
      });
      item.append(eye, " m · range ", range, " km ", remove);
      list.appendChild(item);
      applyRanges(item);
    });
    updateViewsheds();
  }

  // -- no-go areas: polygons the route must not enter ----------------------------------

  // A corner of the area being drawn; a click on its first corner closes it.
  function addCorner(lonlat) {
    const [bx, by] = toScreen(lonlat[0], lonlat[1]);
    const near = state.drawing.findIndex((p) => {
      const [ax, ay] = toScreen(p[0], p[1]);
      return Math.hypot(ax - bx, ay - by) <= 10;
    });
    if (near === 0 && state.drawing.length >= 3) { closeArea(); return; }
    if (near >= 0) {
      say("That is on a corner already: click elsewhere, or the first corner to close.", "error");
      return;
    }
    state.drawing.push(lonlat);
    renderNoGo();
    draw();
    say(state.drawing.length < 3 ? "Click the next corner of the no-go area." :
      "Click more corners, or the first corner (or Close area) to finish.");
  }

  // Twice the signed area of a ring (lon scaled by cos(lat)), and whether two of its
  // edges cross: the fence refuses both a flat and a self-crossing polygon.
  function ringProblem(ring) {
    const k = Math.cos((ring[0][1] * Math.PI) / 180);
    const p = ring.map((c) => [c[0] * k, c[1]]);
    const n = p.length;
    let area = 0;
    for (let i = 0; i < n; i++) {
      const [a, b] = [p[i], p[(i + 1) % n]];
      area += a[0] * b[1] - b[0] * a[1];
    }
    const side = (a, b, c) => Math.sign((b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]));
    for (let i = 0; i < n; i++) {
      for (let j = i + 1; j < n; j++) {
        if (j === i + 1 || (i === 0 && j === n - 1)) continue;  // neighbours share a corner
        const [a, b, c, d] = [p[i], p[(i + 1) % n], p[j], p[(j + 1) % n]];
        if (side(a, b, c) * side(a, b, d) < 0 && side(c, d, a) * side(c, d, b) < 0) {
          return `its edges ${i + 1} and ${j + 1} cross`;
        }
      }
    }
    const span = Math.max(...p.map((q) => q[0])) - Math.min(...p.map((q) => q[0])) +
      Math.max(...p.map((q) => q[1])) - Math.min(...p.map((q) => q[1]));
    return Math.abs(area) <= 1e-6 * span * span ? "it encloses no area" : null;
  }

  function closeArea() {
    if (state.drawing.length < 3) { say("A no-go area needs three corners or more.", "error"); return; }
    const problem = ringProblem(state.drawing);
    if (problem) {
      say(`This no-go area cannot be used: ${problem}. Cancel it and draw it again.`, "error");
      return;
    }
    dropResult();
    state.noGo.push(state.drawing);
    state.drawing = [];
    renderNoGo();
    draw();
    say(`No-go area ${state.noGo.length} closed; the route will keep out of it.`);
  }

  function renderNoGo() {
    $("nogo-drawing").hidden = state.drawing.length === 0;
    $("nogo-count").textContent = `${state.drawing.length} corner${state.drawing.length === 1 ? "" : "s"}`;
    $("nogo-close").disabled = state.drawing.length < 3;
    const list = $("nogo-list");
    list.innerHTML = "";
    state.noGo.forEach((area, i) => {
      const item = document.createElement("li");
      item.append(`no-go area, ${area.length} corners `);
      const remove = document.createElement("button");
      remove.type = "button"; remove.textContent = "×";
      remove.setAttribute("aria-label", `remove no-go area ${i + 1}`);
      remove.addEventListener("click", () => {
        dropResult();
        state.noGo.splice(i, 1);
        renderNoGo();
        draw();
      });
      item.append(remove);
      list.appendChild(item);
    });
  }

  // The points or observers changed: the plan shown no longer answers them, so neither its
  // route, its result nor its upload may stay on offer.
  function dropResult() {
    if (!state.plan && !state.path) return;
    Object.assign(state, { path: null, pathWorld: null, exposedWorld: null, plan: null,
                           upload: null, altitude: null });
    $("altitude").hidden = true;
    $("result").hidden = true;
    $("vehicle-upload").hidden = true;
    $("hint-action").hidden = true;
    document.body.dataset.state = "idle";
    if (state.tile) setURL(state.tile.id, null);
  }

  function setPoint(lonlat) {
    if (!inside(lonlat)) { say("That point is off the tile.", "error"); return; }
    if (state.pick === "nogo") { addCorner(lonlat); return; }
    dropResult();
    if (state.pick === "observer") {
      state.observers.push({ lonlat, eye_m: 2, range_m: null });
      renderObservers();
      draw();
      say(`Observer ${state.observers.length} placed; click to add more, or set start or goal.`);
      return;
    }
    state[state.pick] = lonlat;
    if (state.pick === "start") setPick("goal");
    updatePoints();
    draw();
    say(state.start && state.goal ? "Ready: press Plan mission." : "Now click the goal.");
  }

  function numberIn(id) {
    const value = $(id).value.trim();
    return value === "" ? null : Number(value);
  }

  function isAircraft() {
    const p = state.profiles[$("profile").value];
    return Boolean(p && p.vehicle_class !== "rover");
  }

  // The advanced options typed, as the request's sections (empty fields: the defaults).
  // How many advanced options are set, in the folded section's summary: a value restored
  // from a link, or typed earlier, must not steer plans unseen.
  function countAdvanced() {
    const set = [...document.querySelectorAll("#advanced input")].filter((el) => el.value.trim() !== "").length +
      ($("method").value && $("method").value !== "auto" ? 1 : 0);
    $("advanced-count").textContent = set ? ` · ${set} set` : "";
    return set;
  }

  function advancedOptions() {
    const features = {};
    const mission = {};
    const put = (target, key, id) => { const v = numberIn(id); if (v != null) target[key] = v; };
    put(features, "feature_scale_m", "feature-scale");
    put(features, "min_height_m", "salience");
    if (isAircraft()) {  // the API refuses no aircraft option for rovers, but they mean nothing
      put(mission, "clearance_m", "clearance");
      put(mission, "max_climb_deg", "max-climb");
      put(mission, "max_descent_deg", "max-descent");
    }
    const out = {};
    if ($("method").value) out.method = $("method").value;
    if (Object.keys(features).length) out.features = features;
    if (Object.keys(mission).length) out.mission = mission;
    return out;
  }

  async function plan() {
    beforeClick = null;  // a double click during the plan must not undo what it plans
    if (!state.tile || !state.start || !state.goal) return;
    const invalid = [...document.querySelectorAll("#panel input[type=number]")].find(
      (input) => !input.disabled && !input.checkValidity());
    if (invalid) {
      const label = document.querySelector(`label[for="${invalid.id}"]`);
      const name = label ? label.textContent.trim().split("\n")[0] :
        invalid.getAttribute("aria-label") || invalid.id;
      const folded = invalid.closest("details");
      if (folded) folded.open = true;
      say(`${name}: ${invalid.validationMessage}`, "error");
      invalid.focus();
      return;
    }
    if (state.drawing.length) {  // half an area is not what the operator means: ask
      say("A no-go area is still being drawn: close it (or cancel it) before planning.", "error");
      $(state.drawing.length >= 3 ? "nogo-close" : "nogo-cancel").focus();
      return;
    }
    const token = state.loadToken;
    const tileId = state.tile.id;
    const body = {
      tile_id: tileId,
      start: state.start,
      goal: state.goal,
      // no buttons (the configuration did not load): left out, the service's default applies
      tactic: document.querySelector("input[name=tactic]:checked")?.value,
      profile: $("profile").value,
      // aircraft have no ground speed model: their select is disabled, length applies
      objective: $("objective").disabled ? "length" : $("objective").value,
      search: maxSlope() == null ? {} : { max_slope_deg: maxSlope() },
      observers: state.observers.map((o, i) => ({
        lon: o.lonlat[0], lat: o.lonlat[1], eye_m: o.eye_m, range_m: o.range_m,
        label: `observer ${i + 1}`,
      })),
      ...advancedOptions(),
    };
    if (state.noGo.length) body.no_go = state.noGo;
    document.body.dataset.state = "planning";
    $("hint-action").hidden = true;
    updatePoints();
    $("result").hidden = true;
    $("progress").hidden = false;
    state.path = null;
    state.pathWorld = null;
    state.exposedWorld = null;
    draw();
    say("Planning…");
    try {
      const response = await api("/v1/plans", {
        method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify(body),
      });
      const current = await response.json();
      if (token !== state.loadToken) return;  // another tile was chosen meanwhile
      setURL(tileId, current.id);
      await follow(current);
    } catch (e) {
      if (token !== state.loadToken) return;
      document.body.dataset.state = "failed";
      say("Planning failed: " + e.message, "error");
    }
    updatePoints();
  }

  // -- viewsheds: what each observer sees, shaded over the hillshade ---------------------

  function viewshedKey(o) {
    return [o.lonlat[0], o.lonlat[1], o.eye_m, o.range_m].join(",");
  }

  // Fetch the viewsheds not yet asked for (each once: an entry holds its request while it
  // runs, and a failure stays failed), then draw what has come.
  function updateViewsheds() {
    const token = state.loadToken;
    if ($("show-viewsheds").checked && state.tile) {
      for (const o of state.observers) {
        const key = viewshedKey(o);
        if (state.viewsheds.has(key)) continue;
        const params = new URLSearchParams({ lon: o.lonlat[0], lat: o.lonlat[1], eye_m: o.eye_m });
        if (o.range_m != null) params.set("range_m", o.range_m);
        const url = `/v1/tiles/${state.tile.id}/viewshed.png?${params}`;
        const pending = api(url)
          .then((response) => response.blob())
          .then(loadImage)
          .then((image) => {
            if (token === state.loadToken) state.viewsheds.set(key, tinted(image, [255, 140, 0, 70]));
          })
          .catch((e) => {
            if (token !== state.loadToken) return;
            state.viewsheds.set(key, { failed: true });
            say("Could not shade the observer's view: " + e.message, "error");
          })
          .finally(() => { if (token === state.loadToken) showViewsheds(); });
        state.viewsheds.set(key, { pending });
      }
    }
    showViewsheds();
  }

  function showViewsheds() {
    state.viewshedsShown = $("show-viewsheds").checked ?
      state.observers.filter((o) => (state.viewsheds.get(viewshedKey(o)) || {}).canvas).length : 0;
    draw();
  }

  // A grey mask (255: in sight) as a canvas tinted `rgba` where lit, clear elsewhere.
  function tinted(image, rgba) {
    const off = document.createElement("canvas");
    off.width = image.width;
    off.height = image.height;
    const c = off.getContext("2d", { willReadFrequently: true });
    c.drawImage(image, 0, 0);
    const src = c.getImageData(0, 0, image.width, image.height);
    const out = new ImageData(image.width, image.height);
    let lit = 0;
    for (let i = 0; i < src.data.length; i += 4) {
      if (src.data[i] < 128) continue;
      lit += 1;
      out.data.set(rgba, i);
    }
    c.clearRect(0, 0, image.width, image.height);
    c.putImageData(out, 0, 0);
    return { canvas: off, seen: lit / (image.width * image.height) };
  }

  // -- the slope layer: ground steeper than the limit, tinted over the hillshade --------

  function slopeLimit() {
    const p = state.profiles[$("profile").value];
    return maxSlope() ?? (p ? p.default_max_slope_deg : 90);
  }

  async function updateSteep() {
    if (!$("show-steep").checked || !state.slopeUrl) {
      draw();
      return;
    }
    const token = state.loadToken;
    if (!state.slope) {
      try {
        const image = await loadImage(await (await api(state.slopeUrl)).blob());
        if (token !== state.loadToken) return;
        const off = document.createElement("canvas");
        off.width = image.width;
        off.height = image.height;
        const c = off.getContext("2d", { willReadFrequently: true });
        c.drawImage(image, 0, 0);
        state.slope = c.getImageData(0, 0, image.width, image.height);
      } catch (e) {
        say("Could not load the slope layer: " + e.message, "error");
        return;
      }
    }
    const limit = slopeLimit();
    const src = state.slope;
    const out = new ImageData(src.width, src.height);
    let steep = 0, ground = 0;
    for (let i = 0; i < src.data.length; i += 4) {
      const degrees = src.data[i];
      if (degrees === 255) continue;  // no terrain
      ground += 1;
      if (degrees > limit) {
        steep += 1;
        out.data[i] = 230; out.data[i + 1] = 0; out.data[i + 2] = 160; out.data[i + 3] = 150;
      }
    }
    const canvasOut = document.createElement("canvas");
    canvasOut.width = src.width;
    canvasOut.height = src.height;
    canvasOut.getContext("2d").putImageData(out, 0, 0);
    state.steep = canvasOut;
    state.steepShare = ground ? steep / ground : 0;
    $("show-steep").title = `${(100 * state.steepShare).toFixed(1)} % of the tile is steeper than ${limit}°`;
    draw();
  }

  // The slope limit typed in, or null for the profile's default (out of range: the
  // API says so, naming the field).
  function maxSlope() {
    const text = $("max-slope").value.trim();
    return text === "" ? null : Number(text);
  }

  // A failed plan's way forward: no_path names the slope limit that connects the points.
  function offerHint(current) {
    const button = $("hint-action");
    const limit = current.error && current.error.connecting_slope_deg;
    button.hidden = limit == null;
    if (limit == null) return;
    button.textContent = `Plan again with a ${limit}° limit`;
    button.onclick = () => {
      $("max-slope").value = String(limit);
      updateSteep();
      plan();
    };
  }

  // Follow a plan until it ends, showing its progress, then its result or its error.
  async function follow(plan) {
    let current = plan;
    const tile = state.loadToken;
    while (current.status === "queued" || current.status === "running") {
      if (tile !== state.loadToken) return;  // another tile was chosen meanwhile
      showProgress(current);
      // answered at the plan's end, or after half a second with its progress
      current = await (await api(`/v1/plans/${current.id}?wait_s=0.5`)).json();
      if (tile !== state.loadToken) return;
    }
    if (tile !== state.loadToken) return;
    showProgress(current);
    state.plan = current;
    if (current.status === "done") {
      showResult(current);
      document.body.dataset.state = "done";
      say("Planned.", "ok");
    } else {
      document.body.dataset.state = "failed";
      const err = current.error || { code: "failed", detail: "" };
      say(`The plan failed: ${err.detail} (${err.code})`, "error");
    }
    offerHint(current);
  }

  // -- the URL keeps the tile and the plan: a reload or a shared link returns to them --

  function setURL(tileId, planId) {
    const params = new URLSearchParams();
    if (tileId) params.set("tile", tileId);
    if (planId) params.set("plan", planId);
    const query = params.toString();
    history.replaceState(null, "", location.pathname + (query ? "?" + query : ""));
  }

  // Show a stored plan of the selected tile: its points, options and result (or follow it).
  async function restorePlan(planId) {
    let current;
    try {
      current = await (await api(`/v1/plans/${encodeURIComponent(planId)}`)).json();
    } catch (e) {
      say(`Plan ${planId} is not available: ${e.message}`, "error");
      return;
    }
    const request = current.request;
    if (!state.tile || request.tile_id !== state.tile.id) {
      say(`Plan ${planId} was made on another tile.`, "error");
      return;
    }
    if (request.coordinates === "lonlat") {  // other frames: the path alone is shown
      state.start = request.start;
      state.goal = request.goal;
      state.observers = (request.observers || []).map((o) => (
        { lonlat: [o.lon, o.lat], eye_m: o.eye_m, range_m: o.range_m ?? null }));
      renderObservers();
    }
    const tactic = document.querySelector(`input[name=tactic][value="${request.tactic}"]`);
    if (tactic) tactic.checked = true;
    if (request.profile && state.profiles[request.profile]) {
      $("profile").value = request.profile;
      syncObjective();
      if (!$("objective").disabled) $("objective").value = request.objective;
    }
    const slope = request.search && request.search.max_slope_deg;
    $("max-slope").value = slope == null ? "" : String(slope);
    if (request.coordinates === "lonlat") state.noGo = (request.no_go || []).map((r) => r.slice());
    renderNoGo();
    const shown = (v) => (v == null ? "" : String(v));
    if (request.method) $("method").value = request.method;
    const features = request.features || {};
    $("feature-scale").value = shown(features.feature_scale_m);
    $("salience").value = shown(features.min_height_m);
    const mission = request.mission || {};
    $("clearance").value = shown(mission.clearance_m);
    $("max-climb").value = shown(mission.max_climb_deg);
    $("max-descent").value = shown(mission.max_descent_deg);
    if (countAdvanced()) $("advanced").open = true;
    updateSteep();
    setURL(state.tile.id, current.id);
    document.body.dataset.state = "planning";
    $("progress").hidden = false;
    updatePoints();
    try {
      await follow(current);
    } catch (e) {
      document.body.dataset.state = "failed";
      say("Could not follow the plan: " + e.message, "error");
    }
    updatePoints();
  }

  function showProgress(plan) {
    const stages = plan.progress.stages;
    const list = $("stages");
    list.innerHTML = "";
    let done = 0;
    for (const s of stages) {
      const li = document.createElement("li");
      li.className = s.state;
      let text = STAGE_NAMES[s.name] || s.name;
      if (s.state === "running") text += ` ${(100 * s.fraction).toFixed(0)} %` + (s.detail ? ` · ${s.detail}` : "");
      else if (s.state === "cached") text += " (cached)";
      else if (s.seconds != null && s.state === "done") text += ` · ${s.seconds.toFixed(1)} s`;
      li.textContent = text;
      list.appendChild(li);
      if (s.state === "done" || s.state === "cached") done += 1;
      else if (s.state === "running") done += s.fraction;
    }
    const fraction = plan.status === "done" ? 1 : done / Math.max(1, stages.length);
    $("progress-bar").style.width = `${(100 * fraction).toFixed(1)}%`;
    if (plan.status === "queued") say("Queued…");
  }

  function row(table, label, value, cls) {
    const tr = document.createElement("tr");
    if (cls) tr.className = cls;
    const th = document.createElement("th");
    th.textContent = label;
    const td = document.createElement("td");
    td.textContent = value;
    tr.append(th, td);
    table.appendChild(tr);
  }

  function zoomTo(coords) {
    // frame the route with a wide margin, never closer than a quarter of the tile
    const rect = canvas.getBoundingClientRect();
    const uv = coords.map((c) => toWorld(c[0], c[1]));
    const us = uv.map((p) => p[0]);
    const vs = uv.map((p) => p[1]);
    const tileW = (state.bounds.east - state.bounds.west) * state.k;
    const tileH = state.bounds.north - state.bounds.south;
    const w = Math.max(1.6 * (Math.max(...us) - Math.min(...us)), 0.25 * tileW);
    const h = Math.max(1.6 * (Math.max(...vs) - Math.min(...vs)), 0.25 * tileH);
    const scale = Math.min(rect.width / w, rect.height / h);
    const cu = (Math.max(...us) + Math.min(...us)) / 2;
    const cv = (Math.max(...vs) + Math.min(...vs)) / 2;
    state.view = { scale, ox: rect.width / 2 - cu * scale, oy: rect.height / 2 - cv * scale };
  }

  function buildExposed(coords, exposure) {
    // the stretches an observer sees, as (from, to) metres of plan length along the path
    const routes = exposure && (Object.keys(exposure.given).length ? exposure.given : exposure.random);
    const stretches = (routes && routes.path && routes.path.stretches_m) || [];
    state.exposedStretches = stretches;
    if (!stretches.length) { state.exposedWorld = null; return; }
    const along = alongOf(coords);
    const path = new Path2D();
    for (const [a, b] of stretches) {
      let drawing = false;
      coords.forEach((c, i) => {
        if (along[i] < a || along[i] > b) { drawing = false; return; }
        const [u, v] = toWorld(c[0], c[1]);
        if (drawing) path.lineTo(u, v); else path.moveTo(u, v);
        drawing = true;
      });
    }
    state.exposedWorld = path;
  }

  function showResult(plan) {
    const result = plan.result;
    buildPath(result.path.geometry.coordinates);
    buildExposed(result.path.geometry.coordinates, result.exposure);
    zoomTo(result.path.geometry.coordinates);
    draw();
    const r = result.report;
    const tactic = state.tactics[plan.request.tactic] ||
      { label: plan.request.tactic, avoids: "lines avoided", seeks: "lines sought" };
    const avoided = tactic.avoids;
    const sought = tactic.seeks;
    const m = (v) => (v == null ? "n/a" : `${Math.round(v).toLocaleString()} m`);
    const table = $("report");
    table.innerHTML = "";
    row(table, "tactic", `${tactic.label} (${tactic.seeks})`);
    const why = result.fallback_reason || "";
    row(table, "method", result.method + (why.startsWith("observers given") ? " (observers given)" : why ? " (descent trapped)" : ""));
    row(table, "length", `${(r.length_m / 1000).toFixed(2)} km`);
    row(table, "climb / descent", `${m(r.elevation_gain_m)} / ${m(r.elevation_loss_m)}`);
    row(table, "steepest", `${r.max_slope_deg.toFixed(1)}°`);
    if (r.travel_time_s != null) {
      row(table, `drive (by ${result.objective})`, `${duration(r.travel_time_s)} · ${Math.round(r.energy_wh).toLocaleString()} Wh`);
    }
    row(table, `TPI at ${m(r.relief_radius_m)}`, `${r.mean_relative_height_m >= 0 ? "+" : ""}${r.mean_relative_height_m.toFixed(0)} m`);
    const pct = (v) => (v == null ? "n/a" : `${(100 * v).toFixed(0)} %`);
    const straight = result.baselines.straight || {};
    if (r.exposure_seen_share != null) {
      const n = result.exposure ? result.exposure.random_observers.count : "";
      row(table, `seen by ${n} random observers`, `${pct(r.exposure_seen_share)} of length (straight ${pct(straight.exposure_seen_share)})`);
    }
    if (r.observers_seen_share != null) {
      row(table, "seen by the given observers", `${pct(r.observers_seen_share)} of length (straight ${pct(straight.observers_seen_share)})`);
    }
    row(table, `to ${avoided} (min / mean)`, `${m(r.min_obstacle_distance_m)} / ${m(r.mean_obstacle_distance_m)} (planner's field)`);
    row(table, `near ${sought}`, r.share_near_preferred == null ? `no ${sought}` : `${(100 * r.share_near_preferred).toFixed(0)} % of length`);
    const timed = r.travel_time_s != null;
    row(table, "compared with", "length · rel. height" + (timed ? " · drive" : ""), "sep");
    for (const [name, b] of Object.entries(result.baselines)) {
      const drive = timed && b.travel_time_s != null ? ` · ${duration(b.travel_time_s)}` : "";
      row(table, name, `${(b.length_m / 1000).toFixed(2)} km · ${b.mean_relative_height_m >= 0 ? "+" : ""}${b.mean_relative_height_m.toFixed(0)} m${drive}`);
    }
    if (result.mission) {
      row(table, "mission", `${result.mission.profile}, ${result.mission.items} items, frame ${result.mission.frame}`, "sep");
    } else if (result.mission_error) {
      row(table, "mission", `none: ${result.mission_error.detail}`, "sep");
    }
    const downloads = $("downloads");
    downloads.innerHTML = "";
    const files = [];
    if (result.mission) {
      files.push(["QGC .waypoints", result.mission.downloads.waypoints, `plan-${plan.id}.waypoints`]);
      files.push(["QGC .plan", result.mission.downloads.plan, `plan-${plan.id}.plan`]);
      files.push(["mission GeoJSON", result.mission.downloads.geojson, `plan-${plan.id}.geojson`]);
    }
    files.push(["path GeoJSON", plan.links.path, `path-${plan.id}.geojson`]);
    files.push(["preview PNG", `/v1/plans/${plan.id}/preview.png`, `plan-${plan.id}-preview.png`]);
    for (const [label, url, filename] of files) {
      const button = document.createElement("button");
      button.type = "button";
      button.textContent = label;
      button.dataset.download = filename;
      button.addEventListener("click", () => download(url, filename, button));
      downloads.appendChild(button);
    }
    offerVehicles(plan);
    $("standing-save").disabled = false;
    $("result").hidden = false;
    showAltitude(plan);
  }

  // -- the profile along the route: terrain, and the altitude an aircraft flies ----------

  // Metres east and north of (lon, lat) to point c = [lon, lat, ...]: a local
  // equirectangular map, good to well under 1 % over the few km between path points.
  function metresFrom(lon, lat, c) {
    const k = Math.cos((lat * Math.PI) / 180);
    return [(c[0] - lon) * k * 111320, (c[1] - lat) * 110540];
  }

  // Plan length along `coords` ([lon, lat, ...] each), metres, (N,): how the exposed
  // stretches and the altitude profile place things along the route.
  function alongOf(coords) {
    const along = [0];
    for (let i = 1; i < coords.length; i++) {
      const [dx, dy] = metresFrom(coords[i - 1][0], coords[i - 1][1], coords[i]);
      along.push(along[i - 1] + Math.hypot(dx, dy));
    }
    return along;
  }

  // Plan length along `coords` at the point of the route nearest (lon, lat), metres, and
  // that segment: the projection onto the nearest segment from segment `from` on, so
  // waypoints between vertices keep their place and, taken in flight order, a route
  // that comes back near itself does not send a waypoint back to its first pass.
  function alongAt(coords, along, lon, lat, from) {
    const xy = (c) => metresFrom(lon, lat, c);
    let best = 0, bestD = Infinity, segment = from;
    for (let i = Math.max(from, 1); i < coords.length; i++) {
      const [ax, ay] = xy(coords[i - 1]);
      const [bx, by] = xy(coords[i]);
      const dx = bx - ax, dy = by - ay;
      const len2 = dx * dx + dy * dy;
      const t = len2 > 0 ? Math.min(Math.max(-(ax * dx + ay * dy) / len2, 0), 1) : 0;
      const d = (ax + t * dx) ** 2 + (ay + t * dy) ** 2;
      if (d < bestD) { bestD = d; best = along[i - 1] + t * (along[i] - along[i - 1]); segment = i; }
    }
    return [best, segment];
  }

  function nearestIndex(coords, lon, lat) {
    let best = 0, bestD = Infinity;
    coords.forEach((c, i) => {
      const d = Math.hypot(...metresFrom(lon, lat, c));
      if (d < bestD) { bestD = d; best = i; }
    });
    return best;
  }

  // The flown altitude over each path point, in the path's datum, from the missions' own
  // waypoints (each part's altitudes are above its home, or above the geoid): null for
  // ground vehicles and for the terrain frame (that follows the autopilot's terrain data).
  async function flownAltitude(plan, coords, along) {
    const result = plan.result;
    const parts = result.missions && result.missions.length ? result.missions :
      (result.mission ? [result.mission] : []);
    const p = state.profiles[plan.request.profile];
    if (!parts.length || !p || p.vehicle_class === "rover") return null;
    const at = [];  // [along_m, altitude_m] of every waypoint, in flight order
    let from = 1;  // the segment the last waypoint lay on: the next is not before it
    for (const part of parts) {
      if (part.frame === "GLOBAL_TERRAIN_ALT") return null;
      const doc = await (await api(part.downloads.geojson)).json();
      const ground = coords[nearestIndex(coords, part.home_lon_deg, part.home_lat_deg)][2];
      const offset = part.frame === "GLOBAL_RELATIVE_ALT" ? ground :
        ground - (part.home_alt_amsl_m == null ? ground : part.home_alt_amsl_m);
      for (const f of doc.features) {
        const p = f.properties;  // ArduPilot's home item is where the vehicle is, not flown to
        if (f.geometry.type !== "Point" || p.command !== "NAV_WAYPOINT" || p.role === "home") continue;
        const [lon, lat, alt] = f.geometry.coordinates;
        const [d, segment] = alongAt(coords, along, lon, lat, from);
        from = segment;
        at.push([d, alt + offset]);
      }
    }
    if (at.length < 2) return null;
    at.sort((a, b) => a[0] - b[0]);
    let j = 0;
    return along.map((d) => {  // linear between the waypoints on either side
      while (j < at.length - 2 && at[j + 1][0] < d) j++;
      const [d0, a0] = at[j];
      const [d1, a1] = at[j + 1];
      const t = d1 > d0 ? Math.min(Math.max((d - d0) / (d1 - d0), 0), 1) : 0;
      return a0 + t * (a1 - a0);
    });
  }

  // The terrain along the route at once, then (aircraft) the altitude flown over it.
  async function showAltitude(plan) {
    const coords = plan.result.path.geometry.coordinates;
    const along = alongOf(coords);
    const terrain = coords.map((c) => c[2]);
    // final: the flown line is drawn, or known to be absent (ground vehicle, terrain frame)
    state.altitude = { along_m: along, terrain_m: terrain, flown_m: null, final: false };
    drawAltitude(along, terrain, null, "terrain height along the route");
    let flown = null;
    try {
      flown = await flownAltitude(plan, coords, along);
    } catch (e) {
      if (state.plan === plan) {
        $("altitude-legend").textContent = `terrain height along the route (the flown altitude is unavailable: ${e.message})`;
        state.altitude.final = true;
      }
      return;
    }
    if (state.plan !== plan) return;  // another plan since
    if (!flown) { state.altitude.final = true; return; }  // nothing flown over the ground
    state.altitude = { along_m: along, terrain_m: terrain, flown_m: flown, final: true };
    const clear = flown.reduce((low, f, i) => Math.min(low, f - terrain[i]), Infinity);
    drawAltitude(along, terrain, flown,
      `terrain (brown) and the altitude flown (teal); lowest height above the path's ground ` +
      `${Math.round(clear)} m`);
  }

  function drawAltitude(along, terrain, flown, legend) {
    $("altitude").hidden = false;
    $("altitude-legend").textContent = legend;
    const chart = $("altitude-chart");
    const dpr = window.devicePixelRatio || 1;
    const w = chart.clientWidth || 300, h = chart.clientHeight || 150;
    chart.width = Math.round(w * dpr);
    chart.height = Math.round(h * dpr);
    const g = chart.getContext("2d");
    g.setTransform(dpr, 0, 0, dpr, 0, 0);
    g.clearRect(0, 0, w, h);
    let lo = Infinity, hi = -Infinity;  // a loop: spreading a long path overflows the stack
    for (const z of flown ? terrain.concat(flown) : terrain) { lo = Math.min(lo, z); hi = Math.max(hi, z); }
    const span = Math.max(hi - lo, 1);
    const total = Math.max(along.at(-1), 1);
    const left = 40, bottom = 18, top = 6, right = 6;
    const x = (d) => left + (d / total) * (w - left - right);
    const y = (z) => top + (1 - (z - lo) / span) * (h - top - bottom);
    g.beginPath();
    g.moveTo(x(0), h - bottom);
    along.forEach((d, i) => g.lineTo(x(d), y(terrain[i])));
    g.lineTo(x(along.at(-1)), h - bottom);
    g.closePath();
    g.fillStyle = "#c9b89a";
    g.fill();
    if (flown) {
      g.beginPath();
      along.forEach((d, i) => (i ? g.lineTo(x(d), y(flown[i])) : g.moveTo(x(d), y(flown[i]))));
      g.strokeStyle = "#00838f";
      g.lineWidth = 1.8;
      g.stroke();
    }
    g.fillStyle = "#394150";
    g.font = "10px system-ui, sans-serif";
    g.fillText(`${Math.round(hi)} m`, 2, top + 8);
    g.fillText(`${Math.round(lo)} m`, 2, h - bottom);
    g.fillText(`${(along.at(-1) / 1000).toFixed(1)} km`, w - 40, h - 4);
    g.fillText("0", left, h - 4);
  }

  // -- standing missions: saved routes the re-plan job keeps up with new terrain --------

  let listToken = 0;
  let revisionToken = 0;

  async function saveStanding() {
    const plan = state.plan;
    if (!plan || plan.status !== "done") return;
    const request = plan.request;
    if (request.coordinates !== "lonlat") {
      say("Only a plan made in lon/lat can be a standing mission.", "error");
      return;
    }
    // the fields a standing mission takes, as the API's document lists them
    if (!state.schemas || !state.schemas.StandingCreate) {
      say("The API's document did not load, so the page cannot tell what a standing mission keeps.", "error");
      return;
    }
    const fields = Object.keys(state.schemas.StandingCreate.properties);
    const body = {};
    for (const key of fields) if (key in request) body[key] = request[key];
    // what the plan asked that a standing mission cannot keep: refuse rather than save less
    const lost = Object.keys(request).filter((key) => !fields.includes(key) &&
      key !== "coordinates" && JSON.stringify(request[key]) !== JSON.stringify(defaultOf(key)));
    if (lost.length) {
      say(`A standing mission cannot keep this plan's ${lost.join(", ")}: not saved.`, "error");
      return;
    }
    body.name = $("standing-name").value.trim() || `route ${plan.id.slice(0, 8)}`;
    const button = $("standing-save");
    button.disabled = true;  // one click, one mission
    try {
      const response = await api("/v1/standing-missions", {
        method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify(body),
      });
      const saved = await response.json();
      say(`Saved as the standing mission "${saved.name}".`, "ok");
      await listStanding(saved.id);
    } catch (e) {
      say("Could not save the standing mission: " + e.message, "error");
    } finally {
      button.disabled = false;
    }
  }

  // The API's default of a plan request's field (its OpenAPI document), undefined if none.
  function defaultOf(key) {
    const field = state.schemas.PlanCreate.properties[key] || {};
    if ("default" in field) return field.default;
    const ref = field.$ref || ((field.allOf || [])[0] || {}).$ref;
    if (!ref) return undefined;
    // a section: its fields' defaults (what the stored request holds when none were given)
    const schema = state.schemas[ref.split("/").pop()];
    return Object.fromEntries(Object.entries(schema.properties || {})
      .map(([k, v]) => [k, "default" in v ? v.default : null]));
  }

  async function listStanding(open) {
    const token = ++listToken;  // an older answer arriving late must not replace a newer
    let body;
    try {
      body = await (await api("/v1/standing-missions")).json();
      if (token !== listToken) return;
    } catch (e) {
      if (token !== listToken) return;
      $("standing-list").textContent = e.status === 401 ? "Enter your operator token." :
        "Could not list them: " + e.message;
      return;
    }
    const list = $("standing-list");
    list.innerHTML = "";
    if (!body.items.length) list.textContent = "none yet";
    for (const m of body.items) {
      const item = document.createElement("li");
      item.dataset.mission = m.id;
      const status = m.pending_revision != null ? `revision ${m.pending_revision} planning` :
        m.latest_revision != null ? `revision ${m.latest_revision} done` : "no done revision";
      const title = document.createElement("div");
      title.textContent = `${m.name} · ${m.revisions} revision${m.revisions === 1 ? "" : "s"} · ${status}`;
      const revisions = document.createElement("div");
      revisions.className = "revisions";
      const more = document.createElement("button");
      more.type = "button";
      more.textContent = "revisions";
      more.setAttribute("aria-label", `revisions of ${m.name}`);
      more.addEventListener("click", () => showRevisions(m, revisions));
      item.append(title, more, revisions);
      list.appendChild(item);
      if (m.id === open) showRevisions(m, revisions);
    }
  }

  async function showRevisions(mission, box) {
    let body;
    try {
      body = await (await api(`/v1/standing-missions/${encodeURIComponent(mission.id)}/revisions`)).json();
    } catch (e) {
      box.textContent = "Could not read its revisions: " + e.message;
      return;
    }
    box.innerHTML = "";
    for (const r of body.items) {
      const button = document.createElement("button");
      button.type = "button";
      const change = r.change ? (r.change.changed ? " · moved" : " · unchanged") : "";
      button.textContent = `${r.revision}: ${r.status} (${r.reason})${change}`;
      button.dataset.revision = String(r.revision);
      button.setAttribute("aria-label", `show revision ${r.revision} of ${mission.name}`);
      button.disabled = r.status !== "done";
      button.addEventListener("click", () => showRevision(mission, r, body.items));
      box.appendChild(button);
    }
  }

  async function pathOf(url) {
    const doc = await (await api(url)).json();
    const feature = doc.type !== "FeatureCollection" ? doc :
      doc.features.find((f) => (f.properties || {}).role === "path") || doc.features[0];
    return feature.geometry.coordinates;
  }

  // Draw a revision's path and, when it re-planned an older one, that one's path dashed.
  async function showRevision(mission, revision, all) {
    const token = ++revisionToken;  // the last revision asked for wins
    const base = revision.base_revision != null ?
      all.find((r) => r.revision === revision.base_revision) : null;
    if (!state.tile || state.tile.id !== revision.tile_id) {  // drawn on its own tile
      // the re-plan job may have brought that tile since the list was read
      if (!state.tiles.some((t) => t.id === revision.tile_id)) await loadTiles();
      if (token !== revisionToken) return;
      if (!state.tiles.some((t) => t.id === revision.tile_id)) {
        say(`Revision ${revision.revision} was planned on tile ${revision.tile_id}, which is not on this server any more.`, "error");
        return;
      }
      $("tile-select").value = revision.tile_id;
      say(`Revision ${revision.revision} was planned on tile ${revision.tile_id}: showing it there.`);
      await selectTile(revision.tile_id);
      if (token !== revisionToken || !state.bounds) return;
    }
    const loaded = state.loadToken;
    try {
      const coords = await pathOf(revision.links.path);
      const oldCoords = base && base.links.path ? await pathOf(base.links.path) : null;
      if (token !== revisionToken || loaded !== state.loadToken) return;  // asked again since
      state.revision = { new: worldPath(coords), old: oldCoords ? worldPath(oldCoords) : null,
                         mission: mission.id, number: revision.revision,
                         points: coords.length, oldPoints: oldCoords ? oldCoords.length : 0 };
      $("legend-old").hidden = !oldCoords;
      zoomTo(oldCoords ? coords.concat(oldCoords) : coords);
      draw();
    } catch (e) {
      say("Could not show the revision: " + e.message, "error");
      return;
    }
    $("revision-view").hidden = false;
    $("revision-title").textContent = `${mission.name}, revision ${revision.revision}` +
      (base ? ` against ${base.revision}` : "");
    const table = $("revision-report");
    table.innerHTML = "";
    row(table, "status", `${revision.status} (${revision.reason}) on tile ${revision.tile_id}`);
    const c = revision.change;
    if (c) {
      const m = (v) => `${Math.round(v).toLocaleString()} m`;
      row(table, "path moved", c.changed ? "yes" : `no (within ${m(c.tolerance_m)})`);
      row(table, "largest / mean distance", `${m(c.max_distance_m)} / ${m(c.mean_distance_m)}`);
      const len = c.length_m || {};
      if (len.old != null) row(table, "length old → new", `${(len.old / 1000).toFixed(2)} → ${(len.new / 1000).toFixed(2)} km`);
      if (c.method) row(table, "method old → new", `${c.method.old} → ${c.method.new}`);
    } else {
      row(table, "change", "first revision");
    }
  }

  // -- from plan to vehicle: upload the mission and show what the vehicle read back -----

  function offerVehicles(plan) {
    const mission = plan.result && plan.result.mission;
    const fit = mission ? state.vehicles.filter((v) => v.profile === mission.profile) : [];
    $("vehicle-upload").hidden = fit.length === 0;
    $("upload-result").innerHTML = "";
    const select = $("vehicle-select");
    select.innerHTML = "";
    for (const v of fit) {
      const o = document.createElement("option");
      o.value = v.name;
      o.textContent = v.description ? `${v.name} (${v.description})` : v.name;
      select.appendChild(o);
    }
  }

  async function uploadToVehicle() {
    const name = $("vehicle-select").value;
    if (!name || !state.plan) return;
    const button = $("upload-button");
    button.disabled = true;
    const table = $("upload-result");
    table.innerHTML = "";
    say(`Uploading to ${name} and reading it back…`);
    try {
      const response = await api(`/v1/vehicles/${encodeURIComponent(name)}/mission`, {
        method: "POST", headers: { "Content-Type": "application/json" },
        body: JSON.stringify({ plan_id: state.plan.id }),
      });
      const report = await response.json();
      state.upload = report;
      row(table, "uploaded", report.summary, "sep");
      row(table, "#", "command · lat, lon · alt · read back", "sep");
      for (const item of report.read_back) {
        const num = (v, digits) => (v == null ? "–" : v.toFixed(digits));
        const where = item.lat_deg || item.lon_deg ?
          `${num(item.lat_deg, 6)}, ${num(item.lon_deg, 6)} · ${num(item.alt_m, 1)} m` : "";
        row(table, String(item.seq),
            `${item.command} · ${where} · ${item.as_sent ? "✓ as sent" : "the vehicle's own home"}`);
      }
      say(`${name} holds the mission: ${report.items} items read back.`, "ok");
    } catch (e) {
      say(`Upload to ${name} failed: ${e.message}`, "error");
    } finally {
      button.disabled = false;
    }
  }

  async function download(url, filename, button) {
    // fetch with the token, then save the blob: a plain link could not carry the header
    const label = button.textContent;
    button.disabled = true;
    button.textContent = label + " …";
    try {
      const blob = await (await api(url)).blob();
      const a = document.createElement("a");
      a.href = URL.createObjectURL(blob);
      a.download = filename;
      document.body.appendChild(a);
      a.click();
      a.remove();
      setTimeout(() => URL.revokeObjectURL(a.href), 30000);
    } catch (e) {
      say(`Download failed: ${e.message}`, "error");
    } finally {
      button.disabled = false;
      button.textContent = label;
    }
  }

  // -- events -------------------------------------------------------------------------

  let drag = null;
  // What a press at canvas position (x, y) grabs: an observer, the start or the goal
  // within 10 px (the topmost drawn: observers), else null (the press pans the map).
  function grabbed(x, y) {
    if (!state.bounds || document.body.dataset.state === "planning") return null;
    const near = (lonlat) => {
      if (!lonlat) return false;
      const [sx, sy] = toScreen(lonlat[0], lonlat[1]);
      return Math.hypot(sx - x, sy - y) <= 10;
    };
    for (let i = state.observers.length - 1; i >= 0; i--) {
      if (near(state.observers[i].lonlat)) return { kind: "observer", index: i };
    }
    if (near(state.goal)) return { kind: "goal" };
    if (near(state.start)) return { kind: "start" };
    return null;
  }

  canvas.addEventListener("pointerdown", (e) => {
    const rect = canvas.getBoundingClientRect();
    drag = { x: e.clientX, y: e.clientY, ox: state.view.ox, oy: state.view.oy, moved: false,
             grab: grabbed(e.clientX - rect.left, e.clientY - rect.top) };
    canvas.setPointerCapture(e.pointerId);
  });

  // Move what is held to the pointer (never off the tile).
  function moveGrabbed(grab, lonlat) {
    if (!inside(lonlat)) return;
    if (grab.kind === "observer") {
      state.observers[grab.index] = Object.assign({}, state.observers[grab.index], { lonlat });
    } else {
      state[grab.kind] = lonlat;
    }
    draw();
  }
  canvas.addEventListener("pointermove", (e) => {
    const rect = canvas.getBoundingClientRect();
    if (state.bounds) {
      const p = fromScreen(e.clientX - rect.left, e.clientY - rect.top);
      $("cursor").textContent = inside(p) ? fmt(p) : "";
    }
    if (!drag) return;
    const dx = e.clientX - drag.x;
    const dy = e.clientY - drag.y;
    if (Math.hypot(dx, dy) > 4) drag.moved = true;
    if (drag.moved && drag.grab) {
      dropResult();
      moveGrabbed(drag.grab, fromScreen(e.clientX - rect.left, e.clientY - rect.top));
    } else if (drag.moved) {
      canvas.classList.add("dragging");
      state.view.ox = drag.ox + dx;
      state.view.oy = drag.oy + dy;
      draw();
    }
  });
  let lastWasClick = false;  // the last press ended where it began (not a drag)
  canvas.addEventListener("pointerup", () => {
    lastWasClick = Boolean(drag && !drag.moved);
    if (drag && drag.moved && drag.grab) {
      if (drag.grab.kind === "observer") renderObservers();  // its list and its viewshed
      updatePoints();
      say(`Moved the ${drag.grab.kind === "observer" ? `observer ${drag.grab.index + 1}` : drag.grab.kind}.`);
    }
    drag = null;
    canvas.classList.remove("dragging");
  });
  // A click places a point; a double click fits the view and places nothing: the first
  // of its clicks (detail 1) placed one, which the dblclick puts back, and the second
  // (detail 2) is ignored, whatever the system's double-click speed.
  let beforeClick = null;
  canvas.addEventListener("click", (e) => {
    if (e.detail !== 1) return;  // the second click of a double (or third of a triple)
    beforeClick = null;
    if (!lastWasClick || !state.bounds || document.body.dataset.state === "planning") return;
    beforeClick = { start: state.start, goal: state.goal, observers: state.observers.slice(),
                    noGo: state.noGo.slice(), drawing: state.drawing.slice(),
                    altitude: state.altitude,
                    pick: state.pick, path: state.path, pathWorld: state.pathWorld,
                    exposedWorld: state.exposedWorld, tile: state.tile, plan: state.plan,
                    upload: state.upload, dataState: document.body.dataset.state,
                    resultHidden: $("result").hidden,
                    vehicleHidden: $("vehicle-upload").hidden,
                    hintHidden: $("hint-action").hidden };
    const rect = canvas.getBoundingClientRect();
    setPoint(fromScreen(e.clientX - rect.left, e.clientY - rect.top));
  });
  function undoFirstClick() {
    const before = beforeClick;
    beforeClick = null;
    // nothing to put back, another tile since, or a plan under way for what was placed
    if (!before || before.tile !== state.tile || document.body.dataset.state === "planning") return;
    Object.assign(state, { start: before.start, goal: before.goal, observers: before.observers,
      noGo: before.noGo, drawing: before.drawing, altitude: before.altitude,
      path: before.path, pathWorld: before.pathWorld, exposedWorld: before.exposedWorld,
      plan: before.plan, upload: before.upload });
    $("result").hidden = before.resultHidden;
    $("vehicle-upload").hidden = before.vehicleHidden;
    $("hint-action").hidden = before.hintHidden;
    document.body.dataset.state = before.dataState;
    setURL(state.tile && state.tile.id, state.plan && state.plan.id);
    setPick(before.pick);
    renderObservers();
    renderNoGo();
    updatePoints();
    say("");
  }
  canvas.addEventListener("wheel", (e) => {
    if (!state.bounds) return;
    e.preventDefault();
    const rect = canvas.getBoundingClientRect();
    const x = e.clientX - rect.left;
    const y = e.clientY - rect.top;
    const factor = Math.exp(-e.deltaY * 0.0015);
    state.view.ox = x - (x - state.view.ox) * factor;
    state.view.oy = y - (y - state.view.oy) * factor;
    state.view.scale *= factor;
    draw();
  }, { passive: false });
  canvas.addEventListener("dblclick", () => { undoFirstClick(); fit(); });
  // The keyboard's way to place points: a cross moved by the arrow keys (10 px, Shift 50),
  // Enter or Space places what the pick buttons choose, Escape drops a no-go area being
  // drawn, + and - zoom about the cross.
  function centreCross() {
    const b = state.bounds;
    if (b && !state.kbd) state.kbd = [(b.west + b.east) / 2, (b.south + b.north) / 2];
  }
  canvas.addEventListener("keydown", (e) => {
    if (!state.bounds || e.ctrlKey || e.metaKey || e.altKey) return;  // the browser's own keys
    const b = state.bounds;
    centreCross();
    const step = e.shiftKey ? 50 : 10;
    const moves = { ArrowLeft: [-step, 0], ArrowRight: [step, 0], ArrowUp: [0, -step],
                    ArrowDown: [0, step] };
    const [x, y] = toScreen(state.kbd[0], state.kbd[1]);
    if (moves[e.key]) {
      const p = fromScreen(x + moves[e.key][0], y + moves[e.key][1]);
      state.kbd = [Math.min(Math.max(p[0], b.west), b.east), Math.min(Math.max(p[1], b.south), b.north)];
      $("cursor").textContent = fmt(state.kbd);
      $("map-announce").textContent = `cross at ${fmt(state.kbd)}`;
    } else if (e.key === "Enter" || e.key === " ") {
      e.preventDefault();
      // a held key places one point, not one per repeat
      if (e.repeat || document.body.dataset.state === "planning") return;
      beforeClick = null;
      setPoint(state.kbd.slice());
    } else if (e.key === "Escape" && state.drawing.length) {
      state.drawing = [];
      renderNoGo();
      say("No-go area dropped.");
    } else if (e.key === "+" || e.key === "-") {
      const factor = e.key === "+" ? 1.25 : 0.8;
      state.view.ox = x - (x - state.view.ox) * factor;
      state.view.oy = y - (y - state.view.oy) * factor;
      state.view.scale *= factor;
    } else {
      return;
    }
    e.preventDefault();
    draw();
  });
  canvas.addEventListener("focus", () => { centreCross(); draw(); });
  canvas.addEventListener("blur", draw);
  window.addEventListener("resize", () => { resize(); });

  for (const b of document.querySelectorAll("button.pick")) {
    b.addEventListener("click", () => setPick(b.dataset.pick));
  }
  $("tile-select").addEventListener("change", (e) => selectTile(e.target.value));
  $("tile-file").addEventListener("change", (e) => {
    const file = e.target.files[0];
    if (file) uploadTile(file);
    e.target.value = "";
  });
  $("plan-button").addEventListener("click", plan);
  $("upload-button").addEventListener("click", uploadToVehicle);
  $("show-steep").addEventListener("change", updateSteep);
  $("show-viewsheds").addEventListener("change", updateViewsheds);
  $("max-slope").addEventListener("input", updateSteep);
  $("profile").addEventListener("change", updateSteep);
  $("tile-name-save").addEventListener("click", renameTile);
  $("nogo-close").addEventListener("click", closeArea);
  $("advanced").addEventListener("input", countAdvanced);
  $("advanced").addEventListener("change", countAdvanced);
  $("nogo-cancel").addEventListener("click", () => {
    state.drawing = [];
    renderNoGo();
    draw();
  });
  $("standing-save").addEventListener("click", saveStanding);
  $("standing-refresh").addEventListener("click", () => listStanding());
  $("revision-clear").addEventListener("click", () => {
    state.revision = null;
    $("revision-view").hidden = true;
    $("legend-old").hidden = true;
    draw();
  });
  $("tile-name").addEventListener("keydown", (e) => { if (e.key === "Enter") renameTile(); });
  $("token").addEventListener("change", () => {
    // kept for this browser tab's session only, never on disk past it
    sessionStorage.setItem("ridgevalley-token", $("token").value);
    // a shared link opened before the token was typed: go where it points now
    const wanted = state.wanted;
    loadTiles(wanted ? wanted.tile : undefined)
      .then(() => { listStanding(); return wanted ? followLink() : null; })
      .catch((e) => say(e.message, "error"));
    api("/v1/vehicles").then((r) => r.json()).then((body) => { state.vehicles = body.items; })
      .catch(() => { state.vehicles = []; });
  });

  // -- start --------------------------------------------------------------------------

  // The tactic controls come from the planner's own list (planner/tactics.py), so a new
  // tactic appears here without touching the page.
  function buildTactics(tactics) {
    const box = $("tactics");
    box.innerHTML = "";
    state.tactics = {};
    for (const t of tactics) {
      state.tactics[t.name] = t;
      const label = document.createElement("label");
      label.className = "radio";
      label.title = t.summary;
      const input = document.createElement("input");
      input.type = "radio";
      input.name = "tactic";
      input.value = t.name;
      input.checked = t.default;
      const hint = document.createElement("span");
      hint.className = "muted";
      hint.textContent = ` (${t.seeks})`;
      label.append(input, ` ${t.label}`, hint);
      box.appendChild(label);
    }
    if (!box.querySelector("input:checked") && box.querySelector("input")) {
      box.querySelector("input").checked = true;
    }
  }

  function duration(seconds) {
    const s = Math.round(seconds);
    const h = Math.floor(s / 3600), min = Math.floor((s % 3600) / 60);
    return h ? `${h} h ${String(min).padStart(2, "0")} min` : `${min} min ${String(s % 60).padStart(2, "0")} s`;
  }

  function syncObjective() {
    // objective time needs a ground vehicle's speed model (the API refuses it for aircraft)
    const p = state.profiles[$("profile").value];
    const ground = !p || p.vehicle_class === "rover";
    $("objective").disabled = !ground;
    if (!ground) $("objective").value = "length";
    const slope = p ? p.default_max_slope_deg : null;
    $("max-slope-default").textContent = slope == null ? "" :
      slope >= 90 ? "(default: no limit)" : `(default: ${slope}°)`;
    // aircraft limits: the profile's defaults beside them; a ground vehicle has none
    const air = Boolean(p) && !ground;
    for (const [id, key, unit] of [["clearance", "default_clearance_m", " m"],
                                   ["max-climb", "max_climb_deg", "°"],
                                   ["max-descent", "max_descent_deg", "°"]]) {
      $(id).disabled = !air;
      const value = p ? p[key] : null;
      $(`${id}-default`).textContent = !air ? "(aircraft only)" :
        value == null ? "" : value >= 90 ? "(default: no limit)" : `(default: ${value}${unit})`;
    }
  }

  function checkAbove(el) {
    const bound = Number(el.dataset.above);
    const value = el.value.trim();
    el.setCustomValidity(value !== "" && Number(value) <= bound ? `must be more than ${bound}` : "");
  }

  // Ranges, defaults and choices of the advanced options, from the OpenAPI document: the
  // page never keeps a second copy of the API's limits.
  function applySchemas(schemas) {
    state.schemas = schemas;
    applyRanges(document);
  }

  function applyRanges(root) {
    const schemas = state.schemas;
    if (!schemas) return;  // the HTML's own limits stand until the document is read
    for (const el of root.querySelectorAll("[data-schema]")) {
      const [model, prop] = el.dataset.schema.split(".");
      const field = schemas[model] && schemas[model].properties[prop];
      if (!field) continue;
      const typed = (field.anyOf || [field]).find((f) => f.type && f.type !== "null") || field;
      el.title = field.description || typed.description || "";
      if (el.tagName === "SELECT") {
        el.innerHTML = "";
        for (const value of typed.enum || []) {
          const o = document.createElement("option");
          o.value = value;
          o.textContent = value;
          el.appendChild(o);
        }
        if (field.default != null) el.value = field.default;
        continue;
      }
      const scale = Number(el.dataset.scale || 1);  // a field typed in other units
      el.step = "any";  // the API takes any value in range, not only multiples of a step
      if (typed.maximum != null) el.max = String(typed.maximum * scale);
      if (typed.minimum != null) el.min = String(typed.minimum * scale);
      else if (typed.exclusiveMinimum != null) {
        // the browser knows only inclusive bounds: the strict one is checked here
        el.min = String(typed.exclusiveMinimum * scale);
        el.dataset.above = String(typed.exclusiveMinimum * scale);
        if (!el.dataset.aboveChecked) {
          el.dataset.aboveChecked = "1";
          el.addEventListener("input", () => checkAbove(el));
        }
        checkAbove(el);
      }
      if (field.default != null && scale === 1) {
        el.placeholder = String(field.default);
        const label = $(`${el.id}-default`);
        if (label && !el.dataset.aircraft) label.textContent = `(default: ${field.default} m)`;
      }
    }
  }

  async function start() {
    resize();
    try {
      const config = await (await fetch("/ui/config.json")).json();
      state.auth = config.auth;
      $("token-section").hidden = config.auth !== "token";
      localStorage.removeItem("ridgevalley-token");  // where earlier versions kept it
      $("token").value = sessionStorage.getItem("ridgevalley-token") || "";
      const select = $("profile");
      state.profiles = Object.fromEntries(config.profiles.map((p) => [p.name, p]));
      select.addEventListener("change", syncObjective);
      for (const p of config.profiles) {
        const o = document.createElement("option");
        o.value = p.name;
        o.textContent = p.name;
        o.title = p.description;
        select.appendChild(o);
      }
      select.value = "ardupilot-rover";
      syncObjective();
      buildTactics(config.tactics || []);
    } catch (e) {
      say("Could not read the page configuration: " + e.message, "error");
    }
    try {
      // the slope control's range is the API's own (its OpenAPI document), not a copy
      const doc = await (await fetch("/openapi.json")).json();
      applySchemas(doc.components.schemas);
      syncObjective();
      const field = doc.components.schemas.SearchParamsIn.properties.max_slope_deg;
      const range = (field.anyOf || [field]).find((f) => f.type === "number") || field;
      if (range.maximum != null) $("max-slope").max = String(range.maximum);
      if (range.exclusiveMinimum != null) $("max-slope").min = String(range.exclusiveMinimum + 0.1);
      $("max-slope").title = field.description || "";
    } catch (e) { /* the HTML's own range stands */ }
    try {
      const health = await (await fetch("/v1/health")).json();
      $("health").textContent = `service ${health.version} · algorithm ${health.algorithm_version} · ` +
        `${health.workers} workers` + (health.auth === "open" ? " · open development mode" : "");
    } catch (e) { /* health is informative only */ }
    try {
      state.vehicles = (await (await api("/v1/vehicles")).json()).items;
    } catch (e) { state.vehicles = []; }  // none configured, or not yet authorised
    const wanted = new URLSearchParams(location.search);
    state.wanted = { tile: wanted.get("tile"), plan: wanted.get("plan") };
    try {
      await loadTiles(wanted.get("tile"));
      listStanding();
    } catch (e) {
      // a 401 keeps state.wanted: the token handler follows the link once it is typed
      say(e.status === 401 ? "Enter your operator token." : "Could not list tiles: " + e.message, "error");
      return;
    }
    await followLink();
  }

  // Go to the tile and plan the page's link named (once: later choices are the operator's).
  async function followLink() {
    const wanted = state.wanted || {};
    state.wanted = null;
    if (wanted.tile && !state.tile) {
      say(`Tile ${wanted.tile} is not on this server (deleted?): choose another.`, "error");
    } else if (wanted.plan && state.tile) {
      await restorePlan(wanted.plan);
    }
  }

  // hooks for the end-to-end test and for scripting the page
  window.ridgevalley = {
    state,
    toScreen: (lon, lat) => toScreen(lon, lat),
    fromScreen: (x, y) => fromScreen(x, y),
    pathScreenPoints: () => (state.path || []).map((c) => toScreen(c[0], c[1])),
  };

  start();
})();
