// The Rerun web viewer (0.36.3, the SDK's version) started in a canvas of the page's own, from the files carina
// serves under /rerun/0.36.3/: its wasm-bindgen script defines the global `wasm_bindgen`, whose WebHandle runs
// the viewer and lets the page move its time. npm has no 0.36 build of @rerun-io/web-viewer, so the page talks
// to the WebHandle directly, as that package does.

export const VIEWER_VERSION = "0.36.3";
const BASE = `/rerun/${VIEWER_VERSION}`;

/// The parts of the viewer's WebHandle the page uses (see re_viewer.js).
interface WebHandle {
  start(canvas: HTMLCanvasElement): Promise<void>;
  add_receiver(url: string): void;
  open_channel(id: string, name: string): void;
  send_rrd_to_channel(id: string, data: Uint8Array): void;
  close_channel(id: string): void;
  has_panicked(): boolean;
  panic_message(): string | undefined;
  get_active_recording_id(): string | undefined;
  set_active_recording_id(id: string): void;
  set_active_timeline(recording: string, timeline: string): void;
  get_time_for_timeline(recording: string, timeline: string): number | undefined;
  set_time_for_timeline(recording: string, timeline: string, time: number): void;
  set_playing(recording: string, playing: boolean): void;
  destroy(): void;
}

interface WasmBindgen {
  (options: { module_or_path: string }): Promise<unknown>;
  WebHandle: new (options: Record<string, unknown>) => WebHandle;
}

// Declared by re_viewer.js at its top level (`let wasm_bindgen`): a global binding, not a window property.
declare const wasm_bindgen: WasmBindgen | undefined;

let loaded: Promise<WasmBindgen> | null = null;

/// Loads the viewer's script and Wasm once per page.
function loadViewer(): Promise<WasmBindgen> {
  loaded ??= new Promise<WasmBindgen>((resolve, reject) => {
    const script = document.createElement("script");
    script.src = `${BASE}/re_viewer.js`;
    script.onerror = () => reject(new Error(`cannot load ${script.src}`));
    script.onload = () => {
      const bindgen = typeof wasm_bindgen === "undefined" ? undefined : wasm_bindgen;
      if (!bindgen) {
        reject(new Error("re_viewer.js did not define wasm_bindgen"));
        return;
      }
      bindgen({ module_or_path: `${BASE}/re_viewer_bg.wasm` }).then(() => resolve(bindgen), reject);
    };
    document.head.append(script);
  });
  return loaded;
}

/// What a page shows the viewer: a stored recording (`/api/v1/jobs/ID/recording.rrd`, which the page fetches
/// with its own log-in and hands to the viewer) or a live stream (`rerun+http://…`, which the viewer reads).
export interface ViewerSource {
  url: string;
  live: boolean;
  /// The recording's id: the job's.
  recording: string;
}

/// The live stream of a running job on carina's host, or its stored recording.
export function sourceOf(job: { id: string; state: string; live_port?: number | null }): ViewerSource {
  if (job.state === "running" && job.live_port) {
    return { url: `rerun+http://${location.hostname}:${job.live_port}/proxy`, live: true, recording: job.id };
  }
  return { url: `/api/v1/jobs/${job.id}/recording.rrd`, live: false, recording: job.id };
}

/// The viewer in `canvas`, reading `source`; `status` is told how it goes (and keeps it in data-state for tests).
export class RerunViewer {
  private handle: WebHandle | null = null;
  private wanted: number | null = null;

  constructor(
    private readonly canvas: HTMLCanvasElement,
    private readonly source: ViewerSource,
    private readonly status: HTMLElement,
  ) {}

  private say(state: string, text: string): void {
    this.status.dataset.state = state;
    this.status.textContent = text;
  }

  async start(): Promise<void> {
    this.say("loading", `loading the Rerun viewer ${VIEWER_VERSION}…`);
    const bindgen = await loadViewer();
    // A stored recording is fetched here, with the page's session, which the viewer's own fetch would not send.
    const stored = this.source.live
      ? null
      : fetch(this.source.url, { credentials: "same-origin" }).then(async (r) => {
          if (!r.ok) throw new Error(`${this.source.url}: ${r.status} ${await r.text()}`);
          return new Uint8Array(await r.arrayBuffer());
        });
    const handle = new bindgen.WebHandle({
      url: this.source.live ? [this.source.url] : [],
      hide_welcome_screen: true,
      enable_history: false,
      persist: false,
      notebook: false,
    });
    await handle.start(this.canvas);
    this.handle = handle;
    if (stored) {
      const bytes = await stored;
      handle.open_channel(this.source.recording, "recording.rrd");
      handle.send_rrd_to_channel(this.source.recording, bytes);
      handle.close_channel(this.source.recording);
    }
    this.say("started", `Rerun ${VIEWER_VERSION}: reading ${this.source.url}`);
    this.watch();
  }

  /// Waits for the recording to arrive, then keeps its time where the page asked.
  private watch(): void {
    const tick = () => {
      const handle = this.handle;
      if (!handle) return;
      if (handle.has_panicked()) {
        this.say("failed", `the Rerun viewer stopped: ${handle.panic_message() ?? "no message"}`);
        return;
      }
      const active = handle.get_active_recording_id();
      if (active === this.source.recording && this.status.dataset.state !== "ready") {
        // The page's own frame drives the viewer's time: the viewer does not play on by itself.
        handle.set_active_timeline(active, "field");
        handle.set_playing(active, false);
        this.say("ready", `Rerun ${VIEWER_VERSION}: recording ${active.slice(0, 8)} from ${this.source.url}`);
      }
      if (active === this.source.recording && this.wanted !== null) {
        handle.set_time_for_timeline(active, "field", this.wanted);
        const now = handle.get_time_for_timeline(active, "field");
        this.status.dataset.time = now === undefined ? "" : String(now);
        if (now === this.wanted) this.wanted = null;
      }
      window.setTimeout(tick, 200);
    };
    tick();
  }

  /// Moves the viewer's time to a field (the recording's `field` timeline: 2 × frame, plus 1 for a bottom field).
  showField(frame: number, field: string): void {
    this.wanted = 2 * frame + (field === "bottom" ? 1 : 0);
    const handle = this.handle;
    const active = handle?.get_active_recording_id();
    if (handle && active === this.source.recording) {
      handle.set_time_for_timeline(active, "field", this.wanted);
    }
  }
}
