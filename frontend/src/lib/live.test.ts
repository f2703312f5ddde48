import { describe, expect, it } from "vitest";
import type { Job, Rig } from "./api";
import { applySample, lastOrder, withNewer } from "./live";

describe("a stored sample's event", () => {
  it("moves its job's progress, gives it its scan, and places its rig", () => {
    const jobs = [{ id: 3, done: 1, eta_s: 50, scan_id: null }, { id: 4, done: 0, eta_s: null, scan_id: null }] as unknown as Job[];
    const rigs = [{ name: "sim", position: null }] as unknown as Rig[];
    applySample({ id: 9, kind: "sample", job: 3, rig: "sim", at: "", done: 2, eta_s: 40, scan: 7, axes: { pan: 5 } }, jobs, rigs);
    expect(jobs[0]).toMatchObject({ done: 2, eta_s: 40, scan_id: 7 });
    expect(jobs[1]).toMatchObject({ done: 0, scan_id: null });
    expect(rigs[0].position).toEqual({ pan: 5 });
    applySample({ id: 10, kind: "sample", job: 99, rig: "other", at: "" }, jobs, rigs); // not shown here: nothing moves
    expect(jobs[0].done).toBe(2);
  });
});

describe("a watched scan's samples", () => {
  it("grow by the newer ones alone, each once, in order", () => {
    const held = [{ order: 0 }, { order: 1 }];
    expect(lastOrder(held)).toBe(1);
    expect(lastOrder([])).toBe(-1);
    const grown = withNewer(held, [{ order: 1 }, { order: 2 }, { order: 3 }]); // an answer overlapping the last
    expect(grown.map((s) => s.order)).toEqual([0, 1, 2, 3]);
    expect(withNewer(grown, [])).toBe(grown); // nothing new: the same list, nothing redrawn
    expect(withNewer([], [{ order: 0 }]).map((s) => s.order)).toEqual([0]);
  });
});
