import { describe, expect, it } from "vitest";
import { fieldLabel, humanise } from "./form";

describe("the server's refusals, in words", () => {
  it("drops the request path and says what is allowed", () => {
    expect(humanise("n: 500 is not allowed; between 1 and 31 (the points of this plan)", "n")).toBe(
      "500 is not allowed: between 1 and 31 (the points of this plan)",
    );
    expect(humanise("plan: not allowed; the light arm must stay 5 deg from the camera on rig sim", "plan")).toBe(
      "The light arm must stay 5 deg from the camera on rig sim",
    );
    expect(humanise("plan.stop: Input should be a valid number (got 'x')", "plan.stop")).toBe("Input should be a valid number (got 'x')");
    expect(humanise("rig sim is stopped (emergency stop); reset it first", null)).toBe("Rig sim is stopped (emergency stop); reset it first");
  });
  it("names fields as the form labels them", () => {
    expect(fieldLabel("plan.stop")).toBe("Stop t");
    expect(fieldLabel("n")).toBe("n (samples)");
    expect(fieldLabel("something.else")).toBe("something.else");
  });
});
