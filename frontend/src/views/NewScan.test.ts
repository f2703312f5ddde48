import { flushSync, mount, unmount } from "svelte";
import { afterEach, describe, expect, it, vi } from "vitest";
import { session } from "../lib/session.svelte";
import NewScan from "./NewScan.svelte";

function respond(body: unknown, status = 200): Response {
  return new Response(JSON.stringify(body), { status, headers: { "Content-Type": "application/json" } });
}
const SIM = { name: "sim", state: "idle", materials: ["black-velvet", "green-resin"], default_material: "green-resin" };
const OPERATOR = { role: "operator" as const, key_name: "o", anonymous_read: false, can: { read: true, submit: true, control: true, admin: false } };

function form(target: HTMLElement) {
  const get = (id: string) => target.querySelector(`[data-testid="${id}"]`) as HTMLInputElement | null;
  const set = (id: string, value: string, event = "input") => {
    const el = get(id) as HTMLInputElement | HTMLSelectElement;
    el.value = value;
    el.dispatchEvent(new Event(event, { bubbles: true })); // as a browser does: the form listens by delegation
    flushSync();
  };
  return { get, set, text: (id: string) => get(id)?.textContent ?? null };
}

describe("the new-scan form", () => {
  afterEach(() => {
    vi.unstubAllGlobals();
    location.hash = "";
  });

  it("says what is wrong next to each field, in words, and only once the field was touched", async () => {
    const estimates: unknown[] = [];
    vi.stubGlobal("fetch", vi.fn(async (url: string, init?: RequestInit) => {
      if (url === "/api/rigs") return respond([SIM]);
      if (url === "/api/jobs/estimate") {
        const body = JSON.parse(String(init?.body));
        estimates.push(body);
        if (body.plan.light_offset === -3) {
          return respond({ detail: "plan: not allowed; t = 0 is unreachable on rig sim: the light arm must stay 5 deg from the camera", field: "plan" }, 422);
        }
        return respond({ seconds: 95, samples: 30, basis: "motion model" });
      }
      if (url === "/api/jobs") return respond({ detail: "n: 30 is not allowed; between 1 and 20 on this rig today", field: "n" }, 422);
      return respond({}, 404);
    }));
    session.me = { ...OPERATOR, role: "viewer", can: { ...OPERATOR.can, submit: false } };
    const target = document.createElement("div");
    const app = mount(NewScan, { target });
    const { get, set, text } = form(target);
    await vi.waitFor(() => expect(target.querySelector("select[data-testid=rig] option")).not.toBeNull());
    expect(target.querySelectorAll(".field-error")).toHaveLength(0); // nothing typed: no error yet
    expect(get("material")?.tagName).toBe("SELECT"); // a simulated rig offers what it can render
    set("material", "green-resin", "change");
    set("n", "500");
    expect(text("error-n")).toBe("a whole number between 1 and 159 (the points of this plan)");
    expect(text("local-error")).toBe("Fix n (samples) above to submit.");
    const submit = get("submit") as unknown as HTMLButtonElement;
    expect(submit.disabled).toBe(true); // the form knows it is wrong
    set("n", "30");
    expect(get("error-n")).toBeNull();
    await vi.waitFor(() => expect(text("estimate")).toContain("1 min 35 s"), { timeout: 2000 });
    expect(estimates.at(-1)).toMatchObject({ material: "green-resin", n: 30, priority: 0 });

    // the server's refusal sits at its field, in words, and goes when the field changes
    set("offset", "-3");
    await vi.waitFor(() => expect(text("error-plan")).toBe("T = 0 is unreachable on rig sim: the light arm must stay 5 deg from the camera"), { timeout: 2000 });
    set("offset", "-10");
    expect(get("error-plan")).toBeNull();
    await vi.waitFor(() => expect(text("estimate")).toContain("1 min 35 s"), { timeout: 2000 });

    expect(submit.disabled).toBe(true); // a viewer: disabled, and the reason in text
    expect(text("submit-denied")).toBe("your viewer key cannot do this: it needs an operator key");
    session.me = OPERATOR;
    flushSync();
    expect(submit.disabled).toBe(false);
    submit.click();
    await vi.waitFor(() => expect(text("error-n")).toBe("30 is not allowed: between 1 and 20 on this rig today"));
    set("n", "12");
    expect(get("error-n")).toBeNull(); // fixed: the old refusal is gone
    unmount(app);
  });

  it("shows that it waits, and a wait can be abandoned", async () => {
    let release: (r: Response) => void = () => {};
    vi.stubGlobal("fetch", vi.fn((url: string, init?: RequestInit) => {
      if (url === "/api/rigs") return Promise.resolve(respond([SIM]));
      return new Promise<Response>((resolve, reject) => {
        release = resolve;
        init?.signal?.addEventListener("abort", () => reject(new DOMException("aborted", "AbortError")));
      });
    }));
    session.me = OPERATOR;
    const target = document.createElement("div");
    const app = mount(NewScan, { target });
    const { get, set, text } = form(target);
    await vi.waitFor(() => expect(target.querySelector("select[data-testid=rig] option")).not.toBeNull());
    set("material", "black-velvet", "change");
    await vi.waitFor(() => expect(text("checking")).toBe("Checking the plan with the server…"), { timeout: 2000 });
    (target.querySelector("[data-testid=checking] + button") as HTMLButtonElement).click();
    await vi.waitFor(() => expect(get("checking")).toBeNull());
    expect(get("api-error")).toBeNull(); // abandoning is not an error
    (get("submit") as unknown as HTMLButtonElement).click();
    await vi.waitFor(() => expect(text("submit")).toBe("Submitting…"));
    (get("abandon") as unknown as HTMLButtonElement).click();
    await vi.waitFor(() => expect(text("submit")).toBe("Submit"));
    release(respond({}));
    unmount(app);
  });

  it("duplicates an archived scan, and a real rig's material is a name", async () => {
    location.hash = "#/new?from=5";
    const real = { name: "lab", state: "idle", materials: null, default_material: null };
    vi.stubGlobal("fetch", vi.fn(async (url: string) => {
      if (url === "/api/rigs") return respond([real, SIM]);
      if (url === "/api/scans/5") {
        return respond({ id: 5, rig: "sim", material: "random:42", strategy: "uniform", n: 12, notes: "again", tags: ["a", "b"],
          plan: { kind: "hemisphere", lights: { theta_step: 30, theta_max: 60 }, views: "ubo81" } });
      }
      return respond({ seconds: 10, samples: 12, basis: "motion model" });
    }));
    session.me = OPERATOR;
    const target = document.createElement("div");
    const app = mount(NewScan, { target });
    const { get, set, text } = form(target);
    await vi.waitFor(() => expect(text("duplicating")).toContain("scan 5"));
    expect(get("rig")?.value).toBe("sim");
    expect(get("material-mode")?.value).toBe("random");
    expect(get("material-seed")?.value).toBe("42");
    expect(get("plan-kind")?.value).toBe("hemisphere");
    expect(get("light-step")?.value).toBe("30");
    expect(get("n")?.value).toBe("12");
    set("rig", "lab", "change");
    expect(get("material")?.tagName).toBe("INPUT");
    expect(target.textContent).toContain("A real camera sees what is mounted on the rig");
    unmount(app);
  });

  it("a refused request for the rigs is said, not thrown", async () => {
    vi.stubGlobal("fetch", vi.fn(async () => respond({ detail: "the API key is not valid (unknown or revoked)" }, 401)));
    session.me = null;
    const target = document.createElement("div");
    const app = mount(NewScan, { target });
    await vi.waitFor(() => expect(target.querySelector("[data-testid=rigs-error]")?.textContent).toBe("the API key is not valid (unknown or revoked)"));
    unmount(app);
  });

  it("offers a hemisphere plan, checks its sets and says what the rig leaves out", async () => {
    const bodies: unknown[] = [];
    vi.stubGlobal("fetch", vi.fn(async (url: string, init?: RequestInit) => {
      if (url === "/api/rigs") return respond([SIM]);
      if (url === "/api/jobs/estimate") {
        bodies.push(JSON.parse(String(init?.body)));
        const excluded = [{ light: { theta: 0, phi: 0 }, view: { theta: 0, phi: 0 }, reason: "the light arm must stay 5 deg from the camera" }];
        return respond({ seconds: 60, samples: 20, basis: "motion model", points: 272, excluded_count: 17, excluded });
      }
      return respond({}, 404);
    }));
    session.me = OPERATOR;
    const target = document.createElement("div");
    const app = mount(NewScan, { target });
    const { get, set, text } = form(target);
    await vi.waitFor(() => expect(target.querySelector("select[data-testid=rig] option")).not.toBeNull());
    set("material-mode", "other", "change");
    set("material", "wool");
    set("n", "20");
    set("plan-kind", "hemisphere", "change");
    set("light-set", "rings", "change");
    set("view-set", "rings", "change");
    set("light-step", "0");
    expect(text("error-plan.lights")).toBe("the ring step must be in (0, 90] degrees");
    for (const [id, value] of [["light-step", "30"], ["light-top", "60"], ["view-step", "30"], ["view-top", "60"]]) set(id, value);
    expect(get("local-error")).toBeNull();
    expect(target.textContent).toContain("289 pairs in the plan");
    await vi.waitFor(() => expect(text("reachable")).toContain("reaches 272 of the pairs; 17 are left out"), { timeout: 2000 });
    expect(bodies.at(-1)).toMatchObject({ material: "wool", plan: { kind: "hemisphere", lights: { theta_step: 30, theta_max: 60 }, views: { theta_step: 30, theta_max: 60 } } });

    set("plan-kind", "directions", "change");
    set("directions", "30,0,10,0\n95,0,10,0");
    expect(text("error-plan.directions")).toBe("line 2: theta must be in [0, 90] degrees");
    set("directions", "theta_l,phi_l,theta_v,phi_v\n30,0,10,0\n45,90,20,270");
    set("n", "2");
    expect(get("local-error")).toBeNull();
    expect(target.textContent).toContain("2 pairs in the plan");
    await vi.waitFor(() => expect(bodies.at(-1)).toMatchObject({ plan: { kind: "directions", directions: [{ light: { theta: 30 } }, { view: { phi: 270 } }] } }), { timeout: 2000 });
    unmount(app);
  });
});
