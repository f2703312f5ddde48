import { describe, expect, it } from "vitest";
import { Latest } from "./latest";

describe("answers that overtake each other", () => {
  it("shows an answer only if no later question's answer is shown", () => {
    const latest = new Latest();
    const old = latest.ticket();
    const newer = latest.ticket();
    expect(latest.fresh(newer)).toBe(true);
    expect(latest.fresh(old)).toBe(false); // arrived last, asked first: dropped
    expect(latest.fresh(newer)).toBe(true); // the second part of the same answer
  });
  it("shows answers that arrive in order, and one that overtakes a question still unanswered", () => {
    const latest = new Latest();
    const [a, b, c] = [latest.ticket(), latest.ticket(), latest.ticket()];
    expect(latest.fresh(a)).toBe(true);
    expect(latest.fresh(c)).toBe(true); // b is still on its way
    expect(latest.fresh(b)).toBe(false);
  });
});
