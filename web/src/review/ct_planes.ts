// The CT's axial, coronal and sagittal planes through the camera, with the camera marked (a ring) and its view
// direction (a line 20 mm long). The server finds where both points fall in each picture (`mark`, answered in
// `X-Mark-Pixels`), so the page needs no knowledge of the volume's geometry.

import { api } from "./api";
import type { Pose } from "./api";

const PLANES = ["axial", "coronal", "sagittal"] as const;

/// The view direction of a camera (OpenCV axes: z along the view) with rotation w x y z, in the CT.
export function viewDirection([w, x, y, z]: [number, number, number, number]): [number, number, number] {
  // The third column of the rotation matrix.
  return [2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)];
}

export class CtPlanes {
  private generation = 0;

  constructor(
    private readonly ctAsset: string,
    private readonly canvases: HTMLCanvasElement[],
  ) {}

  async show(pose: Pose): Promise<void> {
    const generation = ++this.generation;
    const { position, quaternion } = pose;
    if (!position || !quaternion) return;
    const d = viewDirection(quaternion);
    const ahead = position.map((p, k) => p + 20 * (d[k] ?? 0));
    const point = (p: number[]) => p.map((v) => v.toFixed(2)).join(",");
    await Promise.all(
      PLANES.map(async (plane, k) => {
        const canvas = this.canvases[k];
        if (!canvas) return;
        const query = new URLSearchParams({
          plane,
          world: point(position),
          window: "lung",
          mark: `${point(position)};${point(ahead)}`,
        });
        const response = await fetch(`${api}/assets/${this.ctAsset}/slice.png?${query}`);
        if (!response.ok || generation !== this.generation) return;
        const marks = (response.headers.get("x-mark-pixels") ?? "")
          .split(";")
          .map((m) => m.split(",").map(Number));
        const picture = await createImageBitmap(await response.blob());
        if (generation !== this.generation) return;
        canvas.width = picture.width;
        canvas.height = picture.height;
        const g = canvas.getContext("2d");
        if (!g) return;
        g.drawImage(picture, 0, 0);
        const [at, toward] = marks;
        if (!at || at.length !== 2 || !toward || toward.length !== 2) return;
        const [cx = 0, cy = 0] = at;
        const [tx = 0, ty = 0] = toward;
        g.strokeStyle = "#ffe36e";
        g.lineWidth = Math.max(1.5, picture.width / 200);
        g.beginPath();
        g.arc(cx, cy, Math.max(4, picture.width / 60), 0, 2 * Math.PI);
        g.moveTo(cx, cy);
        g.lineTo(tx, ty);
        g.stroke();
        canvas.dataset.mark = `${cx.toFixed(1)},${cy.toFixed(1)}`;
      }),
    );
  }
}
