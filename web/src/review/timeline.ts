// The timeline under the views: one column per video field, in time order. Rows, top to bottom: the tracker's
// roll spread (line) and similarity (line), the EM measurement's status, fields refused or damaged, and the
// labels (the reviewer's own, then everyone else's). A click moves to the field under the pointer.

import type { Label, Pose } from "./api";
import { fieldKey } from "./labels";

export const VERDICT_COLOURS: Record<string, string> = {
  accept: "#4caf50",
  correct: "#42a5f5",
  reject: "#ef5350",
};

const EM_COLOURS: Record<string, string> = {
  used: "#4caf50",
  widened: "#ffca28",
  flagged: "#ff7043",
  missing: "#757575",
};

/// The EM part of a track's `measurements_used` (`em=used;image=…`), or null for a registration's pose.
export function emStatus(pose: Pose): string | null {
  const part = pose.spread?.measurements_used.split(";").find((p) => p.startsWith("em="));
  return part ? part.slice(3) : null;
}

export interface TimelineData {
  poses: Pose[];
  mine: (pose: Pose) => Label | null;
  others: (pose: Pose) => Label[];
  current: number;
}

export class Timeline {
  private data: TimelineData | null = null;

  constructor(
    private readonly canvas: HTMLCanvasElement,
    onPick: (index: number) => void,
  ) {
    canvas.addEventListener("click", (event) => {
      if (!this.data) return;
      const box = canvas.getBoundingClientRect();
      const x = (event.clientX - box.left) / box.width;
      const n = this.data.poses.length;
      onPick(Math.max(0, Math.min(n - 1, Math.floor(x * n))));
    });
  }

  draw(data: TimelineData): void {
    this.data = data;
    const canvas = this.canvas;
    const width = canvas.clientWidth || 900;
    const height = canvas.clientHeight || 120;
    const scale = window.devicePixelRatio || 1;
    canvas.width = Math.round(width * scale);
    canvas.height = Math.round(height * scale);
    const g = canvas.getContext("2d");
    if (!g) return;
    g.setTransform(scale, 0, 0, scale, 0, 0);
    g.fillStyle = "#10141a";
    g.fillRect(0, 0, width, height);
    const n = data.poses.length;
    if (n === 0) return;
    const column = width / n;
    const x = (i: number) => (i + 0.5) * column;
    // Rows: curves 0–60, EM 64–72, refused 76–84, mine 88–100, others 104–116.
    const curves = { top: 4, bottom: 60 };
    const maxSpread = Math.max(1, ...data.poses.map((p) => p.spread?.roll_sd_deg ?? 0));
    const line = (value: (p: Pose) => number | null, colour: string) => {
      g.strokeStyle = colour;
      g.lineWidth = 1.5;
      g.beginPath();
      let open = false;
      data.poses.forEach((p, i) => {
        const v = value(p);
        if (v === null) {
          open = false;
          return;
        }
        const y = curves.bottom - v * (curves.bottom - curves.top);
        if (open) g.lineTo(x(i), y);
        else g.moveTo(x(i), y);
        open = true;
      });
      g.stroke();
    };
    line((p) => (p.spread ? p.spread.roll_sd_deg / maxSpread : null), "#ffb74d");
    line((p) => p.similarity, "#80cbc4");
    const band = (top: number, h: number, colour: (p: Pose) => string | null) => {
      data.poses.forEach((p, i) => {
        const c = colour(p);
        if (!c) return;
        g.fillStyle = c;
        g.fillRect(i * column, top, Math.max(1, column - 0.5), h);
      });
    };
    band(64, 8, (p) => EM_COLOURS[emStatus(p) ?? ""] ?? null);
    band(76, 8, (p) => (p.status === "refused" ? "#ef5350" : p.refusal ? "#ff8a65" : null));
    band(88, 12, (p) => VERDICT_COLOURS[data.mine(p)?.verdict ?? ""] ?? null);
    band(104, 12, (p) => {
      const others = data.others(p);
      if (others.length === 0) return null;
      return others.every((l) => l.verdict === "reject") ? "#b71c1c" : "#9e9e9e";
    });
    // The field reviewed.
    g.strokeStyle = "#ffffff";
    g.lineWidth = 2;
    g.strokeRect(data.current * column + 1, 1, Math.max(2, column - 2), height - 2);
  }
}

/// The pose's key for label lookups.
export const keyOf = (pose: Pose): string => fieldKey(pose.frame, pose.field);
