// What a stored-sample event changes in the lists a view holds: its job's progress (and scan, once it has
// one) and where its rig stands.
import type { Job, Rig } from "./api";
import type { ServerEvent } from "./events";

export function applySample(e: ServerEvent, jobs: Job[], rigs: Rig[] = []): void {
  const j = jobs.find((x) => x.id === e.job);
  if (j) {
    j.done = e.done ?? j.done;
    j.eta_s = e.eta_s ?? j.eta_s;
    if (j.scan_id === null && typeof e.scan === "number") j.scan_id = e.scan;
  }
  const r = rigs.find((x) => x.name === e.rig);
  if (r && e.axes) r.position = e.axes as Record<string, number>; // where the sample was taken
}

// A scan's samples held by a page, and the newer ones the server gave (`after` the last held): the list with
// each sample once, in acquisition order. A watching page asks for the new ones only, not the whole list again.
export function withNewer<T extends { order: number }>(held: T[], newer: T[]): T[] {
  const last = lastOrder(held);
  const added = newer.filter((s) => s.order > last);
  return added.length ? [...held, ...added] : held;
}

/** The `after` of the next request for a scan's samples: the last order held (-1: none yet). */
export const lastOrder = (held: { order: number }[]): number => (held.length ? held[held.length - 1].order : -1);

// One name and one state for a job, the same in every view: by its scan's number once it has one (the archive's,
// the wall's and the notices' name for it; the job's number comes after), "pausing" while a pause waits for
// the sample in flight.
export function jobName(job: Pick<Job, "id" | "scan_id">): string {
  return job.scan_id !== null ? `scan ${job.scan_id}` : `job ${job.id}`;
}

export function jobState(job: Pick<Job, "state" | "pausing">): string {
  return job.pausing ? "pausing" : job.state;
}
