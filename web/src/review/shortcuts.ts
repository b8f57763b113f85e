// The review page's keyboard shortcuts: one table, which both handles the keys and is listed on the page, so
// the list can never disagree with what the keys do.

export type Action =
  | "previous"
  | "next"
  | "back_second"
  | "forward_second"
  | "play"
  | "roll_fine_left"
  | "roll_fine_right"
  | "roll_coarse_left"
  | "roll_coarse_right"
  | "roll_reset"
  | "accept"
  | "correct"
  | "reject"
  | "clear"
  | "next_needed"
  | "undo"
  | "redo"
  | "overlay"
  | "reason";

export interface Shortcut {
  keys: string[];
  action: Action;
  says: string;
}

export const SHORTCUTS: Shortcut[] = [
  { keys: ["ArrowLeft", "ArrowRight"], action: "next", says: "previous / next field" },
  { keys: ["Shift+ArrowLeft", "Shift+ArrowRight"], action: "forward_second", says: "a second back / on" },
  { keys: ["Space"], action: "play", says: "play or pause at the video's rate" },
  { keys: ["[", "]"], action: "roll_fine_right", says: "turn the view 1° (drag the virtual view for any angle)" },
  { keys: ["{", "}"], action: "roll_coarse_right", says: "turn the view 10°" },
  { keys: ["0"], action: "roll_reset", says: "back to the tracked roll" },
  { keys: ["a"], action: "accept", says: "accept the pose as tracked" },
  { keys: ["c"], action: "correct", says: "accept with the roll as turned" },
  { keys: ["r"], action: "reject", says: "reject with the reasons ticked (1–6 tick them)" },
  { keys: ["1", "2", "3", "4", "5", "6"], action: "reason", says: "tick a reason: blur, bubbles, specular, outside the airway, wrong branch, other" },
  { keys: ["x"], action: "clear", says: "take the label back" },
  { keys: ["n"], action: "next_needed", says: "go to the next field that needs me (the tracker's least sure first)" },
  { keys: ["Ctrl+z"], action: "undo", says: "undo" },
  { keys: ["Ctrl+Shift+z", "Ctrl+y"], action: "redo", says: "redo" },
  { keys: ["o"], action: "overlay", says: "blend or edges in the overlay" },
];

/// The pairs of keys whose first goes the other way.
const BACKWARD: Partial<Record<Action, Action>> = {
  next: "previous",
  forward_second: "back_second",
  roll_fine_right: "roll_fine_left",
  roll_coarse_right: "roll_coarse_left",
};

/// The action of a key press, and its direction (−1 for the first key of a pair, +1 otherwise) or its index.
export function actionOf(event: KeyboardEvent): { action: Action; step: number } | null {
  const name = event.key === " " ? "Space" : event.key;
  const ctrl = event.ctrlKey || event.metaKey;
  // Shift is part of a printed character ("{" is Shift+[), so it is named only with Ctrl or a named key.
  const shift = event.shiftKey && (ctrl || name.length > 1) ? "Shift+" : "";
  const chord = `${ctrl ? "Ctrl+" : ""}${shift}${ctrl ? name.toLowerCase() : name}`;
  for (const shortcut of SHORTCUTS) {
    const at = shortcut.keys.indexOf(chord);
    if (at < 0) continue;
    const backward = BACKWARD[shortcut.action];
    if (backward) return { action: at === 0 ? backward : shortcut.action, step: at === 0 ? -1 : 1 };
    return { action: shortcut.action, step: shortcut.action === "reason" ? at : 0 };
  }
  return null;
}

export function listShortcuts(into: HTMLElement): void {
  into.replaceChildren(
    ...SHORTCUTS.map((s) => {
      const row = document.createElement("div");
      const keys = document.createElement("dt");
      keys.append(
        ...s.keys.flatMap((k, i) => {
          const kbd = document.createElement("kbd");
          kbd.textContent = k === "Space" ? "space" : k.replace("Arrow", "").replace("Left", "←").replace("Right", "→");
          return i === 0 ? [kbd] : [document.createTextNode(" "), kbd];
        }),
      );
      const says = document.createElement("dd");
      says.textContent = s.says;
      row.append(keys, says);
      return row;
    }),
  );
}
