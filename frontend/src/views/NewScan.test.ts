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

  it("offers a hemisphere plan, checks its sets and says what the rig leaves out", async () => {
    const bodies: unknown[] = [];
    vi.stubGlobal("fetch", vi.fn(async (url: string, init?: RequestInit) => {
      if (url === "/api/rigs") return respond([{ name: "sim", state: "idle" }]);
      if (url === "/api/jobs/estimate") {
        bodies.push(JSON.parse(String(init?.body)));
        const excluded = [{ light: { theta: 0, phi: 0 }, view: { theta: 0, phi: 0 }, reason: "the light arm must stay 5 deg from the camera" }];
        return respond({ seconds: 60, samples: 20, basis: "motion model", points: 272, excluded_count: 17, excluded });
      }
      return respond({}, 404);
    }));
    session.me = { role: "operator", key_name: "o", anonymous_read: false, can: { read: true, submit: true, control: true, admin: false } };
    const target = document.createElement("div");
    const app = mount(NewScan, { target });
    await vi.waitFor(() => expect(target.querySelector("select[data-testid=rig] option")).not.toBeNull());
    const set = (id: string, value: string, event = "input") => {
      const el = target.querySelector(`[data-testid=${id}]`) as HTMLInputElement | HTMLSelectElement;
      el.value = value;
      el.dispatchEvent(new Event(event));
      flushSync();
    };
    set("material", "wool");
    set("n", "20");
    set("plan-kind", "hemisphere", "change");
    set("light-set", "rings", "change");
    set("view-set", "rings", "change");
    set("light-step", "0");
    expect(target.querySelector("[data-testid=local-error]")?.textContent).toBe("plan.lights: the ring step must be in (0, 90] degrees");
    for (const [id, value] of [["light-step", "30"], ["light-top", "60"], ["view-step", "30"], ["view-top", "60"]]) set(id, value);
    expect(target.querySelector("[data-testid=local-error]")).toBeNull();
    expect(target.textContent).toContain("289 pairs in the plan");
    await vi.waitFor(() => expect(target.querySelector("[data-testid=reachable]")?.textContent).toContain("reaches 272 of the pairs; 17 are left out"), { timeout: 2000 });
    expect(bodies.at(-1)).toMatchObject({ plan: { kind: "hemisphere", lights: { theta_step: 30, theta_max: 60 }, views: { theta_step: 30, theta_max: 60 } } });

    set("plan-kind", "directions", "change");
    set("directions", "30,0,10,0\n95,0,10,0");
    expect(target.querySelector("[data-testid=local-error]")?.textContent).toBe("plan.directions: line 2: theta must be in [0, 90] degrees");
    set("directions", "theta_l,phi_l,theta_v,phi_v\n30,0,10,0\n45,90,20,270");
    set("n", "2");
    expect(target.querySelector("[data-testid=local-error]")).toBeNull();
    expect(target.textContent).toContain("2 pairs in the plan");
    await vi.waitFor(() => expect(bodies.at(-1)).toMatchObject({ plan: { kind: "directions", directions: [{ light: { theta: 30 } }, { view: { phi: 270 } }] } }), { timeout: 2000 });
    unmount(app);
  });
});
