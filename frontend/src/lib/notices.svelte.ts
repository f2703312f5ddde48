// Lab use: the tab's title shows the running scans' progress ("42 % sim - btfscan"), and a scan that ends or
// fails says so: in the page (a notice that stays until dismissed) and, when the user allowed it, as a
// browser notification (so a scan finishing in a background tab is heard).
import { api } from "./api";
import { onEvent } from "./connection.svelte";
import type { ServerEvent } from "./events";

export interface Notice {
  id: number;
  job: number;
  text: string;
  failed: boolean;
}

export const notices = $state<{ list: Notice[]; permission: NotificationPermission | "unsupported" }>({
  list: [],
  permission: globalThis.Notification ? Notification.permission : "unsupported",
});

const running = new Map<number, { rig: string; done: number; of: number; material: string }>();
const ENDED = ["completed", "failed", "cancelled"];
const over = new Set<number>(); // jobs heard to end: a late answer about them must not bring them back
const newest = new Map<number, number>(); // job -> its newest state event: a notice of an older one is not shown

export function title(): string {
  const parts = [...running.values()].map((r) => `${Math.round((100 * r.done) / Math.max(1, r.of))} % ${r.rig}`);
  return parts.length ? `${parts.join(", ")} - btfscan` : "btfscan";
}

function show(): void {
  document.title = title();
}

async function heard(e: ServerEvent): Promise<void> {
  if (e.job === null) return;
  if (over.has(e.job)) return;
  if (e.kind === "sample") {
    const r = running.get(e.job) ?? { rig: e.rig ?? "?", done: 0, of: e.of ?? 1, material: "" };
    running.set(e.job, { ...r, done: e.done ?? r.done, of: e.of ?? r.of });
    show();
  } else if (e.kind === "job" && e.state === "running") {
    newest.set(e.job, e.id);
    forget(e.job); // resumed: what a pause said is over
    if (running.has(e.job)) return;
    const job = await api.job(e.job).catch(() => null);
    if (job && !over.has(e.job) && !running.has(e.job)) running.set(e.job, { rig: job.rig, done: job.done, of: job.n, material: job.material });
    show();
  } else if (e.kind === "job" && "settled" in e) {
    return; // a pause's sample in flight stored: the pause was said (or chosen) already
  } else if (e.kind === "job" && e.state && (ENDED.includes(e.state) || e.state === "paused")) {
    newest.set(e.job, e.id);
    const known = running.get(e.job);
    if (e.state !== "paused") {
      running.delete(e.job);
      over.add(e.job);
    }
    show();
    forget(e.job); // one notice per job: its newest news ("complete" does not stand beside "paused: emergency stop")
    if (e.state === "cancelled" || (e.state === "paused" && !e.error)) return; // someone chose it: no alarm
    const job = await api.job(e.job).catch(() => null);
    const what = job ? `${job.scan_id !== null ? `Scan ${job.scan_id}` : `Job ${e.job}`} (${job.material}) on rig ${job.rig}` : `Job ${e.job}${known ? ` on rig ${known.rig}` : ""}`;
    const text = e.state === "completed" ? `${what} is complete.` : e.state === "failed" ? `${what} failed: ${e.error ?? job?.error ?? ""}` : `${what} is paused${e.error ? `: ${e.error}` : ""}.`;
    if (newest.get(e.job) !== e.id) return; // it moved on (resumed, ended) while this was asked
    forget(e.job);
    notices.list = [...notices.list, { id: e.id, job: e.job, text, failed: e.state !== "completed" }].slice(-3);
    if (notices.permission === "granted" && document.visibilityState !== "visible") {
      new Notification("btfscan", { body: text, tag: `job-${e.job}` });
    }
  }
}

/** The running jobs now (after a load or reconnect), then every event. */
export async function startNotices(): Promise<void> {
  onEvent((e) => void heard(e));
  const jobs = await api.jobs({ state: "running" }).catch(() => []);
  for (const j of jobs) if (!over.has(j.id) && !running.has(j.id)) running.set(j.id, { rig: j.rig, done: j.done, of: j.n, material: j.material });
  show();
}

export async function askPermission(): Promise<void> {
  if (!globalThis.Notification) return;
  notices.permission = await Notification.requestPermission();
}

function forget(job: number): void {
  if (notices.list.some((n) => n.job === job)) notices.list = notices.list.filter((n) => n.job !== job);
}

export function dismiss(id: number): void {
  notices.list = notices.list.filter((n) => n.id !== id);
}
