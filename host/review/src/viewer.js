// The 3D view of kerf's report.html: the scene the report embeds as JSON (`#kerf-scene`), drawn
// with three.js, orbited with its OrbitControls. Layers switch on and off with the page's own
// check boxes; the colour-mapped layer shows its colour bar with units; a click on the contour
// shows the station's index, predicted gap and relief. `window.kerfReview` exposes what the
// headless-browser test checks through: readiness, screen positions and rendered pixels.
import * as THREE from 'three';
import { OrbitControls } from 'three/examples/jsm/controls/OrbitControls.js';

const mix = (a, b, f) => (a + (b - a) * f) / 255;

/** Blue (negative) through light grey (zero) to red (positive), as the report's 2D figures. */
function diverging(t) {
  const s = Math.max(-1, Math.min(1, t));
  return s < 0 ? [mix(220, 30, -s), mix(220, 80, -s), mix(220, 200, -s)]
    : [mix(220, 200, s), mix(220, 30, s), mix(220, 30, s)];
}

/** Light to dark blue, as the report's 2D figures. */
function sequential(t) {
  const s = Math.max(0, Math.min(1, t));
  return [mix(235, 10, s), mix(235, 50, s), mix(240, 140, s)];
}

const MAPS = { diverging, sequential };

/** Vertex colours for `values` on `map` over `range` ([lo, hi]; diverging about 0). */
function colours(values, map, range) {
  const out = new Float32Array(values.length * 3);
  const [lo, hi] = range;
  values.forEach((v, i) => {
    const t = map === 'diverging' ? v / Math.max(Math.abs(lo), Math.abs(hi), 1e-9)
      : (v - lo) / Math.max(hi - lo, 1e-9);
    out.set(MAPS[map](t), 3 * i);
  });
  return out;
}

function geometry(positions, colourArray) {
  const g = new THREE.BufferGeometry();
  g.setAttribute('position', new THREE.Float32BufferAttribute(positions, 3));
  if (colourArray) g.setAttribute('color', new THREE.Float32BufferAttribute(colourArray, 3));
  return g;
}

/** Draws the colour bar of `field` into the canvas `bar` and labels it. */
function drawBar(bar, label, field) {
  const ctx = bar.getContext('2d');
  const [lo, hi] = field.range;
  for (let x = 0; x < bar.width; x++) {
    const v = lo + (hi - lo) * (x / (bar.width - 1));
    const t = field.map === 'diverging' ? v / Math.max(Math.abs(lo), Math.abs(hi), 1e-9)
      : (v - lo) / Math.max(hi - lo, 1e-9);
    const [r, g, b] = MAPS[field.map](t);
    ctx.fillStyle = `rgb(${255 * r}, ${255 * g}, ${255 * b})`;
    ctx.fillRect(x, 0, 1, bar.height);
  }
  label.textContent = `${field.quantity}: ${lo.toPrecision(3)} to ${hi.toPrecision(3)} ${field.unit}`;
}

function start() {
  const data = JSON.parse(document.getElementById('kerf-scene').textContent);
  const host = document.getElementById('kerf-3d');
  const width = host.clientWidth || 900;
  const height = Math.round(width * 0.62);
  const renderer = new THREE.WebGLRenderer({ antialias: true });
  renderer.setPixelRatio(1);
  renderer.setSize(width, height);
  renderer.setClearColor(0x20242a);
  host.querySelector('.kerf-canvas').appendChild(renderer.domElement);

  const scene = new THREE.Scene();
  scene.add(new THREE.AmbientLight(0xffffff, 1.2));
  const sun = new THREE.DirectionalLight(0xffffff, 1.5);
  scene.add(sun);
  const [cx, cy, cz] = data.centre;
  const camera = new THREE.PerspectiveCamera(35, width / height, 0.5, 5000);
  const [vx, vy, vz] = data.view_direction;
  const distance = 1.7 * data.radius_mm / Math.tan((35 * Math.PI) / 360);
  camera.position.set(cx + vx * distance, cy + vy * distance, cz + vz * distance);
  camera.up.set(...data.view_up);
  sun.position.copy(camera.position);
  const controls = new OrbitControls(camera, renderer.domElement);
  controls.target.set(cx, cy, cz);
  controls.update();

  const layers = {};
  const fields = {};
  const pointSize = (mm) => new THREE.PointsMaterial({ size: mm, vertexColors: true });
  for (const [name, layer] of Object.entries(data.layers)) {
    let object;
    const positions = layer.positions ?? data.layers[layer.positions_of].positions;
    if (layer.kind === 'points') {
      const field = layer.field;
      const c = field ? colours(field.values, field.map, field.range)
        : new Float32Array(positions.length).fill(layer.colour ?? 0.8);
      object = new THREE.Points(geometry(positions, c), pointSize(layer.size_mm ?? 0.6));
      if (field) fields[name] = field;
    } else if (layer.kind === 'line') {
      object = new THREE.LineLoop(geometry(layer.positions),
        new THREE.LineBasicMaterial({ color: layer.colour_hex }));
      if (layer.closed === false) {
        object = new THREE.Line(object.geometry, object.material);
      }
    } else if (layer.kind === 'segments') {
      object = new THREE.LineSegments(geometry(layer.positions),
        new THREE.LineBasicMaterial({ color: layer.colour_hex }));
    } else if (layer.kind === 'mesh') {
      const g = geometry(layer.positions);
      g.setIndex(layer.indices);
      g.computeVertexNormals();
      object = new THREE.Mesh(g, new THREE.MeshLambertMaterial({
        color: layer.colour_hex, transparent: true, opacity: 0.45, side: THREE.DoubleSide,
        depthWrite: false,
      }));
    }
    object.name = name;
    object.visible = !layer.hidden;
    scene.add(object);
    layers[name] = object;
  }
  // The contour's stations as pickable points over its line.
  const stations = data.stations;
  // Coloured by predicted gap; a refused plan's contour (no gap predicted) in the line's red.
  const stationColours = stations.gap_mm.length ? colours(stations.gap_mm, 'diverging', stations.range)
    : new Float32Array(stations.positions.length).map((_, k) => [1, 0.19, 0.19][k % 3]);
  const stationPoints = new THREE.Points(geometry(stations.positions, stationColours), pointSize(1.4));
  stationPoints.name = 'stations';
  scene.add(stationPoints);

  const bar = host.querySelector('.kerf-bar');
  const barLabel = host.querySelector('.kerf-bar-label');
  const showBar = () => {
    const shown = Object.keys(fields).filter((n) => layers[n].visible);
    const field = shown.length ? fields[shown[0]] : stations.field;
    drawBar(bar, barLabel, field);
  };
  host.querySelectorAll('input[data-layer]').forEach((box) => {
    box.addEventListener('change', () => {
      const name = box.dataset.layer;
      const object = name === 'contour' ? [layers.contour, stationPoints] : [layers[name]];
      object.forEach((o) => { if (o) o.visible = box.checked; });
      showBar();
      render();
    });
  });

  const info = host.querySelector('.kerf-pick');
  const raycaster = new THREE.Raycaster();
  raycaster.params.Points.threshold = 1.5;
  const pick = (clientX, clientY) => {
    const rect = renderer.domElement.getBoundingClientRect();
    const ndc = new THREE.Vector2(((clientX - rect.left) / rect.width) * 2 - 1,
      -((clientY - rect.top) / rect.height) * 2 + 1);
    raycaster.setFromCamera(ndc, camera);
    // The station nearest the ray, not the first along it: the stations are closer together
    // than the pick's reach.
    const hits = stationPoints.visible ? raycaster.intersectObject(stationPoints) : [];
    const hit = hits.reduce((best, h) => (!best || h.distanceToRay < best.distanceToRay ? h : best), undefined);
    if (!hit) {
      info.textContent = 'No contour station under the pointer.';
      return null;
    }
    const i = hit.index;
    const relief = stations.relief[i] ? 'relieved (an inner corner tighter than the cutter)' : 'no relief';
    // A refused plan predicts no gap: its contour points are shown for what they are.
    info.textContent = i < stations.gap_mm.length
      ? `contour station ${i}: predicted gap ${stations.gap_mm[i].toFixed(3)} mm, ${relief}`
      : `contour point ${i} (no gap predicted: the plan was refused)`;
    return i;
  };
  let down = null;
  renderer.domElement.addEventListener('pointerdown', (e) => { down = [e.clientX, e.clientY]; });
  renderer.domElement.addEventListener('pointerup', (e) => {
    if (down && Math.hypot(e.clientX - down[0], e.clientY - down[1]) < 4) pick(e.clientX, e.clientY);
    down = null;
  });

  function render() {
    renderer.render(scene, camera);
  }
  controls.addEventListener('change', () => { sun.position.copy(camera.position); render(); });
  showBar();
  render();

  window.kerfReview = {
    ready: true,
    /** Page coordinates (CSS px) of contour station `i` in the current view. */
    stationOnPage(i) {
      const p = new THREE.Vector3().fromArray(stations.positions, 3 * i).project(camera);
      const rect = renderer.domElement.getBoundingClientRect();
      return [rect.left + ((p.x + 1) / 2) * rect.width, rect.top + ((1 - p.y) / 2) * rect.height];
    },
    /** The rendered colour [r, g, b] (0-255) at page coordinates (x, y). */
    pixel(x, y) {
      render();
      const rect = renderer.domElement.getBoundingClientRect();
      const gl = renderer.getContext();
      const px = new Uint8Array(4);
      gl.readPixels(Math.round(x - rect.left), Math.round(rect.bottom - y), 1, 1, gl.RGBA,
        gl.UNSIGNED_BYTE, px);
      return [px[0], px[1], px[2]];
    },
    /** Share of the canvas's pixels that differ from the background. */
    drawnShare() {
      render();
      const gl = renderer.getContext();
      const w = gl.drawingBufferWidth;
      const h = gl.drawingBufferHeight;
      const px = new Uint8Array(w * h * 4);
      gl.readPixels(0, 0, w, h, gl.RGBA, gl.UNSIGNED_BYTE, px);
      let drawn = 0;
      for (let k = 0; k < px.length; k += 4) {
        if (Math.abs(px[k] - 0x20) + Math.abs(px[k + 1] - 0x24) + Math.abs(px[k + 2] - 0x2a) > 12) drawn++;
      }
      return drawn / (w * h);
    },
  };
}

start();
