import { describe, expect, it, vi } from "vitest";
import type { ServerEvent } from "./events";

let listener: ((e: ServerEvent) => void) | null = null;
vi.mock("./connection.svelte", () => ({ onEvent: (f: (e: ServerEvent) => void) => (listener = f) }));
vi.mock("./api", () => ({
  api: {
    jobs: async () => [],
    job: async (id: number) => ({ id, scan_id: id + 1, material: "felt", rig: "sim", done: 3, n: 10, error: null }),
  },
}));
const { notices, startNotices } = await import("./notices.svelte");

const at = "2026-12-18T12:00:00Z";
const job = (id: number, eventId: number, state: string, error?: string): ServerEvent => ({
  id: eventId, kind: "job", job: id, rig: "sim", at, state, ...(error ? { error } : {}),
});
const settle = () => new Promise((r) => setTimeout(r, 0));

describe("notices", () => {
  it("keep one notice per job, its newest: a stop's pause goes when the job resumes and ends", async () => {
    await startNotices();
    listener!(job(7, 1, "running"));
    listener!(job(7, 2, "paused", "emergency stop by alice; reset the rig, then resume the job"));
    await settle();
    expect(notices.list.map((n) => n.text)).toEqual([
      "Scan 8 (felt) on rig sim is paused: emergency stop by alice; reset the rig, then resume the job.",
    ]);
    listener!(job(7, 3, "running"));
    await settle();
    expect(notices.list).toEqual([]); // resumed: the pause is over
    listener!(job(7, 4, "paused", "rig sim dropped out"));
    listener!(job(7, 5, "running")); // resumed before the pause's notice was written
    await settle();
    expect(notices.list).toEqual([]);
    listener!(job(7, 6, "paused", "rig sim dropped out"));
    await settle();
    listener!(job(7, 7, "completed"));
    await settle();
    expect(notices.list.map((n) => n.text)).toEqual(["Scan 8 (felt) on rig sim is complete."]);
    listener!({ ...job(9, 8, "paused"), settled: 4 }); // a chosen pause's sample stored: no notice
    await settle();
    expect(notices.list.map((n) => n.job)).toEqual([7]);
  });
});
