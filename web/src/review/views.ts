// The video field and the virtual view at the tracked pose, and the two over each other (a blend, or the
// virtual view's edges over the video). The virtual view is rendered by the server at the roll the reviewer
// sets; while they drag, only the latest roll is asked for once the one in flight is back, so a fast drag never
// queues renders behind it.

import { api } from "./api";
import type { Pose } from "./api";

export type Overlay = "blend" | "edges";

/// A picture fetched as a blob and decoded, newest wins.
class LatestPicture {
  private wanted: string | null = null;
  private inFlight = false;
  private shownUrl: string | null = null;
  readonly bitmap: { current: ImageBitmap | null } = { current: null };

  constructor(
    private readonly img: HTMLImageElement,
    private readonly onShown: () => void,
    private readonly onProblem: (detail: string | null) => void,
  ) {}

  show(url: string): void {
    this.wanted = url;
    if (!this.inFlight) void this.next();
  }

  /// Whether the picture on screen is the one last asked for.
  settled(): boolean {
    return !this.inFlight && this.wanted === null;
  }

  private async next(): Promise<void> {
    const url = this.wanted;
    if (url === null) return;
    this.wanted = null;
    this.inFlight = true;
    try {
      const response = await fetch(url);
      if (response.status === 429) {
        // The server's render rate for one person: keep what is shown and ask again for the latest view once
        // it says there is room (a drag's intermediate views are skipped, not queued).
        const wait = Number(response.headers.get("retry-after") ?? "1");
        this.wanted ??= url;
        await new Promise((resolve) => setTimeout(resolve, Math.min(Math.max(wait, 0.1), 5) * 1000));
        this.inFlight = false;
        await this.next();
        return;
      }
      if (response.ok) {
        const blob = await response.blob();
        this.bitmap.current = await createImageBitmap(blob);
        if (this.shownUrl) URL.revokeObjectURL(this.shownUrl);
        this.shownUrl = URL.createObjectURL(blob);
        this.img.src = this.shownUrl;
        this.img.dataset.source = url;
        this.onProblem(null);
      } else {
        const problem = (await response.json().catch(() => ({}))) as { detail?: string };
        this.bitmap.current = null;
        this.img.removeAttribute("src");
        this.img.dataset.source = url;
        this.onProblem(problem.detail ?? `${response.status} ${response.statusText}`);
      }
    } finally {
      this.inFlight = false;
    }
    this.onShown();
    if (this.wanted !== null) await this.next();
  }
}

export class FieldViews {
  readonly video: LatestPicture;
  readonly virtual: LatestPicture;
  overlay: Overlay = "blend";
  opacity = 0.5;

  constructor(
    private readonly job: string,
    private readonly videoAsset: string,
    private readonly interlaced: boolean,
    videoImg: HTMLImageElement,
    virtualImg: HTMLImageElement,
    private readonly overlayCanvas: HTMLCanvasElement,
    private readonly onSettled: () => void,
    /// What the server said when a picture could not be made (null once one could), per picture.
    onProblem: (which: "video" | "virtual", detail: string | null) => void,
  ) {
    const shown = () => {
      this.drawOverlay();
      if (this.settled()) this.onSettled();
    };
    this.video = new LatestPicture(videoImg, shown, (d) => onProblem("video", d));
    this.virtual = new LatestPicture(virtualImg, shown, (d) => onProblem("virtual", d));
  }

  settled(): boolean {
    return this.video.settled() && this.virtual.settled();
  }

  /// The field of `pose`, and the virtual view turned by `rollDelta` degrees from the tracked roll.
  showField(pose: Pose): void {
    const mode = pose.field === "whole" || !this.interlaced ? "raw" : `${pose.field}_field`;
    this.video.show(`${api}/assets/${this.videoAsset}/frames/${pose.frame}?mode=${mode}&format=jpeg`);
  }

  showVirtual(pose: Pose, rollDelta: number): void {
    const query = new URLSearchParams({
      frame: String(pose.frame),
      field: pose.field,
      mode: pose.mode,
      roll: rollDelta.toFixed(2),
      width: "256",
    });
    this.virtual.show(`${api}/jobs/${this.job}/render.png?${query}`);
  }

  drawOverlay(): void {
    const canvas = this.overlayCanvas;
    const g = canvas.getContext("2d");
    const video = this.video.bitmap.current;
    const virtual = this.virtual.bitmap.current;
    if (!g) return;
    const [w, h] = [canvas.width, canvas.height];
    g.fillStyle = "#000";
    g.fillRect(0, 0, w, h);
    if (video) g.drawImage(video, 0, 0, w, h);
    if (!virtual) return;
    if (this.overlay === "blend") {
      g.globalAlpha = this.opacity;
      g.drawImage(virtual, 0, 0, w, h);
      g.globalAlpha = 1;
      return;
    }
    // Edges: the virtual view's Sobel magnitude, drawn in green where it is strong.
    const scratch = new OffscreenCanvas(virtual.width, virtual.height);
    const s = scratch.getContext("2d");
    if (!s) return;
    s.drawImage(virtual, 0, 0);
    const { data, width, height } = s.getImageData(0, 0, virtual.width, virtual.height);
    const grey = (x: number, y: number) => {
      const i = 4 * (y * width + x);
      return 0.299 * (data[i] ?? 0) + 0.587 * (data[i + 1] ?? 0) + 0.114 * (data[i + 2] ?? 0);
    };
    const edges = new ImageData(width, height);
    for (let y = 1; y < height - 1; y++) {
      for (let x = 1; x < width - 1; x++) {
        const gx =
          grey(x + 1, y - 1) + 2 * grey(x + 1, y) + grey(x + 1, y + 1) - grey(x - 1, y - 1) - 2 * grey(x - 1, y) - grey(x - 1, y + 1);
        const gy =
          grey(x - 1, y + 1) + 2 * grey(x, y + 1) + grey(x + 1, y + 1) - grey(x - 1, y - 1) - 2 * grey(x, y - 1) - grey(x + 1, y - 1);
        const magnitude = Math.min(255, Math.hypot(gx, gy));
        if (magnitude > 60) {
          const i = 4 * (y * width + x);
          edges.data[i + 1] = 255;
          edges.data[i + 3] = Math.round(magnitude * this.opacity * 2);
        }
      }
    }
    s.putImageData(edges, 0, 0);
    g.drawImage(scratch, 0, 0, w, h);
  }
}
