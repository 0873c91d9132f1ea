// The 3D replay of a trajectory scene (GET /api/v1/trajectories/{id}/scene) with three.js: the geoms are built
// once per body, and each frame sets the bodies' recorded world poses. Play / pause, a scrub bar, orbit controls.
// MuJoCo is z-up with (w, x, y, z) quaternions; three.js takes (x, y, z, w) and is told z is up.

import * as THREE from "../vendor/three.module.min.js";
import { OrbitControls } from "../vendor/OrbitControls.js";
import { h } from "./dom.js";

function quat(q) {
  return new THREE.Quaternion(q[1], q[2], q[3], q[0]);
}

function meshGeometry(mesh) {
  const geometry = new THREE.BufferGeometry();
  geometry.setAttribute("position", new THREE.Float32BufferAttribute(mesh.vertices, 3));
  geometry.setIndex(mesh.faces);
  geometry.computeVertexNormals();
  return geometry;
}

function shape(geom, meshes) {
  const [a, b, c] = geom.size;
  switch (geom.kind) {
    case "box": return new THREE.BoxGeometry(2 * a, 2 * b, 2 * c);
    case "sphere": return new THREE.SphereGeometry(a, 24, 16);
    case "ellipsoid": return new THREE.SphereGeometry(1, 24, 16).scale(a, b, c);
    case "cylinder": return new THREE.CylinderGeometry(a, a, 2 * b, 24).rotateX(Math.PI / 2);
    case "capsule": return new THREE.CapsuleGeometry(a, 2 * b, 8, 16).rotateX(Math.PI / 2);
    case "plane": return new THREE.PlaneGeometry(2 * a, 2 * b);
    case "mesh": return meshes[geom.mesh];
    default: return null;
  }
}

function material(geom) {
  const [r, g, b, a] = geom.rgba;
  return new THREE.MeshStandardMaterial({
    color: new THREE.Color(r, g, b), opacity: a, transparent: a < 1, roughness: 0.7, metalness: 0.05,
    flatShading: geom.kind === "mesh", side: geom.kind === "mesh" || geom.kind === "plane" ? THREE.DoubleSide : THREE.FrontSide,
  });
}

export function createReplay(container, scene) {
  const width = Math.max(320, container.clientWidth || 800);
  const height = 420;
  const renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
  renderer.setPixelRatio(window.devicePixelRatio || 1);
  renderer.setSize(width, height);
  renderer.domElement.id = "replay-canvas";

  const world = new THREE.Scene();
  world.background = new THREE.Color(0xeef1f5);
  world.add(new THREE.HemisphereLight(0xffffff, 0x667788, 1.6));
  const sun = new THREE.DirectionalLight(0xffffff, 1.6);
  sun.position.set(1.5, -1.0, 3.0);
  world.add(sun);

  const bodies = scene.bodies.map(() => new THREE.Group());
  bodies.forEach((g) => world.add(g));
  const meshes = scene.meshes.map(meshGeometry);
  const materials = [];
  for (const geom of scene.geoms) {
    const geometry = shape(geom, meshes);
    if (!geometry) continue;
    const mat = material(geom);
    materials.push(mat);
    const object = new THREE.Mesh(geometry, mat);
    object.position.set(...geom.pos);
    object.quaternion.copy(quat(geom.quat));
    (geom.body >= 0 ? bodies[geom.body] : world).add(object);
  }

  const nb = scene.bodies.length;
  const center = new THREE.Vector3();
  for (let i = 0; i < nb; i++) center.add(new THREE.Vector3(...scene.poses.slice(7 * i, 7 * i + 3)));
  if (nb) center.divideScalar(nb);
  const camera = new THREE.PerspectiveCamera(45, width / height, 0.01, 50);
  camera.up.set(0, 0, 1);
  camera.position.set(center.x + 0.9, center.y - 0.8, center.z + 0.55);
  const controls = new OrbitControls(camera, renderer.domElement);
  controls.target.copy(center);
  controls.update();

  const play = h("button", { id: "replay-play", type: "button" }, "Play");
  const scrub = h("input", { id: "replay-scrub", type: "range", min: 0, max: Math.max(0, scene.frames - 1), step: 1, value: 0 });
  const clock = h("span", { id: "replay-time" });
  const phase = h("span", { id: "replay-phase", class: "muted" });
  const events = h("ul", { id: "replay-events", class: "events" },
    scene.events.map((e) => h("li", {}, `${e.time_s.toFixed(2)} s ${e.kind}${e.detail ? `: ${e.detail}` : ""}`)));
  const stage = h("div", { class: "replay-stage" }, renderer.domElement);
  container.replaceChildren(stage, h("div", { class: "replay-controls" }, play, scrub, clock, phase), events);
  container.dataset.frames = String(scene.frames);
  container.dataset.rendered = "0";

  let frame = 0;
  let playing = false;
  let startedAt = 0; // performance.now() at which frame 0 would have been shown
  let raf = 0;
  let dirty = true;

  function show(index) {
    frame = Math.max(0, Math.min(scene.frames - 1, index));
    const base = frame * nb * 7;
    for (let i = 0; i < nb; i++) {
      const p = scene.poses.slice(base + 7 * i, base + 7 * i + 7);
      bodies[i].position.set(p[0], p[1], p[2]);
      bodies[i].quaternion.set(p[4], p[5], p[6], p[3]);
    }
    scrub.value = String(frame);
    clock.textContent = `${(scene.time_s[frame] ?? 0).toFixed(2)} s / ${(scene.time_s[scene.frames - 1] ?? 0).toFixed(2)} s`;
    phase.textContent = `${scene.phase[frame] || ""}${scene.grasped[frame] ? " · grasped" : ""}`;
    container.dataset.frame = String(frame);
    dirty = true;
  }

  function setPlaying(on) {
    playing = on && scene.frames > 1;
    if (playing) {
      if (frame >= scene.frames - 1) show(0);
      startedAt = performance.now() - (1000 * frame) / scene.hz;
    }
    play.textContent = playing ? "Pause" : "Play";
    container.dataset.playing = String(playing);
  }

  function loop(now) {
    raf = requestAnimationFrame(loop);
    if (playing) {
      const next = Math.floor(((now - startedAt) / 1000) * scene.hz);
      if (next >= scene.frames - 1) {
        show(scene.frames - 1);
        setPlaying(false);
      } else if (next !== frame) {
        show(next);
      }
    }
    if (dirty) {
      renderer.render(world, camera);
      container.dataset.rendered = String(Number(container.dataset.rendered) + 1);
      dirty = false;
    }
  }

  play.addEventListener("click", () => setPlaying(!playing));
  scrub.addEventListener("input", () => {
    setPlaying(false);
    show(Number(scrub.value));
  });
  controls.addEventListener("change", () => { dirty = true; });
  function resize() {
    const w = Math.max(320, container.clientWidth || width);
    renderer.setSize(w, height);
    camera.aspect = w / height;
    camera.updateProjectionMatrix();
    dirty = true;
  }
  window.addEventListener("resize", resize);

  show(0);
  raf = requestAnimationFrame(loop);
  return {
    show,
    setPlaying,
    dispose() {
      cancelAnimationFrame(raf);
      window.removeEventListener("resize", resize);
      controls.dispose();
      meshes.forEach((m) => m.dispose());
      materials.forEach((m) => m.dispose());
      renderer.dispose();
    },
  };
}
