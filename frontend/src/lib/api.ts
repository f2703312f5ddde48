// The dashboard's API client: typed by schema.d.ts, which openapi-typescript generates from the server's
// OpenAPI schema (src/lib/openapi.json, written by `btfscan openapi`); a test fails when either is stale.
import { answered, unanswered } from "./connection.svelte";
import { apiKey } from "./key";
import type { components } from "./schema";

type S = components["schemas"];
export type Rig = S["RigOut"];
export type Job = S["JobOut"];
export type JobIn = S["JobIn"];
export type Scan = S["ScanOut"];
export type ScanPage = S["ScanPage"];
export type Sample = S["SampleOut"];
export type Me = S["MeOut"];
export type Estimate = S["EstimateOut"];
export type Command = S["CommandOut"];
export type Evaluation = S["EvaluationOut"];
export type Reconstruction = S["ReconstructionOut"];
export type Plan = S["PlanIn"];
export type JobPlan = S["JobPlanOut"];
export type LogEvent = S["EventOut"];
export type ApiKeyRow = S["KeyOut"];
export type NewKey = S["NewKeyOut"];

/** The server's refusal: its message, the HTTP status and the request field at fault. */
export class ApiError extends Error {
  constructor(
    public status: number,
    message: string,
    public field: string | null = null,
  ) {
    super(message);
  }
}

// Requests wait for the key check (session.svelte.ts) so that a refused key is dropped before any view asks
// with it; `signal` abandons a request (the form's Cancel).
let keyChecked: Promise<unknown> = Promise.resolve();
const KEY_CHECK = ["/api/me", "/api/session"]; // the check itself
let onRefused: () => void = () => {};
export function afterKeyCheck(check: Promise<unknown>): void {
  keyChecked = check.catch(() => undefined);
}
export function whenKeyRefused(f: () => void): void {
  onRefused = f;
}

async function call<T>(method: string, path: string, body?: unknown, signal?: AbortSignal): Promise<T> {
  const checking = KEY_CHECK.includes(path);
  if (!checking) await keyChecked;
  const headers: Record<string, string> = {};
  const key = apiKey();
  if (key) headers.Authorization = `Bearer ${key}`;
  if (body !== undefined) headers["Content-Type"] = "application/json";
  let r: Response;
  try {
    r = await fetch(path, { method, headers, body: body === undefined ? undefined : JSON.stringify(body), signal });
  } catch (e) {
    if (signal?.aborted) throw new ApiError(-1, "abandoned");
    unanswered();
    throw new ApiError(0, "the server cannot be reached");
  }
  answered();
  if (r.status === 401 && key && !checking) onRefused(); // revoked while in use: check it again
  if (!r.ok) {
    let detail = r.statusText;
    let field: string | null = null;
    try {
      const b = (await r.json()) as S["ErrorOut"];
      detail = b.detail;
      field = b.field ?? null;
    } catch {
      /* not JSON: keep the status text */
    }
    throw new ApiError(r.status, detail, field);
  }
  return (await r.json()) as T;
}

function query(params: Record<string, string | number | undefined | null>): string {
  const q = new URLSearchParams();
  for (const [k, v] of Object.entries(params)) if (v !== undefined && v !== null && v !== "") q.set(k, String(v));
  const s = q.toString();
  return s ? `?${s}` : "";
}

/** A link to a file of the API (downloads cannot send headers, so the key rides in the query). */
// An image's or a download's address: no key in it (the browser's session cookie carries the key to reads,
// set by POST /api/session when the key is checked), so no link, log or console line shows it.
export function fileUrl(path: string, params: Record<string, string | number> = {}): string {
  return path + query(params);
}

export const api = {
  me: () => call<Me>("GET", "/api/me"),
  startSession: () => call<Me>("POST", "/api/session"), // the key in a header, kept in a cookie for reads
  endSession: () => call<Me>("DELETE", "/api/session"), // what this browser may do without a key
  keys: () => call<ApiKeyRow[]>("GET", "/api/keys"),
  createKey: (name: string, role: ApiKeyRow["role"]) => call<NewKey>("POST", "/api/keys", { name, role }),
  revokeKey: (id: number) => call<ApiKeyRow>("DELETE", `/api/keys/${id}`),
  rigs: () => call<Rig[]>("GET", "/api/rigs"),
  rigCommand: (rig: string, kind: "stop" | "reset" | "home") => call<Command>("POST", `/api/rigs/${rig}/${kind}`),
  queue: (rig: string) => call<Job[]>("GET", `/api/rigs/${rig}/queue`),
  reorder: (rig: string, order: number[]) => call<Job[]>("PUT", `/api/rigs/${rig}/queue`, { order }),
  jobs: (params: { rig?: string; limit?: number; state?: Job["state"] } = {}) => call<Job[]>("GET", `/api/jobs${query(params)}`),
  job: (id: number) => call<Job>("GET", `/api/jobs/${id}`),
  jobPlan: (id: number) => call<JobPlan>("GET", `/api/jobs/${id}/plan`),
  jobEvents: (id: number) => call<LogEvent[]>("GET", `/api/jobs/${id}/events`),
  rigEvents: (rig: string, limit = 50) => call<LogEvent[]>("GET", `/api/rigs/${rig}/events${query({ limit })}`),
  submit: (job: JobIn, signal?: AbortSignal) => call<Job>("POST", "/api/jobs", job, signal),
  estimate: (job: JobIn, signal?: AbortSignal) => call<Estimate>("POST", "/api/jobs/estimate", job, signal),
  act: (id: number, action: "cancel" | "pause" | "resume") => call<Job>("POST", `/api/jobs/${id}/${action}`),
  scans: (params: Record<string, string | number | undefined>) => call<ScanPage>("GET", `/api/scans${query(params)}`),
  scan: (id: number) => call<Scan>("GET", `/api/scans/${id}`),
  editScan: (id: number, change: { notes?: string; tags?: string[]; material?: string }) => call<Scan>("PATCH", `/api/scans/${id}`, change),
  samples: (id: number, after?: number) => call<Sample[]>("GET", `/api/scans/${id}/samples${query({ after })}`),
  score: (id: number, reference: number) => call<S["ScanScoreOut"]>("GET", `/api/scans/${id}/score${query({ reference })}`),
  exposure: (id: number) => call<S["ExposureOut"]>("GET", `/api/scans/${id}/exposure`),
  evaluation: (id: number) => call<Evaluation>("GET", `/api/scans/${id}/evaluation`),
  reconstruction: (id: number) => call<Reconstruction>("GET", `/api/scans/${id}/reconstruction`),
  /** Starts the whole BTF's reconstruction in the background; poll `reconstruction`. */
  reconstruct: (id: number, method: "auto" | "prior" | "interpolation") =>
    call<Reconstruction>("POST", `/api/scans/${id}/reconstruction`, { method }),
  /** Starts an evaluation in the background (ns: the server's defaults when not given); poll `evaluation`. */
  evaluate: (id: number, ns?: number[]) =>
    call<Evaluation>("POST", `/api/scans/${id}/evaluation`, { strategies: ["adaptive", "paper", "uniform"], ...(ns ? { ns } : {}) }),
};
