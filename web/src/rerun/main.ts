// A job's recording in the Rerun viewer, page-wide (rerun.html?job=ID): live from the job's own gRPC stream
// while it tracks, from its stored recording once it has finished.

import { ApiProblem, getJson } from "../review/api";
import type { Job, Me } from "../review/api";
import { RerunViewer, sourceOf } from "./viewer";

async function start(): Promise<void> {
  const status = document.querySelector<HTMLElement>("#rerun-status");
  const canvas = document.querySelector<HTMLCanvasElement>("#rerun-canvas");
  if (!status || !canvas) throw new Error("the page has no viewer");
  const jobId = new URLSearchParams(location.search).get("job");
  if (!jobId) throw new Error("open this page from a tracking job: rerun.html?job=ID");
  try {
    await getJson<Me>("/me");
  } catch (e) {
    if (e instanceof ApiProblem && e.status === 401) {
      location.href = `/login.html?next=${encodeURIComponent(location.pathname + location.search)}`;
      return;
    }
    throw e;
  }
  const job = await getJson<Job>(`/jobs/${jobId}`);
  const title = document.querySelector("#title");
  const live = job.state === "running" && Boolean(job.live_port);
  if (title) title.textContent = `${job.kind} ${job.id.slice(0, 8)} · ${live ? "live" : job.state}`;
  if (!live && job.state !== "succeeded") {
    status.dataset.state = "failed";
    status.textContent = `job ${job.id} is ${job.state} and streams nothing: its recording is there once it has succeeded`;
    return;
  }
  await new RerunViewer(canvas, sourceOf(job), status).start();
}

start().catch((e: unknown) => {
  const status = document.querySelector<HTMLElement>("#rerun-status");
  if (status) {
    status.dataset.state = "failed";
    status.textContent = e instanceof Error ? e.message : String(e);
  }
});
