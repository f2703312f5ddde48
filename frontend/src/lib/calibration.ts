// A rig's camera calibration and a sample's registration, in words for the rigs view and the scan page.

export interface Calibration {
  made_at: string;
  by: string;
  folder: string;
  parts: Record<string, unknown>; // per step: made, summary, residuals (rms_px, rms), images used
}

/** A step's number `key`, when the server gave one. */
function figure(parts: Record<string, unknown>, step: string, key: string): number | undefined {
  const part = parts[step];
  if (typeof part !== "object" || part === null) return undefined;
  const value = (part as Record<string, unknown>)[key];
  return typeof value === "number" ? value : undefined;
}

export interface Registration {
  method: "markers" | "pose";
  residual_texels: number;
  markers: number;
  clipped?: number | null;
  mount?: string | null;
}

const day = (iso: string) => {
  const d = new Date(iso);
  const pad = (n: number) => String(n).padStart(2, "0");
  return `${d.getFullYear()}-${pad(d.getMonth() + 1)}-${pad(d.getDate())} ${pad(d.getHours())}:${pad(d.getMinutes())}`;
};

/** "Camera calibrated 2026-12-14 03:22 by alice: lens 0.081 px rms, rig 0.46 px rms, colour 0.0008 rms" */
export function calibrationText(rig: string, camera: string, c: Calibration | null | undefined): string {
  if (!c) {
    return camera === "virtual"
      ? "Camera not calibrated yet: the simulated camera calibrates itself at its first scan (about 25 s)."
      : `Camera not calibrated: its scans will not start until \`btfscan calibrate all --rig ${rig}\` has run.`;
  }
  const lens = figure(c.parts, "camera", "rms_px");
  const rig_ = figure(c.parts, "rig", "rms_px");
  const colour = figure(c.parts, "colour", "rms");
  const bits = [
    lens !== undefined ? `lens ${lens.toFixed(3)} px rms` : null,
    rig_ !== undefined ? `rig ${rig_.toFixed(2)} px rms` : null,
    colour !== undefined ? `colour ${colour.toFixed(4)} rms` : null,
  ].filter((b) => b !== null);
  return `Camera calibrated ${day(c.made_at)}${c.by ? ` by ${c.by}` : ""}${bits.length ? `: ${bits.join(", ")}` : ""}.`;
}

/** "placed by 27 markers, 0.28 texels rms" or "placed by the stage's pose alone (2 markers seen)", and how much
 * of the sample was saturated when any was */
export function registrationText(r: Registration | null | undefined): string {
  if (!r) return "";
  const clipped = r.clipped ? `; ${(100 * r.clipped).toFixed(1)} % of it saturated` : "";
  if (r.method === "pose") {
    const where = r.mount?.startsWith("carried") ? `, the plate where the scan's earlier samples found it` : "";
    return `placed by the stage's pose alone${where} (${r.markers} marker${r.markers === 1 ? "" : "s"} seen)${clipped}`;
  }
  return `placed by ${r.markers} markers, ${r.residual_texels.toFixed(2)} texels rms${clipped}`;
}
