// The replay player: an episode's robot and objects in 3D, played from its recorded file.
//
//   const player = new ReplayPlayer(container, { episodeId, blind: false });
//   await player.ready;                 // model and payload loaded, first frame drawn
//   player.play(); player.pause(); player.toggle();
//   player.seek(12.5);                  // episode time in s (snapped to the nearest frame)
//   player.step(+1);                    // one frame on (pauses)
//   player.setSpeed(2);                 // 0.25 to 4
//   player.currentTime; player.frame; player.duration; player.startTime; player.playing
//   player.addEventListener('timeupdate', (e) => e.detail.time);
//   left.syncWith(right);               // one clock for two players (comparisons)
//
// Times are the file's episode time in s (t_s: simulation time since the episode's reset),
// the clock of every event and marker; `duration` is the time of the last frame. Playback
// time is wall clock × speed from the moment of play, and each drawn frame is the one
// recorded at or before the current time, so a slow machine skips frames but never drifts.
// The scene is drawn only when the frame or the view changes. Events: loaded, timeupdate
// ({time, frame}), play, pause, ratechange ({speed}), seeked, ended, error ({error}).

import * as THREE from '../../vendor/three-0.187.0/three.module.js';
import { OrbitControls } from '../../vendor/three-0.187.0/addons/controls/OrbitControls.js';
import { fetchModel, fetchReplay } from './data.js';
import { Kinematics } from './kinematics.js';

export const MIN_SPEED = 0.25;
export const MAX_SPEED = 4;
const BACKGROUND = 0xdfe3e8;
const GHOST_COLOR = 0x5ac8ff;
const GHOST_CLAMPED_COLOR = 0xff8c28;
const GHOST_OPACITY = 0.45;

const clamp = (x, lo, hi) => Math.min(hi, Math.max(lo, x));
const wallSeconds = () => performance.now() / 1000;

// Playback time shared by the players synced to it: time = anchor + (wall − since) × speed
// while playing. Its range is the union of its players' episodes.
export class PlaybackClock extends EventTarget {
  constructor() {
    super();
    this.playing = false;
    this.speed = 1;
    this.start = 0;
    this.end = 0;
    this._anchor = 0;
    this._since = wallSeconds();
  }

  get time() {
    if (!this.playing) return this._anchor;
    return Math.min(this.end, this._anchor + (wallSeconds() - this._since) * this.speed);
  }

  cover(start, end, first) {
    this.start = first ? start : Math.min(this.start, start);
    this.end = first ? end : Math.max(this.end, end);
    this._anchor = clamp(this._anchor, this.start, this.end);
  }

  _emit(type, detail = {}) { this.dispatchEvent(new CustomEvent(type, { detail })); }

  seek(t) {
    this._anchor = clamp(t, this.start, this.end);
    this._since = wallSeconds();
    this._emit('seeked');
  }

  play() {
    if (this.playing) return;
    if (this._anchor >= this.end) this._anchor = this.start;
    this.playing = true;
    this._since = wallSeconds();
    this._emit('play');
  }

  pause(at) {
    const t = at ?? this.time;
    const was = this.playing;
    this.playing = false;
    this._anchor = clamp(t, this.start, this.end);
    if (was) this._emit('pause');
    else this._emit('seeked');
  }

  setSpeed(speed) {
    this._anchor = this.time;
    this._since = wallSeconds();
    this.speed = clamp(speed, MIN_SPEED, MAX_SPEED);
    this._emit('ratechange', { speed: this.speed });
  }

  // Called by each player's animation frame: stops at the end.
  tick() {
    if (this.playing && this.time >= this.end) {
      this.pause(this.end);
      this._emit('ended');
    }
  }
}

function geometryOf(geom, margin = 0) {
  const [a, b, c] = geom.size.map((s) => s + margin);
  let shape;
  if (geom.type === 'box') shape = new THREE.BoxGeometry(2 * a, 2 * b, 2 * c);
  else if (geom.type === 'sphere') shape = new THREE.SphereGeometry(a, 24, 16);
  else if (geom.type === 'cylinder') shape = new THREE.CylinderGeometry(a, a, 2 * b, 28);
  else shape = new THREE.CapsuleGeometry(a, 2 * b, 8, 20);
  // three.js builds cylinders and capsules along y; MuJoCo's run along z.
  if (geom.type === 'cylinder' || geom.type === 'capsule') shape.rotateX(Math.PI / 2);
  return shape;
}

function placeMesh(mesh, pos, quat) {
  mesh.position.set(pos[0], pos[1], pos[2]);
  mesh.quaternion.set(quat[1], quat[2], quat[3], quat[0]);
}

export class ReplayPlayer extends EventTarget {
  constructor(container, { episodeId, blind = false } = {}) {
    super();
    this.container = container;
    this.episodeId = episodeId;
    this.blind = blind;
    this.replay = null;
    this.model = null;
    this.timing = {};
    this._shownFrame = -1;
    this._lastTime = null;
    this._dirty = true;
    this._clockListeners = [];
    this._useClock(new PlaybackClock());
    this.ready = this._load();
    this.ready.catch((error) => this._emit('error', { error }));
  }

  // ---- time

  get currentTime() {
    if (!this.replay) return 0;
    return clamp(this.clock.time, this.replay.startTime, this.replay.endTime);
  }

  get frame() { return this.replay ? this.replay.frameAt(this.currentTime) : 0; }

  get duration() { return this.replay ? this.replay.endTime : 0; }

  get startTime() { return this.replay ? this.replay.startTime : 0; }

  get frameCount() { return this.replay ? this.replay.frameCount : 0; }

  get playing() { return this.clock.playing; }

  get speed() { return this.clock.speed; }

  // The recorded time of frame k in s.
  frameTime(k) { return this.replay ? this.replay.times[clamp(k, 0, this.frameCount - 1)] : 0; }

  play() { if (this.replay) this.clock.play(); }

  // Pauses on the frame shown, so the current time is that frame's recorded time.
  pause() {
    if (this.replay) this.clock.pause(this.frameTime(this.frame));
  }

  toggle() { if (this.playing) this.pause(); else this.play(); }

  // Jumps to the frame recorded nearest to t (s); playback goes on if it was playing.
  seek(t) {
    if (!this.replay || !Number.isFinite(t)) return;
    this.clock.seek(this.frameTime(this.replay.nearestFrame(t)));
  }

  // Pauses and moves by n frames (negative: back).
  step(n = 1) {
    if (!this.replay) return;
    const k = clamp(this.frame + Math.trunc(n), 0, this.frameCount - 1);
    this.clock.pause(this.frameTime(k));
  }

  setSpeed(speed) {
    if (Number.isFinite(speed)) this.clock.setSpeed(speed);
  }

  // Plays, pauses, seeks and speeds both players together from now on (one clock); each
  // shows its own frame at the shared time, holding its last frame past its end.
  syncWith(other) {
    const clock = this.clock;
    other._useClock(clock);
    const cover = () => {
      for (const p of [this, other]) {
        if (p.replay) clock.cover(p.replay.startTime, p.replay.endTime, false);
      }
    };
    Promise.all([this.ready, other.ready]).then(cover, () => null);
    cover();
    return this;
  }

  _useClock(clock) {
    for (const [type, fn] of this._clockListeners) this.clock.removeEventListener(type, fn);
    this.clock = clock;
    this._clockListeners = ['play', 'pause', 'seeked', 'ratechange', 'ended'].map((type) => {
      const fn = (event) => {
        this._emit(type, event.detail);
        this._timeupdate();
      };
      clock.addEventListener(type, fn);
      return [type, fn];
    });
  }

  _emit(type, detail = {}) { this.dispatchEvent(new CustomEvent(type, { detail })); }

  _timeupdate() {
    const time = this.currentTime;
    if (time === this._lastTime) return;
    this._lastTime = time;
    this._emit('timeupdate', { time, frame: this.frame });
  }

  // ---- loading and drawing

  async _load() {
    const [model, replay] = await Promise.all([
      fetchModel(),
      fetchReplay(this.episodeId, { blind: this.blind }),
    ]);
    this.model = model;
    this.replay = replay;
    this.kinematics = new Kinematics(model, replay.header.joint_names, replay.header.object_names);
    const alone = this.clock.start === 0 && this.clock.end === 0;
    this.clock.cover(replay.startTime, replay.endTime, alone);
    if (alone) this.clock.seek(replay.startTime);
    this.timing.loadedMs = performance.now();
    this._buildScene();
    this._emit('loaded', { replay });
    this._tick();
    this.timing.firstFrameMs = performance.now();
    this._raf = requestAnimationFrame(this._loop);
    return this;
  }

  _buildScene() {
    const model = this.model;
    this.scene = new THREE.Scene();
    this.scene.background = new THREE.Color(BACKGROUND);
    this.scene.add(new THREE.HemisphereLight(0xffffff, 0x8a8f96, 2.2));
    const sun = new THREE.DirectionalLight(0xffffff, 1.6);
    sun.position.set(1.5, 1.0, 3.0);
    this.scene.add(sun);
    const grid = new THREE.GridHelper(4, 16, 0x8c96a3, 0xb7bec7);
    grid.rotation.x = Math.PI / 2;
    this.scene.add(grid);
    this.meshes = model.geoms.map((geom) => {
      const [r, g, b, a] = geom.rgba;
      const material = new THREE.MeshLambertMaterial({
        color: new THREE.Color().setRGB(r, g, b, THREE.SRGBColorSpace),
        transparent: a < 1,
        opacity: a,
      });
      const mesh = new THREE.Mesh(geometryOf(geom), material);
      mesh.name = geom.name;
      this.scene.add(mesh);
      return mesh;
    });
    this.ghostMaterial = new THREE.MeshBasicMaterial({
      color: GHOST_COLOR, transparent: true, opacity: GHOST_OPACITY, depthWrite: false,
    });
    this.ghostClampedMaterial = this.ghostMaterial.clone();
    this.ghostClampedMaterial.color.set(GHOST_CLAMPED_COLOR);
    this.ghosts = model.ghost.map((arm) => arm.geoms.map((g) => {
      const mesh = new THREE.Mesh(geometryOf(model.geoms[g], model.ghost_margin_m), this.ghostMaterial);
      this.scene.add(mesh);
      return mesh;
    }));
    this.camera = new THREE.PerspectiveCamera(55, 1, 0.02, 30);
    this.camera.up.set(0, 0, 1);
    try {
      this.renderer = new THREE.WebGLRenderer({ antialias: true });
    } catch (error) {
      this.renderer = null;
      const note = document.createElement('p');
      note.className = 'replay-no-webgl';
      note.textContent = 'This browser cannot draw 3D (WebGL is off); the timeline still works.';
      this.container.append(note);
      return;
    }
    this.renderer.setPixelRatio(Math.min(window.devicePixelRatio || 1, 2));
    this.renderer.domElement.className = 'replay-canvas';
    this.container.append(this.renderer.domElement);
    this.controls = new OrbitControls(this.camera, this.renderer.domElement);
    [this.controls.minDistance, this.controls.maxDistance] = model.orbit_m;
    this.controls.addEventListener('change', () => { this._dirty = true; });
    this.setView(model.cameras[0].label);
    this._resize();
    this._observer = new ResizeObserver(() => this._resize());
    this._observer.observe(this.container);
  }

  // Camera presets of the model: Operator (the default), Front, Top, Left, Right.
  get views() { return this.model ? this.model.cameras.map((c) => c.label) : []; }

  setView(label) {
    const preset = this.model?.cameras.find((c) => c.label === label);
    if (!preset || !this.controls) return;
    this.camera.position.set(...preset.position);
    this.controls.target.set(...preset.look_at);
    this.controls.update();
    this._dirty = true;
  }

  _resize() {
    if (!this.renderer) return;
    const width = Math.max(1, this.container.clientWidth);
    const height = Math.max(1, this.container.clientHeight);
    this.renderer.setSize(width, height);
    this.camera.aspect = width / height;
    this.camera.updateProjectionMatrix();
    this._dirty = true;
  }

  _loop = () => {
    this._raf = requestAnimationFrame(this._loop);
    this._tick();
  };

  _tick() {
    this.clock.tick();
    const frame = this.frame;
    if (frame !== this._shownFrame) {
      this._pose(frame);
      this._shownFrame = frame;
      this._dirty = true;
    }
    if (this._dirty && this.renderer) {
      this.renderer.render(this.scene, this.camera);
      this._dirty = false;
    }
    this._timeupdate();
  }

  _pose(k) {
    const replay = this.replay;
    if (!replay.frameCount) return;
    const kin = this.kinematics;
    kin.update(replay.qpos(k), replay.objectPos(k), replay.objectQuat(k));
    this.meshes.forEach((mesh, g) => {
      const pose = kin.geomPose(g);
      placeMesh(mesh, pose.pos, pose.quat);
    });
    this.ghosts.forEach((meshes, arm) => {
      const poses = kin.ghostPoses(arm, replay.targetPos(k, arm), replay.targetQuat(k, arm));
      const material = replay.clamped(k, arm) ? this.ghostClampedMaterial : this.ghostMaterial;
      meshes.forEach((mesh, i) => {
        placeMesh(mesh, poses[i].pos, poses[i].quat);
        mesh.material = material;
      });
    });
  }

  // World poses of every model geom at frame k ([{name, pos, quat}]), from the same
  // kinematics the drawing uses (the display is redrawn at the current frame after).
  geomPoses(k) {
    if (!this.replay) return [];
    const replay = this.replay;
    this.kinematics.update(replay.qpos(k), replay.objectPos(k), replay.objectQuat(k));
    const poses = this.model.geoms.map((geom, g) => {
      const pose = this.kinematics.geomPose(g);
      return { name: geom.name, pos: Array.from(pose.pos), quat: Array.from(pose.quat) };
    });
    this._shownFrame = -1;
    return poses;
  }

  dispose() {
    cancelAnimationFrame(this._raf);
    this._observer?.disconnect();
    this.controls?.dispose();
    this.renderer?.dispose();
    this.renderer?.domElement.remove();
  }
}
