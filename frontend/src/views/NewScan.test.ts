import { flushSync, mount, unmount } from "svelte";
import { afterEach, describe, expect, it, vi } from "vitest";
import { session } from "../lib/session.svelte";
import NewScan from "./NewScan.svelte";

function respond(body: unknown, status = 200): Response {
  return new Response(JSON.stringify(body), { status, headers: { "Content-Type": "application/json" } });
}

describe("the new-scan form", () => {
  afterEach(() => vi.unstubAllGlobals());

  it("checks the plan's limits itself and shows the server's estimate and refusal", async () => {
    const calls: string[] = [];
    vi.stubGlobal("fetch", vi.fn(async (url: string, init?: RequestInit) => {
      calls.push(`${init?.method ?? "GET"} ${url}`);
      if (url === "/api/rigs") return respond([{ name: "sim", state: "idle" }]);
      if (url === "/api/jobs/estimate") return respond({ seconds: 95, samples: 30, basis: "motion model" });
      if (url === "/api/jobs") return respond({ detail: "material: 'x' is taken", field: "material" }, 422);
      return respond({}, 404);
    }));
    session.me = { role: "viewer", key_name: "v", anonymous_read: false, can: { read: true, submit: false, control: false, admin: false } };
    const target = document.createElement("div");
    const app = mount(NewScan, { target });
    await vi.waitFor(() => expect(target.querySelector("select[data-testid=rig] option")).not.toBeNull());
    const input = (id: string, value: string) => {
      const el = target.querySelector(`[data-testid=${id}]`) as HTMLInputElement;
      el.value = value;
      el.dispatchEvent(new Event("input"));
      flushSync();
    };
    expect(target.querySelector("[data-testid=local-error]")?.textContent).toContain("material");
    input("material", "x");
    input("n", "500");
    expect(target.querySelector("[data-testid=local-error]")?.textContent).toBe("n must be between 1 and 159 (the points of this plan)");
    input("n", "30");
    expect(target.querySelector("[data-testid=local-error]")).toBeNull();
    await vi.waitFor(() => expect(target.querySelector("[data-testid=estimate]")?.textContent).toContain("1 min 35 s"), { timeout: 2000 });
    const submit = target.querySelector("[data-testid=submit]") as HTMLButtonElement;
    expect(submit.disabled).toBe(true); // a viewer: disabled, with the reason
    expect(submit.title).toBe("your viewer key cannot do this: it needs an operator key");
    session.me = { ...session.me, role: "operator", can: { ...session.me.can, submit: true } };
    flushSync();
    expect(submit.disabled).toBe(false);
    submit.click();
    await vi.waitFor(() => expect(target.querySelector("[data-testid=api-error]")?.textContent).toBe("material: 'x' is taken"));
    expect(calls).toContain("POST /api/jobs");
    unmount(app);
  });
});
