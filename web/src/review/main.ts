// The review page of one tracked video (review.html?job=ID): the video field beside the virtual view at the
// tracked pose and the two over each other, the CT's planes through the camera, the airway in 3-D at the
// instant's breathing, and the timeline of the tracker's doubts and the labels. The reviewer turns the view
// about its axis, accepts, corrects or rejects each field, and the label is saved as they make it.

import type { Agreement, Asset, Job, Judgement, Me, Pose, Queue, Reason } from "./api";
import { ApiProblem, REASONS, allPoses, getJson, request, useCsrf } from "./api";
import { AirwayView } from "./airway3d";
import type { ShapeModel } from "./airway3d";
import { CtPlanes } from "./ct_planes";
import { LabelBook } from "./labels";
import type { SaveOutcome } from "./labels";
import { actionOf, listShortcuts } from "./shortcuts";
import { Timeline, VERDICT_COLOURS, emStatus } from "./timeline";
import { FieldViews } from "./views";
import { RerunViewer, sourceOf } from "../rerun/viewer";

const $ = <T extends HTMLElement>(selector: string): T => {
  const element = document.querySelector<T>(selector);
  if (!element) throw new Error(`the page has no ${selector}`);
  return element;
};

/// An angle in degrees wrapped into (−180°, 180°], as the server keeps rolls.
export const wrapDegrees = (degrees: number): number => {
  const wrapped = ((degrees % 360) + 360) % 360;
  return wrapped > 180 ? wrapped - 360 : wrapped;
};

const signed = (v: number, digits = 1): string => `${v >= 0 ? "+" : "−"}${Math.abs(v).toFixed(digits)}`;

interface ReviewState {
  job: Job;
  poses: Pose[];
  index: number;
  /// The turn from the tracked roll the reviewer has set for the field shown, degrees.
  rollDelta: number;
  reasons: Set<Reason>;
  playing: number | null;
  fps: number;
}

async function assetsOf(job: Job): Promise<{ inputs: Asset[]; session: Asset[] }> {
  const inputs = await Promise.all(job.input_asset_ids.map((id) => getJson<Asset>(`/assets/${id}`)));
  const session = await getJson<{ items: Asset[] }>(`/sessions/${job.session_id}/assets?limit=500`);
  return { inputs, session: session.items };
}

function fpsOf(video: Asset): number {
  const format = video.metadata["format"] as { fps?: number } | undefined;
  return format?.fps && format.fps > 0 ? format.fps : 25;
}

async function start(): Promise<void> {
  const jobId = new URLSearchParams(location.search).get("job");
  if (!jobId) throw new Error("open this page from a tracked video's job: review.html?job=ID");
  let me: Me;
  try {
    me = await getJson<Me>("/me");
  } catch (e) {
    if (e instanceof ApiProblem && e.status === 401) {
      location.href = `/login.html?next=${encodeURIComponent(location.pathname + location.search)}`;
      return;
    }
    throw e;
  }
  useCsrf(me.csrf_token);
  $("#rater").textContent = me.name;
  const job = await getJson<Job>(`/jobs/${jobId}`);
  const mode = job.kind === "register-video" ? "e" : "f";
  const [poses, { inputs, session }] = await Promise.all([allPoses(jobId, mode), assetsOf(job)]);
  if (poses.length === 0) throw new Error(`job ${jobId} stored no poses of mode ${mode}`);
  const video = inputs.find((a) => a.kind === "video");
  if (!video) throw new Error(`job ${jobId} has no video among its inputs`);
  const interlaced = Boolean((video.metadata["format"] as { interlaced?: boolean } | undefined)?.interlaced);
  $("#title").textContent = `${video.file_name} · ${job.kind} ${job.id.slice(0, 8)}`;
  $<HTMLAnchorElement>("#export-csv").href = `/api/v1/jobs/${jobId}/labels.csv`;
  $<HTMLAnchorElement>("#export-plus").href = `/api/v1/jobs/${jobId}/labels.seq.mha`;

  const state: ReviewState = { job, poses, index: 0, rollDelta: 0, reasons: new Set(), playing: null, fps: fpsOf(video) };
  const book = new LabelBook(jobId, me.name);
  await book.load();

  const pose = (): Pose => {
    const p = state.poses[state.index];
    if (!p) throw new Error("no field at the timeline's position");
    return p;
  };
  const status = $("#status");
  const say = (text: string, kind: "ok" | "conflict" | "error" = "ok") => {
    status.textContent = text;
    status.dataset.kind = kind;
  };

  const views = new FieldViews(
    jobId,
    video.id,
    interlaced,
    $<HTMLImageElement>("#video-field"),
    $<HTMLImageElement>("#virtual-view"),
    $<HTMLCanvasElement>("#overlay"),
    () => {
      document.body.dataset.settled = `${state.index}:${state.rollDelta.toFixed(2)}`;
    },
    (which, detail) => {
      const box = $(which === "video" ? "#video-problem" : "#virtual-problem");
      box.textContent = detail ?? "";
      box.hidden = detail === null;
    },
  );
  const ct = session.find((a) => a.kind === "ct_volume" && !("source_asset" in a.metadata));
  const planes = ct ? new CtPlanes(ct.id, [$("#plane-axial"), $("#plane-coronal"), $("#plane-sagittal")]) : null;
  if (!ct) $("#planes").dataset.missing = "the session has no CT volume";

  let airway: AirwayView | null = null;
  const shapeJson = inputs.find((a) => a.kind === "shape_model" && a.file_name.endsWith("shape_model.json"));
  const shapeBin = inputs.find((a) => a.kind === "shape_model" && a.file_name.endsWith(".bin"));
  if (shapeJson && shapeBin) {
    const [model, buffer] = await Promise.all([
      request(`/assets/${shapeJson.id}/content`).then((r) => r.json() as Promise<ShapeModel>),
      request(`/assets/${shapeBin.id}/content`).then((r) => r.arrayBuffer()),
    ]);
    const trajectory = poses.flatMap((p) => (p.position ? [p.position] : []));
    airway = new AirwayView($<HTMLCanvasElement>("#review-airway"), model, buffer, trajectory);
    (window as unknown as { carinaReview: unknown }).carinaReview = { airway };
  }

  let rerun: RerunViewer | null = null;
  // Only a track writes a recording for Rerun.
  $("#rerun").hidden = job.kind === "register-video";
  $("#rerun-open").addEventListener("click", () => {
    if (rerun) return;
    const canvas = $<HTMLCanvasElement>("#rerun-canvas");
    canvas.hidden = false;
    $<HTMLButtonElement>("#rerun-open").disabled = true;
    rerun = new RerunViewer(canvas, sourceOf(state.job), $("#rerun-status"));
    rerun.showField(pose().frame, pose().field);
    rerun.start().catch((e: unknown) => {
      $("#rerun-status").dataset.state = "failed";
      $("#rerun-status").textContent = `the Rerun viewer did not start: ${e instanceof Error ? e.message : String(e)}`;
    });
  });

  const timeline = new Timeline($<HTMLCanvasElement>("#timeline"), (i) => go(i));
  const drawTimeline = () =>
    timeline.draw({
      poses: state.poses,
      current: state.index,
      mine: (p) => book.current(p.frame, p.field),
      others: (p) => book.others.get(`${p.frame}/${p.field}`) ?? [],
    });

  const showRoll = () => {
    const p = pose();
    const roll = wrapDegrees(p.roll_deg + state.rollDelta);
    $("#roll").textContent = `roll ${signed(roll)}° (tracked ${signed(p.roll_deg)}°, turned ${signed(state.rollDelta)}°)`;
    $("#roll").dataset.roll = roll.toFixed(3);
  };

  const showLabel = () => {
    const p = pose();
    const label = book.current(p.frame, p.field);
    const box = $("#label");
    if (!label) {
      box.textContent = "not labelled by you";
      box.style.borderColor = "#555";
    } else {
      const detail =
        label.verdict === "correct"
          ? ` to ${signed(label.roll_deg ?? 0)}°`
          : label.verdict === "reject"
            ? `: ${(label.reasons ?? []).join(", ").replaceAll("_", " ")}${label.note ? ` (${label.note})` : ""}`
            : "";
      box.textContent = `${label.verdict}${detail} · version ${label.version}`;
      box.style.borderColor = VERDICT_COLOURS[label.verdict] ?? "#555";
    }
    box.dataset.verdict = label?.verdict ?? "";
    const others = book.others.get(`${p.frame}/${p.field}`) ?? [];
    $("#others").textContent = others.length
      ? `others: ${others.map((l) => `${l.rater} ${l.verdict}${l.verdict === "correct" ? ` ${signed(l.roll_deg ?? 0)}°` : ""}`).join("; ")}`
      : "";
    $<HTMLButtonElement>("#undo").disabled = !book.canUndo();
    $<HTMLButtonElement>("#redo").disabled = !book.canRedo();
  };

  const showReasons = () => {
    document.querySelectorAll<HTMLInputElement>("#reasons input[type=checkbox]").forEach((box) => {
      box.checked = state.reasons.has(box.value as Reason);
    });
  };

  const showField = () => {
    const p = pose();
    $("#where").textContent = `frame ${p.frame} · ${p.field} field · ${p.time_s.toFixed(3)} s · field ${state.index + 1} of ${state.poses.length}`;
    const spread = p.spread ? `roll spread ${p.spread.roll_sd_deg.toFixed(1)}° · ` : "";
    const em = emStatus(p);
    $("#doubts").textContent = `${spread}similarity ${p.similarity?.toFixed(3) ?? "–"} · ${p.status}${p.refusal ? ` (${p.refusal})` : ""}${em ? ` · EM ${em}` : ""}`;
    views.showField(p);
    views.showVirtual(p, state.rollDelta);
    showRoll();
    showLabel();
    drawTimeline();
    airway?.show(p.b1, p.position, p.quaternion);
    void planes?.show(p);
    rerun?.showField(p.frame, p.field);
  };

  const go = (index: number) => {
    state.index = Math.max(0, Math.min(state.poses.length - 1, index));
    const label = book.current(pose().frame, pose().field);
    // A corrected field opens at its corrected roll.
    state.rollDelta = label?.verdict === "correct" ? wrapDegrees((label.roll_deg ?? 0) - pose().roll_deg) : 0;
    state.reasons = new Set(label?.verdict === "reject" ? (label.reasons ?? []) : []);
    $<HTMLInputElement>("#note").value = label?.verdict === "reject" ? (label.note ?? "") : "";
    showReasons();
    showField();
    // The address names the field, so that a reload or a shared link opens it.
    history.replaceState(null, "", `#${pose().frame}/${pose().field}`);
  };

  const turn = (degrees: number) => {
    state.rollDelta = wrapDegrees(state.rollDelta + degrees);
    views.showVirtual(pose(), state.rollDelta);
    showRoll();
  };

  const refreshProgress = async () => {
    const [queue, agreement] = await Promise.all([
      getJson<Queue>(`/jobs/${jobId}/review-queue?mode=${mode}&every=${everyN()}&limit=500`),
      getJson<Agreement>(`/jobs/${jobId}/agreement`),
    ]);
    $("#progress").textContent = `${queue.labelled} of ${queue.total} fields labelled${everyN() > 1 ? ` (every ${everyN()}th frame)` : ""}`;
    $<HTMLProgressElement>("#progress-bar").value = queue.total ? queue.labelled / queue.total : 0;
    showAgreement(agreement);
    return queue;
  };

  const outcome = async (made: Promise<SaveOutcome>, what: string) => {
    try {
      const result = await made;
      if ("saved" in result) say(`saved: ${what} (version ${result.saved.version})`);
      else {
        const theirs = result.conflict;
        say(
          `not saved: this field was labelled elsewhere meanwhile (${theirs ? `${theirs.verdict}, version ${theirs.version}` : "cleared"}); that label is shown now — label again to replace it`,
          "conflict",
        );
        go(state.index);
      }
    } catch (e) {
      say(`not saved: ${e instanceof Error ? e.message : String(e)}`, "error");
    }
    showLabel();
    drawTimeline();
    await refreshProgress().catch(() => undefined);
  };

  const label = (judgement: Judgement, what: string) => outcome(book.label(pose(), judgement), what);
  const accept = () => label({ verdict: "accept" }, `frame ${pose().frame} accepted`);
  const correct = () => {
    const roll = wrapDegrees(pose().roll_deg + state.rollDelta);
    return label({ verdict: "correct", roll_deg: Number(roll.toFixed(3)) }, `frame ${pose().frame} corrected to ${signed(roll)}°`);
  };
  const reject = () => {
    const reasons = REASONS.filter((r) => state.reasons.has(r));
    const note = $<HTMLInputElement>("#note").value.trim();
    if (reasons.length === 0) {
      say("tick at least one reason (keys 1–6) to reject", "error");
      return Promise.resolve();
    }
    if (reasons.includes("other") && !note) {
      say("say what the other reason is in the note", "error");
      $<HTMLInputElement>("#note").focus();
      return Promise.resolve();
    }
    return label({ verdict: "reject", reasons, note }, `frame ${pose().frame} rejected`);
  };
  const clear = () => label({ verdict: "clear" }, `frame ${pose().frame}'s label taken back`);
  const undoRedo = async (which: "undo" | "redo") => {
    const done = await (which === "undo" ? book.undo() : book.redo());
    if (!done) return;
    const at = state.poses.findIndex((p) => p.frame === done.pose.frame && p.field === done.pose.field);
    if (at >= 0) go(at);
    await outcome(Promise.resolve(done.outcome), `${which} on frame ${done.pose.frame}`);
  };
  const everyN = () => Math.max(1, Number($<HTMLInputElement>("#every").value) || 1);
  const nextNeeded = async () => {
    const queue = await refreshProgress();
    const next = queue.next[0];
    if (!next) {
      say("nothing left to label in this sample");
      return;
    }
    const at = state.poses.findIndex((p) => p.frame === next.frame && p.field === next.field);
    if (at >= 0) go(at);
  };
  const play = () => {
    if (state.playing !== null) {
      clearInterval(state.playing);
      state.playing = null;
      $("#play").textContent = "Play";
      return;
    }
    $("#play").textContent = "Pause";
    // One frame per frame time: the first field of each frame.
    state.playing = window.setInterval(() => {
      let i = state.index + 1;
      while (i < state.poses.length && state.poses[i]?.frame === pose().frame) i++;
      if (i >= state.poses.length) {
        play();
        return;
      }
      go(i);
    }, 1000 / state.fps);
  };
  const stepSecond = (sign: number) => {
    const target = pose().time_s + sign;
    const at = state.poses.findIndex((p) => p.time_s >= target);
    go(sign > 0 ? (at < 0 ? state.poses.length - 1 : at) : Math.max(0, at));
  };

  // Drag in the virtual view to turn it about its axis: half a degree per pixel.
  const virtual = $("#virtual-stack");
  let dragFrom: number | null = null;
  virtual.addEventListener("pointerdown", (e) => {
    dragFrom = e.clientX;
    virtual.setPointerCapture(e.pointerId);
  });
  virtual.addEventListener("pointermove", (e) => {
    if (dragFrom === null) return;
    const dx = e.clientX - dragFrom;
    dragFrom = e.clientX;
    if (dx !== 0) turn(dx * 0.5);
  });
  const endDrag = () => {
    dragFrom = null;
  };
  virtual.addEventListener("pointerup", endDrag);
  virtual.addEventListener("pointercancel", endDrag);

  $("#accept").addEventListener("click", () => void accept());
  $("#correct").addEventListener("click", () => void correct());
  $("#reject").addEventListener("click", () => void reject());
  $("#clear").addEventListener("click", () => void clear());
  $("#undo").addEventListener("click", () => void undoRedo("undo"));
  $("#redo").addEventListener("click", () => void undoRedo("redo"));
  $("#next-needed").addEventListener("click", () => void nextNeeded());
  $("#play").addEventListener("click", play);
  $("#re-track").addEventListener("click", () => {
    void request(`/jobs/${jobId}/re-track`, { method: "POST" })
      .then((r) => r.json() as Promise<Job>)
      .then((queued) => {
        status.replaceChildren(`re-track queued through your accepted fields: its review page is `);
        const link = document.createElement("a");
        link.href = `review.html?job=${queued.id}`;
        link.textContent = `job ${queued.id.slice(0, 8)}`;
        status.append(link, " once it has succeeded");
        status.dataset.kind = "ok";
      })
      .catch((e: unknown) => say(`no re-track: ${e instanceof Error ? e.message : String(e)}`, "error"));
  });
  $("#every").addEventListener("change", () => void refreshProgress());
  $<HTMLSelectElement>("#overlay-kind").addEventListener("change", (e) => {
    views.overlay = (e.target as HTMLSelectElement).value === "edges" ? "edges" : "blend";
    views.drawOverlay();
  });
  $<HTMLInputElement>("#opacity").addEventListener("input", (e) => {
    views.opacity = Number((e.target as HTMLInputElement).value);
    views.drawOverlay();
  });
  const reasonsBox = $("#reasons");
  reasonsBox.replaceChildren(
    ...REASONS.map((reason, i) => {
      const item = document.createElement("label");
      const box = document.createElement("input");
      box.type = "checkbox";
      box.value = reason;
      box.addEventListener("change", () => {
        if (box.checked) state.reasons.add(reason);
        else state.reasons.delete(reason);
      });
      item.append(box, ` ${i + 1} ${reason.replaceAll("_", " ")}`);
      return item;
    }),
  );
  listShortcuts($("#shortcuts"));

  // Caught on the way down, before the Rerun viewer's canvas (which takes the focus and keeps its keys to
  // itself) can: the page's keys move the page, and the viewer's time follows.
  window.addEventListener("keydown", (event) => {
    if (event.target instanceof HTMLInputElement && event.target.type === "text") {
      if (event.key === "Enter") void reject();
      if (event.key === "Escape") event.target.blur();
      return;
    }
    const found = actionOf(event);
    if (!found) return;
    event.preventDefault();
    event.stopPropagation();
    const { action, step } = found;
    switch (action) {
      case "previous":
      case "next":
        go(state.index + step);
        break;
      case "back_second":
      case "forward_second":
        stepSecond(step);
        break;
      case "play":
        play();
        break;
      case "roll_fine_left":
      case "roll_fine_right":
        turn(step);
        break;
      case "roll_coarse_left":
      case "roll_coarse_right":
        turn(10 * step);
        break;
      case "roll_reset":
        turn(-state.rollDelta);
        break;
      case "accept":
        void accept();
        break;
      case "correct":
        void correct();
        break;
      case "reject":
        void reject();
        break;
      case "clear":
        void clear();
        break;
      case "next_needed":
        void nextNeeded();
        break;
      case "undo":
        void undoRedo("undo");
        break;
      case "redo":
        void undoRedo("redo");
        break;
      case "overlay": {
        const select = $<HTMLSelectElement>("#overlay-kind");
        select.value = select.value === "edges" ? "blend" : "edges";
        select.dispatchEvent(new Event("change"));
        break;
      }
      case "reason": {
        const reason = REASONS[step];
        if (!reason) break;
        if (state.reasons.has(reason)) state.reasons.delete(reason);
        else state.reasons.add(reason);
        showReasons();
        if (reason === "other") $<HTMLInputElement>("#note").focus();
        break;
      }
    }
  }, { capture: true });
  window.addEventListener("resize", drawTimeline);

  // The page opens on the field the address names (#frame/field), else the first.
  const named = () => {
    const [frame, field] = location.hash.slice(1).split("/");
    return state.poses.findIndex((p) => String(p.frame) === frame && p.field === field);
  };
  window.addEventListener("hashchange", () => {
    const at = named();
    if (at >= 0 && at !== state.index) go(at);
  });
  go(Math.max(0, named()));
  await refreshProgress();
  document.body.dataset.ready = "true";
}

function showAgreement(agreement: Agreement): void {
  const limits = (l: { mean_deg: number; lower_deg: number; upper_deg: number; pairs: number } | null) =>
    l ? `${signed(l.mean_deg)}° (95 % ${signed(l.lower_deg)}° to ${signed(l.upper_deg)}°, n = ${l.pairs})` : "–";
  const kappa = (k: number | null) => (k === null ? "undefined" : k.toFixed(2));
  const rows: string[][] = [
    ...agreement.raters.map((r) => [
      r.rater,
      `${r.accepted} accepted, ${r.corrected} corrected, ${r.rejected} rejected`,
      `roll − tracker's: ${limits(r.against_tracker)}`,
    ]),
    ...agreement.pairs.map((p) => [`${p.a} · ${p.b}`, `κ ${kappa(p.kappa)} over ${p.fields} fields`, `roll ${p.a} − ${p.b}: ${limits(p.roll)}`]),
  ];
  if (agreement.fleiss) rows.push(["all raters", `Fleiss' κ ${kappa(agreement.fleiss.kappa)} over ${agreement.fleiss.fields} fields`, ""]);
  const table = $("#agreement");
  table.replaceChildren(
    ...rows.map((cells) => {
      const tr = document.createElement("tr");
      tr.append(
        ...cells.map((c) => {
          const td = document.createElement("td");
          td.textContent = c;
          return td;
        }),
      );
      return tr;
    }),
  );
  if (rows.length === 0) table.textContent = "no labels yet";
}

start().catch((e: unknown) => {
  const box = document.querySelector("#status");
  if (box) {
    box.textContent = e instanceof Error ? e.message : String(e);
    (box as HTMLElement).dataset.kind = "error";
  }
  document.body.dataset.ready = "failed";
});
