import { describe, expect, it } from "vitest";

// The dashboard's modules import one another without a circle: each depends only on modules below it, so any
// of them can be read, tested and changed on its own (the key in key.ts, the connection state in
// connection.svelte.ts, requests in api.ts, in that order). The sources are read through Vite, as "src/...".
const raw = import.meta.glob(["../**/*.ts", "../**/*.svelte", "!../**/*.test.ts", "!../**/*.d.ts"], {
  query: "?raw",
  import: "default",
  eager: true,
}) as Record<string, string>;
const SOURCES = new Map(Object.entries(raw).map(([path, text]) => [join("src/lib", path), text]));

/** `dir` joined with a relative path, "." and ".." resolved ("src/lib" + "../views/A.svelte"). */
function join(dir: string, spec: string): string {
  const parts = dir.split("/");
  for (const p of spec.split("/")) {
    if (p === "..") parts.pop();
    else if (p !== ".") parts.push(p);
  }
  return parts.join("/");
}

function target(from: string, spec: string, known: Map<string, string>): string | null {
  const base = join(from.slice(0, from.lastIndexOf("/")), spec);
  for (const candidate of [base, `${base}.ts`, `${base}.svelte.ts`, `${base}.svelte`]) if (known.has(candidate)) return candidate;
  return null;
}

export function importGraph(files: Map<string, string>): Map<string, string[]> {
  const graph = new Map<string, string[]>();
  for (const [file, text] of files) {
    const specs = [...text.matchAll(/\bimport\s+(?:type\s+)?(?:[^"';]*?\sfrom\s+)?["'](\.{1,2}\/[^"']+)["']/g)].map((m) => m[1]);
    graph.set(file, specs.map((s) => target(file, s, files)).filter((t): t is string => t !== null));
  }
  return graph;
}
export function cycle(graph: Map<string, string[]>): string[] | null {
  const state = new Map<string, "open" | "done">();
  const stack: string[] = [];
  function visit(node: string): string[] | null {
    if (state.get(node) === "done") return null;
    if (state.get(node) === "open") return [...stack.slice(stack.indexOf(node)), node];
    state.set(node, "open");
    stack.push(node);
    for (const next of graph.get(node) ?? []) {
      const found = visit(next);
      if (found) return found;
    }
    stack.pop();
    state.set(node, "done");
    return null;
  }
  for (const node of graph.keys()) {
    const found = visit(node);
    if (found) return found;
  }
  return null;
}

describe("the dashboard's imports", () => {
  it("finds the circle the check is for", () => {
    const graph = new Map([
      ["api", ["connection"]],
      ["connection", ["events"]],
      ["events", ["api"]],
    ]);
    expect(cycle(graph)).toEqual(["api", "connection", "events", "api"]);
    expect(cycle(new Map([["api", ["key"]], ["events", ["key"]], ["key", []]]))).toBeNull();
  });

  it("reads every relative import of a module", () => {
    const graph = importGraph(SOURCES);
    const deps = (f: string) => [...(graph.get(f) ?? [])].sort();
    expect(deps("src/lib/api.ts")).toEqual(["src/lib/connection.svelte.ts", "src/lib/key.ts"]);
    expect(deps("src/lib/events.ts")).toEqual(["src/lib/key.ts"]);
    expect(deps("src/views/ScanPage.svelte")).toContain("src/views/ScanView.svelte");
    expect(deps("src/App.svelte").length).toBeGreaterThan(3);
  });

  it("has no circle", () => {
    expect(SOURCES.size).toBeGreaterThan(20);
    expect(cycle(importGraph(SOURCES))).toBeNull();
  });
});
