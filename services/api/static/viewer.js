// The 3D view of the printable model: three.js, orbit controls, keyboard, observed/inferred colours,
// and for DEM prints (fused pairs) the per-vertex uncertainty colours of uncertainty.obj.
import * as THREE from 'three';
import { OBJLoader } from 'three/addons/loaders/OBJLoader.js';
import { STLLoader } from 'three/addons/loaders/STLLoader.js';
import { OrbitControls } from 'three/addons/controls/OrbitControls.js';
import { api } from './api.js';
import { $ } from './dom.js';

const UNIFORM_COLOUR = 0xc9b79c;

/** Draws a job's printable.obj (or .stl) on a canvas; load(job) fetches and shows it. */
export class Viewer {
  constructor(canvas) {
    this.canvas = canvas;
    this.renderer = null;
    this.mesh = null;
    this.home = null;
    this.sigma = null; // { href, geometry } of uncertainty.obj when the job made one
    this.plain = null; // the printable mesh's geometry, kept while the σ colours are shown
  }

  init() {
    if (this.renderer) return;
    // preserveDrawingBuffer keeps the last frame readable (screenshots, the browser test).
    this.renderer = new THREE.WebGLRenderer({ canvas: this.canvas, antialias: true, preserveDrawingBuffer: true });
    this.renderer.setPixelRatio(Math.min(window.devicePixelRatio, 2));
    this.scene = new THREE.Scene();
    this.scene.background = new THREE.Color(0x15181e);
    this.camera = new THREE.PerspectiveCamera(35, 1, 0.1, 10000);
    this.scene.add(new THREE.HemisphereLight(0xfff4e8, 0x2a2320, 1.6));
    this.sun = new THREE.DirectionalLight(0xffffff, 2.2);
    this.scene.add(this.sun, this.sun.target);
    this.controls = new OrbitControls(this.camera, this.canvas);
    this.controls.addEventListener('change', () => this.render());
    this.canvas.addEventListener('keydown', (e) => this.onKey(e));
    this.material = new THREE.MeshStandardMaterial({ vertexColors: true, roughness: 0.92, metalness: 0, flatShading: true });
    new ResizeObserver(() => this.resize()).observe(this.canvas.parentElement);
    this.resize();
  }

  resize() {
    const { clientWidth: w, clientHeight: h } = this.canvas.parentElement;
    if (!w || !h) return;
    this.renderer.setSize(w, h, false);
    this.camera.aspect = w / h;
    this.camera.updateProjectionMatrix();
    this.render();
  }

  render() {
    if (this.renderer) this.renderer.render(this.scene, this.camera);
  }

  setState(state, message) {
    this.canvas.dataset.state = state;
    $('viewer-status').textContent = message;
  }

  async load(job) {
    this.init();
    const names = new Map(job.artifacts.map((a) => [a.name, a.href]));
    const source = names.has('printable.obj') ? 'printable.obj' : names.has('printable.stl') ? 'printable.stl' : null;
    if (!source) {
      this.setState('empty', 'No OBJ or STL was made, so there is nothing to show in 3D.');
      return;
    }
    this.sigma = names.has('uncertainty.obj') ? { href: names.get('uncertainty.obj'), geometry: null } : null;
    this.plain = null;
    $('sigma-choice').hidden = !this.sigma;
    $('sigma-toggle').checked = false;
    $('sigma-legend').hidden = true;
    this.setState('loading', `Loading ${source}…`);
    const res = await api(names.get(source));
    let geometry;
    let legend = null;
    if (source === 'printable.obj') {
      const text = await res.text();
      const group = new OBJLoader().parse(text);
      geometry = group.children[0].geometry;
      const m = text.match(/colour: observed \((\d+), (\d+), (\d+)\), inferred \((\d+), (\d+), (\d+)\)/);
      if (m) legend = { observed: m.slice(1, 4), inferred: m.slice(4, 7) };
    } else {
      geometry = new STLLoader().parse(await res.arrayBuffer());
    }
    this.show(geometry, Boolean(geometry.getAttribute('color')), legend);
    const triangles = geometry.getAttribute('position').count / 3;
    this.setState('ready', `${source}: ${triangles.toLocaleString('en')} triangles.`);
  }

  /** Turn a print-frame geometry (z-up mm) into the view's (y-up, centred, on the floor); returns its box. */
  static place(geometry) {
    geometry.rotateX(-Math.PI / 2);
    geometry.computeBoundingBox();
    const box = geometry.boundingBox.clone();
    const centre = box.getCenter(new THREE.Vector3());
    geometry.translate(-centre.x, -box.min.y, -centre.z);
    geometry.computeBoundingSphere();
    return box;
  }

  /** Show the uncertainty colours (σ at print scale, from uncertainty.obj) or the print's own. */
  async showSigma(on) {
    if (!this.sigma || !this.mesh) return;
    if (on && !this.sigma.geometry) {
      this.setState('loading', 'Loading uncertainty.obj…');
      const text = await (await api(this.sigma.href)).text();
      this.sigma.geometry = new OBJLoader().parse(text).children[0].geometry;
      Viewer.place(this.sigma.geometry);
      const ramp = text.match(/^# (uncertainty colours: .*)$/m);
      $('sigma-legend').textContent = ramp ? ramp[1] : 'Colours: height uncertainty σ, low (dark) to high (bright).';
      this.setState('ready', 'uncertainty.obj: per-vertex σ colours.');
    }
    if (!this.plain) this.plain = this.mesh.geometry;
    this.mesh.geometry = on ? this.sigma.geometry : this.plain;
    $('sigma-legend').hidden = !on;
    $('legend').hidden = on || $('colour-toggle').disabled;
    if (on) $('colour-toggle').checked = true;
    this.applyColour();
  }

  show(geometry, coloured, legend) {
    if (this.mesh) {
      this.scene.remove(this.mesh);
      this.mesh.geometry.dispose();
    }
    // The print frame is z-up millimetres; three.js is y-up.
    const box = Viewer.place(geometry);
    this.mesh = new THREE.Mesh(geometry, this.material);
    this.scene.add(this.mesh);

    const toggle = $('colour-toggle');
    toggle.disabled = !coloured;
    if (!coloured) toggle.checked = false;
    $('legend').hidden = !coloured;
    if (legend) {
      $('swatch-observed').style.background = `rgb(${legend.observed.join(',')})`;
      $('swatch-inferred').style.background = `rgb(${legend.inferred.join(',')})`;
    }
    this.applyColour();

    const size = box.getSize(new THREE.Vector3());
    const radius = geometry.boundingSphere.radius;
    const target = new THREE.Vector3(0, size.y * 0.3, 0);
    // A three-quarter view from above and in front.  The bounding sphere of a flat tile is
    // loose, so 0.8 of the sphere-fitting distance still keeps the whole tile in frame.
    const halfV = THREE.MathUtils.degToRad(this.camera.fov / 2);
    const halfH = Math.atan(Math.tan(halfV) * this.camera.aspect);
    const distance = (radius / Math.sin(Math.min(halfV, halfH))) * 0.8;
    const position = new THREE.Vector3(0.55, 0.62, 0.85).normalize().multiplyScalar(distance).add(target);
    this.home = { target, position };
    this.camera.near = distance / 100;
    this.camera.far = distance * 10;
    this.camera.updateProjectionMatrix();
    this.sun.position.set(-radius, radius * 1.6, radius * 0.8);
    this.resetView();
  }

  applyColour() {
    const coloured = $('colour-toggle').checked;
    this.material.vertexColors = coloured;
    this.material.color.set(coloured ? 0xffffff : UNIFORM_COLOUR);
    this.material.needsUpdate = true;
    this.render();
  }

  resetView() {
    if (!this.home) return;
    this.controls.target.copy(this.home.target);
    this.camera.position.copy(this.home.position);
    this.controls.update();
    this.render();
  }

  /** Arrow keys orbit, +/- zoom, WASD pan, R resets: the view works without a mouse. */
  onKey(e) {
    if (!this.home || e.altKey || e.ctrlKey || e.metaKey) return;
    const step = THREE.MathUtils.degToRad(e.shiftKey ? 15 : 5);
    const offset = this.camera.position.clone().sub(this.controls.target);
    const spherical = new THREE.Spherical().setFromVector3(offset);
    const pan = new THREE.Vector3();
    const panStep = spherical.radius * 0.05;
    switch (e.key) {
      case 'ArrowLeft': spherical.theta -= step; break;
      case 'ArrowRight': spherical.theta += step; break;
      case 'ArrowUp': spherical.phi -= step; break;
      case 'ArrowDown': spherical.phi += step; break;
      case '+': case '=': spherical.radius *= 0.9; break;
      case '-': case '_': spherical.radius /= 0.9; break;
      case 'a': case 'A': pan.setFromMatrixColumn(this.camera.matrix, 0).multiplyScalar(-panStep); break;
      case 'd': case 'D': pan.setFromMatrixColumn(this.camera.matrix, 0).multiplyScalar(panStep); break;
      case 'w': case 'W': pan.setFromMatrixColumn(this.camera.matrix, 1).multiplyScalar(panStep); break;
      case 's': case 'S': pan.setFromMatrixColumn(this.camera.matrix, 1).multiplyScalar(-panStep); break;
      case 'r': case 'R': this.resetView(); e.preventDefault(); return;
      default: return;
    }
    e.preventDefault();
    spherical.phi = THREE.MathUtils.clamp(spherical.phi, 0.05, Math.PI - 0.05);
    this.controls.target.add(pan);
    this.camera.position.setFromSpherical(spherical).add(this.controls.target);
    this.controls.update();
    this.render();
  }
}
