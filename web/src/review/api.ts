// The parts of carina's HTTP API the review page reads and writes, typed as the server answers them
// (docs/api.md). Changes carry the log-in's CSRF token; problems (RFC 9457) become ApiProblem.

export const api = "/api/v1";

export interface Spread {
  position_mm: number;
  direction_deg: number;
  roll_sd_deg: number;
  measurements_used: string;
}

export type Field = "top" | "bottom" | "whole";

export interface Pose {
  frame: number;
  field: Field;
  time_s: number;
  mode: string;
  position: [number, number, number] | null;
  quaternion: [number, number, number, number] | null;
  roll_deg: number;
  similarity: number | null;
  quality: number | null;
  status: string;
  refusal: string | null;
  b1: number;
  spread: Spread | null;
}

export type Verdict = "accept" | "correct" | "reject" | "clear";

export const REASONS = ["blur", "bubbles", "specular", "outside_airway", "wrong_branch", "other"] as const;
export type Reason = (typeof REASONS)[number];

/// What a label says, as sent.
export interface Judgement {
  verdict: Verdict;
  roll_deg?: number;
  reasons?: Reason[];
  note?: string;
}

export interface Label extends Judgement {
  frame: number;
  field: Field;
  rater: string;
  version: number;
  mode: string;
  at: string;
}

export interface RollLimits {
  pairs: number;
  mean_deg: number;
  sd_deg: number;
  lower_deg: number;
  upper_deg: number;
}

export interface Agreement {
  raters: { rater: string; accepted: number; corrected: number; rejected: number; against_tracker: RollLimits | null }[];
  pairs: { a: string; b: string; fields: number; kappa: number | null; roll: RollLimits | null }[];
  fleiss: { fields: number; kappa: number | null } | null;
}

export interface QueueEntry {
  frame: number;
  field: Field;
  uncertainty: number;
}

export interface Queue {
  total: number;
  labelled: number;
  next: QueueEntry[];
}

export interface Job {
  id: string;
  session_id: string;
  kind: string;
  state: string;
  parameters: Record<string, unknown>;
  input_asset_ids: string[];
  result_asset_ids: string[];
  /// While a tracking job runs: the port its recording streams on (Rerun gRPC).
  live_port?: number | null;
}

export interface Asset {
  id: string;
  kind: string;
  file_name: string;
  metadata: Record<string, unknown>;
}

export interface Me {
  name: string;
  csrf_token: string | null;
}

export class ApiProblem extends Error {
  constructor(
    readonly status: number,
    readonly code: string,
    readonly detail: string,
    readonly etag: string | null,
  ) {
    super(detail);
  }
}

let csrf: string | null = null;

export function useCsrf(token: string | null): void {
  csrf = token;
}

async function problemOf(response: Response): Promise<ApiProblem> {
  let code = "unknown";
  let detail = `${response.status} ${response.statusText}`;
  try {
    const body = (await response.json()) as { code?: string; detail?: string };
    code = body.code ?? code;
    detail = body.detail ?? detail;
  } catch {
    // Not problem+json (a proxy's page): the status says enough.
  }
  return new ApiProblem(response.status, code, detail, response.headers.get("etag"));
}

export async function request(path: string, init: RequestInit = {}): Promise<Response> {
  const method = init.method ?? "GET";
  const headers = new Headers(init.headers);
  if (csrf && method !== "GET" && method !== "HEAD") headers.set("x-csrf-token", csrf);
  const response = await fetch(api + path, { ...init, headers });
  if (!response.ok) throw await problemOf(response);
  return response;
}

export async function getJson<T>(path: string): Promise<T> {
  return (await (await request(path)).json()) as T;
}

/// Every pose of one mode of a job, read a page of 2000 frames at a time.
export async function allPoses(job: string, mode: string): Promise<Pose[]> {
  const poses: Pose[] = [];
  for (let from = 0; ; from += 2000) {
    const page = await getJson<{ poses: Pose[] }>(`/jobs/${job}/poses?mode=${mode}&from=${from}&to=${from + 2000}`);
    poses.push(...page.poses);
    if (page.poses.length === 0) break;
  }
  return poses;
}

/// Saves a label against the version the page last saw (0: none yet); a stale one throws ApiProblem 412.
export async function putLabel(job: string, pose: Pose, judgement: Judgement, seen: number): Promise<Label> {
  const precondition: Record<string, string> = seen === 0 ? { "if-none-match": "*" } : { "if-match": `"v${seen}"` };
  const response = await request(`/jobs/${job}/labels/${pose.frame}/${pose.field}`, {
    method: "PUT",
    headers: { "content-type": "application/json", ...precondition },
    body: JSON.stringify({ mode: pose.mode, ...judgement }),
  });
  return (await response.json()) as Label;
}
