// How thumbnails are exposed: each at its own white point (every image fills the display range; brightness
// does not compare), or one white point for the whole scan (the brightest sample's), plus or minus stops.

export interface Exposure {
  mode: "own" | "scan";
  stops: number;
}

/** The query of a thumbnail at this exposure (`n` re-asks a shared one as samples arrive). */
export function exposureQuery(e: Exposure, n: number): Record<string, string | number> {
  const q: Record<string, string | number> = {};
  if (e.mode === "scan") Object.assign(q, { white: "scan", n });
  if (e.stops) q.stops = e.stops;
  return q;
}

/** What the page says about the exposure it shows. */
export function exposureText(e: Exposure, white: number | null): string {
  const stops = e.stops ? `, ${e.stops > 0 ? "+" : ""}${e.stops} stops` : "";
  return e.mode === "own"
    ? `Each image at its own white point (its P99.5 of luminance)${stops}: brightness does not compare between images.`
    : `Every image at one white point${white ? ` (${white.toPrecision(3)}, the brightest sample's P99.5)` : ""}${stops}: brightness compares.`;
}
