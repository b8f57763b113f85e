// The reviewer's own labels of the job's fields, saved as they are made, with undo and redo. Every save is a
// new version on the server (nothing is overwritten there either): undo saves the label as it was before the
// change, redo saves the change again. Each save is made against the version this page last saw, so an edit
// from another tab or browser is never overwritten unseen: the server answers 412, and the page takes the
// other edit as the current value and says so.

import type { Field, Judgement, Label, Pose } from "./api";
import { ApiProblem, getJson, putLabel } from "./api";

export const fieldKey = (frame: number, field: Field): string => `${frame}/${field}`;

interface Change {
  pose: Pose;
  before: Judgement | null;
  after: Judgement;
}

export type SaveOutcome = { saved: Label } | { conflict: Label | null };

function judgementOf(label: Label): Judgement {
  const judgement: Judgement = { verdict: label.verdict };
  if (label.roll_deg !== undefined && label.roll_deg !== null) judgement.roll_deg = label.roll_deg;
  if (label.reasons && label.reasons.length > 0) judgement.reasons = label.reasons;
  if (label.note) judgement.note = label.note;
  return judgement;
}

export class LabelBook {
  /// The current label of each field (a cleared one included: its version counts for the next save).
  readonly mine = new Map<string, Label>();
  /// Everyone else's current labels, by field.
  readonly others = new Map<string, Label[]>();
  private readonly undoStack: Change[] = [];
  private readonly redoStack: Change[] = [];

  constructor(
    readonly job: string,
    readonly me: string,
  ) {}

  async load(): Promise<void> {
    const everyone = await getJson<Label[]>(`/jobs/${this.job}/labels?rater=all`);
    this.mine.clear();
    this.others.clear();
    for (const label of everyone) {
      const key = fieldKey(label.frame, label.field);
      if (label.rater === this.me) this.mine.set(key, label);
      else if (label.verdict !== "clear") this.others.set(key, [...(this.others.get(key) ?? []), label]);
    }
  }

  /// The field's current label, unless it was cleared.
  current(frame: number, field: Field): Label | null {
    const label = this.mine.get(fieldKey(frame, field));
    return label && label.verdict !== "clear" ? label : null;
  }

  canUndo(): boolean {
    return this.undoStack.length > 0;
  }

  canRedo(): boolean {
    return this.redoStack.length > 0;
  }

  /// Labels a field as the reviewer.
  async label(pose: Pose, judgement: Judgement): Promise<SaveOutcome> {
    const before = this.current(pose.frame, pose.field);
    const outcome = await this.save(pose, judgement);
    if ("saved" in outcome) {
      this.undoStack.push({ pose, before: before ? judgementOf(before) : null, after: judgement });
      this.redoStack.length = 0;
    }
    return outcome;
  }

  /// Takes the last change back; null when there is none.
  async undo(): Promise<{ pose: Pose; outcome: SaveOutcome } | null> {
    const change = this.undoStack.pop();
    if (!change) return null;
    const outcome = await this.save(change.pose, change.before ?? { verdict: "clear" });
    if ("saved" in outcome) this.redoStack.push(change);
    return { pose: change.pose, outcome };
  }

  async redo(): Promise<{ pose: Pose; outcome: SaveOutcome } | null> {
    const change = this.redoStack.pop();
    if (!change) return null;
    const outcome = await this.save(change.pose, change.after);
    if ("saved" in outcome) this.undoStack.push(change);
    return { pose: change.pose, outcome };
  }

  private async save(pose: Pose, judgement: Judgement): Promise<SaveOutcome> {
    const key = fieldKey(pose.frame, pose.field);
    const seen = this.mine.get(key)?.version ?? 0;
    try {
      const saved = await putLabel(this.job, pose, judgement, seen);
      this.mine.set(key, saved);
      return { saved };
    } catch (e) {
      if (!(e instanceof ApiProblem) || e.status !== 412) throw e;
      // Someone (another tab of this reviewer) saved first: their version is now the current one.
      const history = await getJson<Label[]>(`/jobs/${this.job}/labels/${pose.frame}/${pose.field}/history`);
      const latest = history.filter((l) => l.rater === this.me).at(-1) ?? null;
      if (latest) this.mine.set(key, latest);
      // The stacks describe edits made over a value that is no longer current.
      this.undoStack.length = 0;
      this.redoStack.length = 0;
      return { conflict: latest };
    }
  }
}
