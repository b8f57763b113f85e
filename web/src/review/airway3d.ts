// The airway in 3-D at the breathing of the instant reviewed (the shape model's mode 1 at the field's b₁), with
// the camera's trajectory through it and the camera's frustum at the field's pose. Coordinates are the CT's
// (LPS mm); the camera's axes are OpenCV's (x right, y down, z along the view).

import * as THREE from "three";
import { OrbitControls } from "three/examples/jsm/controls/OrbitControls.js";

export interface ShapeModel {
  deformation: { vertices: number; triangles: number; modes: number; b_sd: number[]; file: string };
}

export class AirwayView {
  private readonly renderer: THREE.WebGLRenderer;
  private readonly scene = new THREE.Scene();
  private readonly camera: THREE.PerspectiveCamera;
  private readonly controls: OrbitControls;
  private readonly light = new THREE.DirectionalLight(0xffffff, 1.6);
  private readonly geometry = new THREE.BufferGeometry();
  private readonly positions: Float32Array;
  private readonly base: Float32Array;
  private readonly mode1: Float32Array | null;
  private readonly frustum: THREE.LineSegments;
  private b1 = Number.NaN;

  constructor(
    canvas: HTMLCanvasElement,
    model: ShapeModel,
    buffer: ArrayBuffer,
    trajectory: [number, number, number][],
  ) {
    const d = model.deformation;
    const v3 = d.vertices * 3;
    const floats = new Float32Array(buffer, 0, v3 * (2 + d.modes));
    const triangles = new Uint32Array(buffer, 4 * v3 * (2 + d.modes), d.triangles * 3);
    // The mean shape: the reference mesh plus the model's mean offset.
    this.base = new Float32Array(v3);
    for (let i = 0; i < v3; i++) this.base[i] = (floats[i] ?? 0) + (floats[v3 + i] ?? 0);
    this.mode1 = d.modes > 0 ? floats.subarray(2 * v3, 3 * v3) : null;
    this.positions = new Float32Array(this.base);
    this.geometry.setAttribute("position", new THREE.BufferAttribute(this.positions, 3));
    this.geometry.setIndex(new THREE.BufferAttribute(triangles, 1));
    this.geometry.computeVertexNormals();
    this.geometry.computeBoundingSphere();

    this.renderer = new THREE.WebGLRenderer({ canvas, antialias: true, preserveDrawingBuffer: true });
    this.renderer.setPixelRatio(window.devicePixelRatio || 1);
    const width = canvas.clientWidth || 400;
    const height = canvas.clientHeight || 300;
    this.renderer.setSize(width, height, false);
    this.scene.background = new THREE.Color(0x10141a);
    const wall = new THREE.MeshStandardMaterial({
      color: 0xd98c8c,
      roughness: 0.6,
      side: THREE.DoubleSide,
      transparent: true,
      opacity: 0.45,
      depthWrite: false,
    });
    this.scene.add(new THREE.Mesh(this.geometry, wall));
    this.scene.add(new THREE.HemisphereLight(0xffffff, 0x303040, 1.2));
    this.scene.add(this.light);

    const path = new THREE.BufferGeometry().setFromPoints(trajectory.map(([x, y, z]) => new THREE.Vector3(x, y, z)));
    this.scene.add(new THREE.Line(path, new THREE.LineBasicMaterial({ color: 0x6fc3ff })));

    // A frustum 12 mm deep with the camera's 4 : 3 picture (its apex at the camera).
    const [w, h, depth] = [6, 4.5, 12];
    const corners = [
      [-w, -h, depth],
      [w, -h, depth],
      [w, h, depth],
      [-w, h, depth],
    ] as const;
    const lines: number[] = [];
    corners.forEach((c, i) => {
      const next = corners[(i + 1) % 4] ?? c;
      lines.push(0, 0, 0, ...c, ...c, ...next);
    });
    // The picture's top edge, marked so that the roll can be seen.
    lines.push(-w / 2, -h - 2, depth, w / 2, -h - 2, depth);
    const frustumGeometry = new THREE.BufferGeometry();
    frustumGeometry.setAttribute("position", new THREE.Float32BufferAttribute(lines, 3));
    this.frustum = new THREE.LineSegments(frustumGeometry, new THREE.LineBasicMaterial({ color: 0xffe36e }));
    this.frustum.matrixAutoUpdate = false;
    this.scene.add(this.frustum);

    // LPS: seen from the patient's front (−y), head up (+z).
    const sphere = this.geometry.boundingSphere ?? new THREE.Sphere(new THREE.Vector3(), 100);
    this.camera = new THREE.PerspectiveCamera(40, width / height, 1, 5000);
    this.camera.up.set(0, 0, 1);
    this.camera.position.set(sphere.center.x, sphere.center.y - 3 * sphere.radius, sphere.center.z);
    this.controls = new OrbitControls(this.camera, canvas);
    this.controls.target.copy(sphere.center);
    this.controls.update();
    this.controls.addEventListener("change", () => this.render());
  }

  /// Deforms the airway to `b1` and places the frustum at the camera's pose (position, quaternion w x y z).
  show(b1: number, position: [number, number, number] | null, quaternion: [number, number, number, number] | null): void {
    if (b1 !== this.b1 && this.mode1) {
      for (let i = 0; i < this.positions.length; i++) this.positions[i] = (this.base[i] ?? 0) + b1 * (this.mode1[i] ?? 0);
      const attribute = this.geometry.getAttribute("position");
      attribute.needsUpdate = true;
      this.geometry.computeVertexNormals();
      this.b1 = b1;
    }
    this.frustum.visible = position !== null && quaternion !== null;
    if (position && quaternion) {
      const [w, x, y, z] = quaternion;
      this.frustum.matrix.compose(
        new THREE.Vector3(...position),
        new THREE.Quaternion(x, y, z, w),
        new THREE.Vector3(1, 1, 1),
      );
      this.frustum.matrixWorldNeedsUpdate = true;
    }
    this.render();
  }

  /// Where vertex i is now (LPS mm): for tests and for people at the console.
  vertexAt(i: number): [number, number, number] {
    return [this.positions[3 * i] ?? 0, this.positions[3 * i + 1] ?? 0, this.positions[3 * i + 2] ?? 0];
  }

  private render(): void {
    this.light.position.copy(this.camera.position);
    this.renderer.render(this.scene, this.camera);
  }
}
