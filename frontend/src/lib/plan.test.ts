import { describe, expect, it } from "vitest";
import { checkN, duration, moved, PAPER, parseDirections, placePair, planPoints, setDirections } from "./plan";

describe("plan limits (as the API checks them)", () => {
  it("counts the paper's 159 points", () => {
    expect(planPoints(PAPER)).toEqual({ points: 159 });
    expect(planPoints({ kind: "in-plane", start: -30, stop: 30, resolution: 2, light_offset: -10 })).toEqual({ points: 31 });
  });
  it("names the field at fault", () => {
    expect(planPoints({ ...PAPER, resolution: 7 })).toMatchObject({ field: "plan.resolution" });
    expect(planPoints({ ...PAPER, stop: -80 })).toMatchObject({ field: "plan.stop" });
    expect(planPoints({ ...PAPER, light_offset: -20 })).toEqual({
      field: "plan.light_offset", message: "-20 puts the light below the horizon at the path's start (t = -79: light at -99)" });
    expect(planPoints({ ...PAPER, start: -95 })).toEqual({ field: "plan.start", message: "t = -95 puts the view below the horizon" });
    expect(planPoints({ ...PAPER, resolution: 0.5 })).toEqual({ points: 317 });
    // a resolution that would take the server long to refuse is refused here, at once
    expect(planPoints({ ...PAPER, resolution: 0.001 })).toMatchObject({ field: "plan.resolution", message: expect.stringContaining("158,001 points") });
  });
  it("checks n against the plan", () => {
    expect(checkN(30, 159)).toBeNull();
    expect(checkN(0, 159)).toContain("between 1 and 159");
    expect(checkN(160, 159)).toContain("between 1 and 159");
    expect(checkN(2.5, 159)).not.toBeNull();
  });
});

describe("helpers", () => {
  it("formats durations", () => {
    expect(duration(12.4)).toBe("12 s");
    expect(duration(125)).toBe("2 min 5 s");
    expect(duration(7260)).toBe("2 h 1 min");
    expect(duration(null)).toBe("–");
  });
  it("moves a job in the queue", () => {
    expect(moved([1, 2, 3], 3, -1)).toEqual([1, 3, 2]);
    expect(moved([1, 2, 3], 1, -1)).toEqual([1, 2, 3]);
    expect(moved([1, 2, 3], 1, 1)).toEqual([2, 1, 3]);
  });
});

describe("hemisphere direction sets", () => {
  it("makes the server's sets", () => {
    const ubo = setDirections("ubo81");
    expect(Array.isArray(ubo) && ubo.length).toBe(81);
    const rings = setDirections({ theta_step: 15, theta_max: 75 });
    expect(Array.isArray(rings) && rings.length).toBe(80); // 1, 6, 12, 17, 21, 23 as the docs say (explanation/hemisphere.md)
    const small = setDirections({ theta_step: 30, theta_max: 60 });
    expect(small).toContainEqual([60, 36]);
    expect(Array.isArray(small) && small.length).toBe(17);
  });
  it("names a bad set", () => {
    expect(setDirections({ theta_step: 0, theta_max: 60 })).toEqual({ message: "the ring step must be in (0, 90] degrees" });
    expect(setDirections({ theta_step: 0.1, theta_max: 90 })).toHaveProperty("message");
  });
});

describe("explicit directions, pasted or uploaded", () => {
  it("reads CSV with a header and comments, and JSON", () => {
    const csv = "theta_l,phi_l,theta_v,phi_v\n30, 0, 10, 0  # first\n\n45;90;20;270\n";
    expect(parseDirections(csv)).toEqual({
      directions: [
        { light: { theta: 30, phi: 0 }, view: { theta: 10, phi: 0 } },
        { light: { theta: 45, phi: 90 }, view: { theta: 20, phi: 270 } },
      ],
      where: ["line 2", "line 4"],
    });
    // a comment (and a blank line) before the header, as a file from a script often starts
    const commented = "# measured 2026-12-01, rig 2\n\ntheta_l,phi_l,theta_v,phi_v\n30,0,10,0\n45,90,20,270";
    expect(parseDirections(commented)).toMatchObject({ directions: (parseDirections(csv) as { directions: unknown }).directions, where: ["line 4", "line 5"] });
    // the server's refusal of a pair, named by the line it is on
    expect(placePair("Pair 2 (light theta 45, phi 90; view theta 20, phi 270) is unreachable on rig sim: tilt", ["line 4", "line 5"]))
      .toBe("line 5: pair 2 (light theta 45, phi 90; view theta 20, phi 270) is unreachable on rig sim: tilt");
    expect(placePair("Pair 9 (...) is unreachable", ["line 4"])).toBe("Pair 9 (...) is unreachable");
    // a header is the first line with cells only: a word further down is an error on its line
    expect(parseDirections("30,0,10,0\ntheta_l,phi_l,theta_v,phi_v\n45,90,20,270")).toEqual({ message: "line 2: four numbers are needed" });
    const list = [{ light: { theta: 30, phi: 0 }, view: { theta: 10, phi: 0 } }, { light: { theta: 40, phi: 0 }, view: { theta: 5, phi: 0 } }];
    expect(parseDirections(JSON.stringify(list))).toEqual({ directions: list, where: ["item 1", "item 2"] });
    expect(parseDirections(JSON.stringify({ kind: "directions", directions: list }))).toMatchObject({ directions: list });
  });
  it("names the line at fault", () => {
    expect(parseDirections("30,0,10,0\n95,0,10,0")).toEqual({ message: "line 2: theta must be in [0, 90] degrees" });
    expect(parseDirections("30,0,10\n")).toEqual({ message: "line 1: 4 numbers (theta_l, phi_l, theta_v, phi_v), got 3" });
    expect(parseDirections("30,0,10,0")).toEqual({ message: "a list needs at least 2 (light, view) pairs, got 1" });
    expect(parseDirections("[{}]")).toEqual({ message: "item 1: four numbers are needed" });
    expect(parseDirections("{oops")).toHaveProperty("message");
  });
});
