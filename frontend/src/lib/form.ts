// The server's refusals in the form's words: without the request path it puts first ("plan.stop: ..."),
// attached to the field it names, and cleared when that field changes.

export interface FieldError {
  field: string | null;
  message: string;
  value: string; // the field's value (JSON) when the server refused it
}

const LABELS: Record<string, string> = {
  rig: "the rig",
  material: "the material",
  n: "n (samples)",
  until: "the quality target",
  priority: "the priority",
  strategy: "the strategy",
  plan: "the plan",
  "plan.start": "Start t",
  "plan.stop": "Stop t",
  "plan.resolution": "the resolution",
  "plan.light_offset": "the light offset",
  "plan.lights": "the lights",
  "plan.views": "the views",
  "plan.directions": "the directions",
  tags: "the tags",
  notes: "the notes",
};

export function fieldLabel(field: string): string {
  return LABELS[field] ?? field;
}

/** "n: 500 is not allowed; between 1 and 31 (...)" -> "500 is not allowed: between 1 and 31 (...)";
 *  "plan: not allowed; the light arm must ..." -> "The light arm must ..."; any other "field: text" -> "Text". */
export function humanise(message: string, field: string | null): string {
  let text = message;
  if (field && text.startsWith(`${field}: `)) text = text.slice(field.length + 2);
  else {
    const m = /^([a-z_]+(?:\.[a-z_]+)*): (.*)$/s.exec(text);
    if (m && (m[1] in LABELS || m[1] === "request")) text = m[2];
  }
  text = text.replace(/^not allowed; /, "").replace(/^(.*?) is not allowed; /, "$1 is not allowed: ");
  return text.charAt(0).toUpperCase() + text.slice(1);
}
