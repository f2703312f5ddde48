import { describe, expect, it } from "vitest";
import { calibrationText, registrationText } from "./calibration";

describe("calibration and registration, in words", () => {
  it("says when and how well a camera was calibrated", () => {
    const made = new Date(2026, 11, 14, 3, 22).toISOString();
    const c = {
      made_at: made, by: "alice", folder: "calibration/cam/x",
      parts: { camera: { rms_px: 0.0812 }, rig: { rms_px: 0.459 }, colour: { rms: 0.00081 }, dark: { summary: "5 exposures" } },
    };
    expect(calibrationText("cam", "genicam", c)).toBe(
      "Camera calibrated 2026-12-14 03:22 by alice: lens 0.081 px rms, rig 0.46 px rms, colour 0.0008 rms.",
    );
    expect(calibrationText("cam", "genicam", { ...c, by: "", parts: {} })).toBe("Camera calibrated 2026-12-14 03:22.");
  });
  it("says what an uncalibrated camera means for its scans", () => {
    expect(calibrationText("lab", "genicam", null)).toBe(
      "Camera not calibrated: its scans will not start until `btfscan calibrate all --rig lab` has run.",
    );
    expect(calibrationText("sim", "virtual", undefined)).toMatch(/calibrates itself at its first scan/);
  });
  it("says how a sample was placed on the texel grid", () => {
    expect(registrationText({ method: "markers", residual_texels: 0.2849, markers: 27 })).toBe("placed by 27 markers, 0.28 texels rms");
    expect(registrationText({ method: "pose", residual_texels: 0, markers: 1 })).toBe("placed by the stage's pose alone (1 marker seen)");
    expect(registrationText({ method: "markers", residual_texels: 0.1, markers: 27, clipped: 0.0321 })).toBe(
      "placed by 27 markers, 0.10 texels rms; 3.2 % of it saturated",
    );
    expect(registrationText({ method: "markers", residual_texels: 0.1, markers: 27, clipped: 0 })).toBe("placed by 27 markers, 0.10 texels rms");
    expect(registrationText({ method: "pose", residual_texels: 0, markers: 5, mount: "carried from 3 samples" })).toBe(
      "placed by the stage's pose alone, the plate where the scan's earlier samples found it (5 markers seen)",
    );
    expect(registrationText(null)).toBe("");
  });
});
