// The airway motion model in 3-D: the reference mesh deformed by the shape model, with a slider over b₁ (the
// breathing mode) from −3 σ to +3 σ. Reads shape_model.json and deformation.bin (layout in the model file) from
// the session's assets; three.js comes from npm (web/ builds it into vendor/).

const api = "/api/v1";
let view = null;

async function loadThree() {
  try {
    const THREE = await import("three");
    const { OrbitControls } = await import("./vendor/OrbitControls.js");
    return { THREE, OrbitControls };
  } catch (e) {
    throw new Error("the 3-D view needs three.js: run `npm --prefix web ci && npm --prefix web run build`, then reload");
  }
}

// model: the parsed shape_model.json; buffer: deformation.bin as an ArrayBuffer.
export async function showAirwayModel(container, model, buffer) {
  const { THREE, OrbitControls } = await loadThree();
  const d = model.deformation;
  const v3 = d.vertices * 3;
  const floats = new Float32Array(buffer, 0, v3 * (2 + d.modes));
  const triangles = new Uint32Array(buffer, 4 * v3 * (2 + d.modes), d.triangles * 3);
  const base = floats.subarray(0, v3);
  const offset = floats.subarray(v3, 2 * v3);
  const modes = Array.from({ length: d.modes }, (_, k) => floats.subarray((2 + k) * v3, (3 + k) * v3));
  const positions = new Float32Array(v3);
  const geometry = new THREE.BufferGeometry();
  geometry.setAttribute("position", new THREE.BufferAttribute(positions, 3));
  geometry.setIndex(new THREE.BufferAttribute(triangles, 1));

  const canvas = container.querySelector("canvas");
  const renderer = new THREE.WebGLRenderer({ canvas, antialias: true, preserveDrawingBuffer: true });
  renderer.setPixelRatio(window.devicePixelRatio || 1);
  const width = canvas.clientWidth || 900;
  const height = canvas.clientHeight || 520;
  renderer.setSize(width, height, false);
  const scene = new THREE.Scene();
  scene.background = new THREE.Color(0x10141a);
  const material = new THREE.MeshStandardMaterial({ color: 0xd98c8c, roughness: 0.55, metalness: 0.0, side: THREE.DoubleSide });
  const mesh = new THREE.Mesh(geometry, material);
  scene.add(mesh);
  scene.add(new THREE.HemisphereLight(0xffffff, 0x303040, 1.2));
  const light = new THREE.DirectionalLight(0xffffff, 1.6);
  scene.add(light);

  const b = new Array(d.modes).fill(0);
  const deform = () => {
    for (let i = 0; i < v3; i++) {
      let x = base[i] + offset[i];
      for (let k = 0; k < modes.length; k++) x += b[k] * modes[k][i];
      positions[i] = x;
    }
    geometry.attributes.position.needsUpdate = true;
    geometry.computeVertexNormals();
    geometry.computeBoundingSphere();
  };
  deform();
  // LPS: look from the patient's front (−y), head up (+z).
  const sphere = geometry.boundingSphere;
  const camera = new THREE.PerspectiveCamera(40, width / height, 1, 5000);
  camera.up.set(0, 0, 1);
  camera.position.set(sphere.center.x, sphere.center.y - 3 * sphere.radius, sphere.center.z);
  const controls = new OrbitControls(camera, canvas);
  controls.target.copy(sphere.center);
  controls.update();
  const render = () => {
    light.position.copy(camera.position);
    renderer.render(scene, camera);
  };
  controls.addEventListener("change", render);

  const slider = container.querySelector("input[name=b1]");
  const sd = d.b_sd[0] || 1;
  slider.min = String(-3 * sd);
  slider.max = String(3 * sd);
  slider.step = String(sd / 50);
  slider.value = "0";
  const label = container.querySelector(".b1-value");
  const explained = model.explained[0] || 0;
  const update = () => {
    b[0] = Number(slider.value);
    label.textContent = `b₁ = ${b[0].toFixed(1)} (${(b[0] / sd).toFixed(2)} σ) · mode 1 explains ${(100 * explained).toFixed(1)} % of the breathing`;
    deform();
    render();
  };
  slider.oninput = update;
  update();
  if (view) view.dispose();
  view = {
    dispose: () => renderer.dispose(),
    // For tests and for people at the console: where vertex i is now, mm (LPS).
    vertexAt: (i) => [positions[3 * i], positions[3 * i + 1], positions[3 * i + 2]],
    setB1: (value) => { slider.value = String(value); update(); },
    vertices: d.vertices,
    triangles: d.triangles,
  };
  window.carinaAirwayView = view;
  return view;
}

// Finds the model files among a session's assets and shows them.
export async function showAirwayModelOf(container, modelAsset, assets) {
  const model = await fetch(`${api}/assets/${modelAsset.id}/content`).then((r) => r.json());
  const file = model.deformation.file;
  const sameJob = (a) => a.file_name === file && a.produced_by_job === modelAsset.produced_by_job;
  const bin = assets.find(sameJob) || assets.find((a) => a.file_name === file);
  if (!bin) throw new Error(`the session has no ${file} beside ${modelAsset.file_name}`);
  const buffer = await fetch(`${api}/assets/${bin.id}/content`).then((r) => r.arrayBuffer());
  container.hidden = false;
  container.querySelector("h3").textContent = `Airway motion model (${model.phases.length} phases, ${model.points} points)`;
  return showAirwayModel(container, model, buffer);
}
