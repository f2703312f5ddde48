// The same limits the API checks, so the form can say what is wrong before it asks the server.
import type { Plan } from "./api";

export const MAX_PLAN_POINTS = 10_000; // the server's limit (service/jobs.py)

export const PAPER: Plan = { kind: "in-plane", start: -79, stop: 79, resolution: 1, light_offset: -10 };

function exact(x: number): number {
  return Math.round(x * 1e6);
}

/** Grid points of an in-plane path, or an error naming the field. */
export function planPoints(plan: Plan): { points: number } | { field: string; message: string } {
  const { start, stop, resolution, light_offset } = { ...PAPER, ...plan } as Required<Plan>;
  for (const [name, v] of Object.entries({ start, stop, resolution, light_offset })) {
    if (!Number.isFinite(v)) return { field: `plan.${name}`, message: "give a number of degrees" };
  }
  if (resolution <= 0) return { field: "plan.resolution", message: "the resolution must be more than 0 degrees" };
  if (stop <= start) return { field: "plan.stop", message: `the stop (${stop}°) must be greater than the start (${start}°)` };
  const span = exact(stop - start);
  const step = exact(resolution);
  if (span % step !== 0) {
    return { field: "plan.resolution", message: `${start}° to ${stop}° is not a whole number of ${resolution}° steps` };
  }
  // each refusal where its cause is: the end that takes the view below the horizon, else the light offset
  for (const [name, t] of [["start", start], ["stop", stop]] as const) {
    if (Math.abs(t) > 90) return { field: `plan.${name}`, message: `t = ${t} puts the view below the horizon` };
  }
  for (const [end, t] of [["start", start], ["end", stop]] as const) {
    if (Math.abs(t + light_offset) > 90) {
      return { field: "plan.light_offset", message: `${light_offset >= 0 ? "+" : ""}${light_offset} puts the light below the horizon at the path's ${end} (t = ${t}: light at ${t + light_offset})` };
    }
  }
  const points = span / step + 1;
  if (points > MAX_PLAN_POINTS) {
    return { field: "plan.resolution", message: `${points.toLocaleString("en")} points; a plan may have at most ${MAX_PLAN_POINTS.toLocaleString("en")}: take a coarser resolution` };
  }
  return { points };
}

export function checkN(n: number, points: number): string | null {
  if (!Number.isInteger(n) || n < 1 || n > points) return `a whole number between 1 and ${points} (the points of this plan)`;
  return null;
}

export function duration(seconds: number | null | undefined): string {
  if (seconds === null || seconds === undefined) return "–";
  const s = Math.round(seconds);
  if (s < 60) return `${s} s`;
  const m = Math.floor(s / 60);
  if (m < 60) return `${m} min ${s % 60} s`;
  return `${Math.floor(m / 60)} h ${m % 60} min`;
}

/** The queue after moving job `id` one place up (-1) or down (+1). */
export function moved(order: number[], id: number, by: -1 | 1): number[] {
  const i = order.indexOf(id);
  const j = i + by;
  if (i < 0 || j < 0 || j >= order.length) return order;
  const out = [...order];
  [out[i], out[j]] = [out[j], out[i]];
  return out;
}

/** A hemisphere plan's direction set as the API spells it: "ubo81", rings, or a list of [theta, phi]. */
export type DirectionSpec = "ubo81" | { theta_step: number; theta_max: number } | { list: number[][] };

const UBO81_RINGS: [number, number][] = [[0, 1], [15, 6], [30, 12], [45, 18], [60, 20], [75, 24]];

/** Python's round(): halves to even, so a ring has the count the server gives it. */
function roundEven(x: number): number {
  const r = Math.round(x);
  return Math.abs(x % 1) === 0.5 && r % 2 !== 0 ? r - 1 : r;
}

function ring(theta: number, count: number): [number, number][] {
  return Array.from({ length: count }, (_, k) => [theta, theta === 0 ? 0 : (360 * k) / count] as [number, number]);
}

/** The [theta, phi] directions of a set, as the server makes them (btfscan.hemisphere), or an error. */
export function setDirections(spec: DirectionSpec): [number, number][] | { message: string } {
  if (spec === "ubo81") return UBO81_RINGS.flatMap(([t, c]) => ring(t, c));
  if ("list" in spec) return spec.list.map(([t, p]) => [t, p] as [number, number]);
  const { theta_step: step, theta_max: top } = spec;
  if (!(step > 0 && step <= 90)) return { message: "the ring step must be in (0, 90] degrees" };
  if (!(top >= 0 && top <= 90)) return { message: "the outermost ring must be in [0, 90] degrees" };
  if (top / step > 10000) return { message: "too many rings" };
  const out: [number, number][] = [];
  for (let k = 0; k <= Math.floor(top / step + 1e-9); k++) {
    const theta = Math.round(k * step * 1e9) / 1e9;
    out.push(...ring(theta, Math.max(1, roundEven((360 * Math.sin((theta * Math.PI) / 180)) / step))));
  }
  return out.length > 10000 ? { message: `${out.length} directions; at most 10000 are allowed` } : out;
}

type Pair = { light: { theta: number; phi: number }; view: { theta: number; phi: number } };

/** Explicit (light, view) pairs from pasted or uploaded text: CSV lines "theta_l, phi_l, theta_v, phi_v" (a
 * header line and # comments are skipped; ; or tabs work too), or JSON (the API's directions list, or a whole
 * plan with one). An error names the line or item; `where[i]` says where pair i is ("line 7", "item 3"), for
 * the server's refusal of a pair to name it as the user wrote it. */
export function parseDirections(text: string): { directions: Pair[]; where: string[] } | { message: string } {
  const trimmed = text.trim();
  if (!trimmed) return { message: "paste or upload the list of directions" };
  if (trimmed.startsWith("[") || trimmed.startsWith("{")) {
    let parsed: unknown;
    try {
      parsed = JSON.parse(trimmed);
    } catch (e) {
      return { message: `not JSON: ${(e as Error).message}` };
    }
    const list = Array.isArray(parsed) ? parsed : (parsed as { directions?: unknown }).directions;
    if (!Array.isArray(list)) return { message: "the JSON must be a list of {light, view} or a plan with directions" };
    const out: Pair[] = [];
    for (const [i, item] of list.entries()) {
      const p = item as Pair;
      const nums = [p?.light?.theta, p?.light?.phi, p?.view?.theta, p?.view?.phi];
      const bad = checkAngles(nums);
      if (bad) return { message: `item ${i + 1}: ${bad}` };
      out.push({ light: { theta: nums[0] as number, phi: nums[1] as number }, view: { theta: nums[2] as number, phi: nums[3] as number } });
    }
    return enough(out, out.map((_, i) => `item ${i + 1}`));
  }
  const out: Pair[] = [];
  const where: string[] = [];
  let first = true; // the first line with cells (after any comments and blank lines) may be a header
  for (const [i, raw] of trimmed.split(/\r?\n/).entries()) {
    const line = raw.replace(/#.*/, "").trim();
    if (!line) continue;
    const cells = line.split(/[,;\t ]+/).filter(Boolean);
    const header = first && cells.some((c) => Number.isNaN(Number(c)));
    first = false;
    if (header) continue;
    const nums = cells.map(Number);
    if (nums.length !== 4) return { message: `line ${i + 1}: 4 numbers (theta_l, phi_l, theta_v, phi_v), got ${cells.length}` };
    const bad = checkAngles(nums);
    if (bad) return { message: `line ${i + 1}: ${bad}` };
    out.push({ light: { theta: nums[0], phi: nums[1] }, view: { theta: nums[2], phi: nums[3] } });
    where.push(`line ${i + 1}`);
  }
  return enough(out, where);
}

function checkAngles(nums: unknown[]): string | null {
  if (nums.length !== 4 || nums.some((x) => typeof x !== "number" || !Number.isFinite(x))) return "four numbers are needed";
  const [tl, pl, tv, pv] = nums as number[];
  if (tl < 0 || tl > 90 || tv < 0 || tv > 90) return "theta must be in [0, 90] degrees";
  if (pl < 0 || pl >= 360 || pv < 0 || pv >= 360) return "phi must be in [0, 360) degrees";
  return null;
}

function enough(out: Pair[], where: string[]): { directions: Pair[]; where: string[] } | { message: string } {
  if (out.length < 2) return { message: `a list needs at least 2 (light, view) pairs, got ${out.length}` };
  if (out.length > 10000) return { message: `${out.length} pairs; at most 10,000 are allowed` };
  return { directions: out, where };
}

/** The server's refusal of pair N of a list ("pair 4 (light ...) is unreachable ...") with the line or item
 * the user wrote it on first: "line 9: pair 4 (...) ...". */
export function placePair(message: string, where: string[]): string {
  return message.replace(/^pair (\d+) /i, (all, n: string) => (where[Number(n) - 1] ? `${where[Number(n) - 1]}: pair ${n} ` : all));
}
