<script lang="ts">
  import { onMount } from "svelte";
  import { api, ApiError, type JobIn, type Rig, type Scan } from "../lib/api";
  import { fieldLabel, humanise, type FieldError } from "../lib/form";
  import { checkN, duration, PAPER, parseDirections, placePair, planPoints, setDirections, type DirectionSpec } from "../lib/plan";
  import { denied } from "../lib/session.svelte";

  let rigs = $state<Rig[]>([]);
  let rigsError = $state<string | null>(null);
  let rigsLoaded = $state(false);
  let rig = $state("");
  // the material: on a simulated rig one it can render (a list, or the family's random:SEED), else a name
  let materialMode = $state<"list" | "random" | "other">("list");
  let listed = $state("");
  let seed = $state(1);
  let typed = $state("");
  let notes = $state("");
  let tags = $state("");
  let priority = $state(0);
  let strategy = $state<JobIn["strategy"]>("adaptive");
  let n = $state(30);
  let untilOn = $state(false); // a hemisphere scan: stop when good enough, n the ceiling
  let until = $state(0.98);
  let start = $state(PAPER.start ?? -79);
  let stop = $state(PAPER.stop ?? 79);
  let resolution = $state(PAPER.resolution ?? 1);
  let lightOffset = $state(PAPER.light_offset ?? -10);
  let kind = $state<"in-plane" | "hemisphere" | "directions">("in-plane");
  let listText = $state(""); // explicit directions, pasted or read from an uploaded file
  // a hemisphere's light and view sets: ubo81, or rings every `step` degrees up to `top`
  type SetForm = { set: "ubo81" | "rings"; step: number; top: number };
  let sets = $state<{ light: SetForm; view: SetForm }>({
    light: { set: "ubo81", step: 15, top: 75 },
    view: { set: "ubo81", step: 15, top: 75 },
  });
  let from = $state<Scan | null>(null); // the scan this form duplicates
  let touched = $state<Record<string, boolean>>({});
  let tried = $state(false); // Submit was pressed: every field's problem shows
  let reachable = $state<string | null>(null);
  let estimate = $state<string | null>(null);
  let server = $state<FieldError | null>(null); // the server's refusal, for as long as its field is unchanged
  let checking = $state(false); // an estimate is on its way
  let estimating: AbortController | null = null; // not state: the effect below must not depend on it
  let submitting: AbortController | null = $state(null);

  const chosen = $derived(rigs.find((r) => r.name === rig) ?? null);
  const simulated = $derived(!!chosen?.materials);
  const material = $derived(
    simulated ? (materialMode === "list" ? listed : materialMode === "random" ? `random:${seed}` : typed.trim()) : typed.trim(),
  );

  onMount(async () => {
    try {
      rigs = await api.rigs();
      if (!rig && rigs.length) rig = rigs[0].name;
    } catch (e) {
      rigsError = (e as Error).message;
    }
    rigsLoaded = true;
    const id = new URLSearchParams(location.hash.split("?")[1] ?? "").get("from");
    if (id && /^\d+$/.test(id)) {
      try {
        duplicate(await api.scan(Number(id)));
      } catch (e) {
        rigsError = `scan ${id} cannot be duplicated: ${(e as Error).message}`;
      }
    }
  });

  /** Fill the form from an archived scan: its rig, material, strategy, n, quality target, plan, priority 0, notes, tags. */
  function duplicate(scan: Scan): void {
    from = scan;
    if (scan.rig && rigs.some((r) => r.name === scan.rig)) rig = scan.rig;
    const names = rigs.find((r) => r.name === rig)?.materials ?? [];
    const random = /^random:(\d+)$/.exec(scan.material);
    if (random) [materialMode, seed] = ["random", Number(random[1])];
    else if (names.includes(scan.material)) [materialMode, listed] = ["list", scan.material];
    else [materialMode, typed] = ["other", scan.material];
    if (scan.strategy === "adaptive" || scan.strategy === "paper" || scan.strategy === "uniform") strategy = scan.strategy;
    n = scan.n;
    [untilOn, until] = scan.until != null ? [true, scan.until] : [false, until];
    notes = scan.notes;
    tags = scan.tags.join(", ");
    const p = scan.plan as Record<string, unknown>;
    if (p.kind === "hemisphere") {
      kind = "hemisphere";
      for (const which of ["light", "view"] as const) {
        const spec = p[which === "light" ? "lights" : "views"] as DirectionSpec;
        if (spec === "ubo81") sets[which] = { ...sets[which], set: "ubo81" };
        else if (typeof spec === "object" && "theta_step" in spec) sets[which] = { set: "rings", step: spec.theta_step, top: spec.theta_max };
        else if (typeof spec === "object" && "list" in spec) {
          kind = "directions"; // an explicit set (a Bonn import): its pairs as a list
        }
      }
      if (kind === "directions") {
        const [l, v] = [setDirections(p.lights as DirectionSpec), setDirections(p.views as DirectionSpec)];
        if (Array.isArray(l) && Array.isArray(v)) listText = l.flatMap((a) => v.map((b) => [...a, ...b].join(","))).join("\n");
      }
    } else if (p.kind === "directions") {
      kind = "directions";
      const pairs = (p.directions ?? []) as { light: { theta: number; phi: number }; view: { theta: number; phi: number } }[];
      listText = pairs.map((d) => [d.light.theta, d.light.phi, d.view.theta, d.view.phi].join(",")).join("\n");
    } else {
      kind = "in-plane";
      ({ start, stop, resolution, light_offset: lightOffset } = { ...PAPER, ...(p as object) } as Required<typeof PAPER>);
    }
  }

  const spec = (f: SetForm): DirectionSpec => (f.set === "ubo81" ? "ubo81" : { theta_step: f.step, theta_max: f.top });
  const lights = $derived(spec(sets.light));
  const views = $derived(spec(sets.view));
  const parsed = $derived(kind === "directions" ? parseDirections(listText) : null);
  const plan = $derived<JobIn["plan"]>(
    kind === "hemisphere"
      ? ({ kind: "hemisphere", lights, views } as JobIn["plan"])
      : kind === "directions"
        ? { kind: "directions", directions: parsed && "directions" in parsed ? parsed.directions : [] }
        : { kind: "in-plane" as const, start, stop, resolution, light_offset: lightOffset },
  );
  // the pairs a hemisphere has before the rig drops what it cannot reach (the estimate says how many remain)
  const points = $derived.by((): { points: number } | { field: string; message: string } => {
    if (kind === "directions") {
      if (!listText.trim()) return { field: "plan.directions", message: "paste or upload the (light, view) pairs" };
      return parsed && "directions" in parsed ? { points: parsed.directions.length } : { field: "plan.directions", message: parsed?.message ?? "" };
    }
    if (kind !== "hemisphere") return planPoints({ kind: "in-plane", start, stop, resolution, light_offset: lightOffset });
    const l = setDirections(lights);
    const v = setDirections(views);
    if (!Array.isArray(l)) return { field: "plan.lights", message: l.message };
    if (!Array.isArray(v)) return { field: "plan.views", message: v.message };
    if (l.length * v.length > 10000) return { field: "plan", message: `${l.length} x ${v.length} pairs; at most 10,000 are allowed` };
    return { points: l.length * v.length };
  });
  // what the form itself knows to be wrong, field by field (shown once a field was touched, or on Submit)
  const local = $derived.by(() => {
    const out: Record<string, string> = {};
    if ("message" in points) out[points.field] = points.message;
    else {
      const bad = checkN(n, points.points);
      if (bad) out.n = bad;
    }
    if (!material) out.material = simulated && materialMode === "list" ? "choose a material" : "give the material's name";
    if (!Number.isInteger(priority) || priority < -100 || priority > 100) out.priority = "a whole number from -100 to 100";
    if (!rig) out.rig = rigs.length ? "choose a rig" : "this server has no rig to run it";
    if (kind === "hemisphere" && untilOn && !(until > 0 && until <= 1)) out.until = "a sphere score above 0, at most 1";
    return out;
  });
  const body = $derived<JobIn>({
    rig,
    material,
    notes,
    strategy,
    n,
    ...(kind === "hemisphere" && untilOn ? { until } : {}),
    plan,
    priority,
    tags: tags.split(",").map((t) => t.trim()).filter(Boolean),
  });

  // the value of a request field in this body, to tell whether the user changed it since the server spoke
  function valueOf(field: string): string {
    const [head, sub] = field.split(".");
    const top = (body as unknown as Record<string, unknown>)[head];
    return JSON.stringify(sub && top && typeof top === "object" ? (top as Record<string, unknown>)[sub] : top);
  }
  const refusal = $derived(server && valueOf(server.field ?? "") === server.value ? server : null);
  const FIELDS = ["rig", "material", "n", "until", "priority", "strategy", "plan", "plan.start", "plan.stop", "plan.resolution",
    "plan.light_offset", "plan.lights", "plan.views", "plan.directions", "tags", "notes"];
  function problem(field: string): string | null {
    if (refusal?.field === field) return refusal.message;
    return touched[field] || tried ? (local[field] ?? null) : null;
  }
  const elsewhere = $derived(refusal && !FIELDS.includes(refusal.field ?? "") ? refusal : null);
  const blocking = $derived(Object.keys(local));
  const shownProblems = $derived(blocking.filter((f) => touched[f] || tried)); // Submit is off while any shows
  const touch = (field: string) => () => (touched = { ...touched, [field]: true });

  function refused(e: unknown): void {
    if (e instanceof ApiError && e.status === -1) return; // abandoned by the user
    // a key refused (revoked meanwhile): the banner says so, once, and Submit turns off with the key dropped
    if (e instanceof ApiError && e.status === 401) return void (server = null);
    const field = e instanceof ApiError ? e.field : null;
    let message = humanise((e as Error).message, field);
    if (field === "plan.directions" && parsed && "where" in parsed) message = placePair(message, parsed.where); // its line
    server = { field, message, value: valueOf(field ?? "") };
  }

  let timer: ReturnType<typeof setTimeout> | undefined;
  $effect(() => {
    const job = body;
    const bad = blocking.length > 0;
    clearTimeout(timer);
    estimating?.abort();
    estimating = null;
    checking = false;
    estimate = null;
    if (bad) return;
    timer = setTimeout(async () => {
      const control = new AbortController();
      estimating = control;
      checking = true;
      try {
        const e = await api.estimate(job, control.signal);
        estimate = `about ${duration(e.seconds)} for ${e.samples} samples (${e.basis})`;
        reachable = e.excluded_count
          ? `the rig reaches ${e.points} of the pairs; ${e.excluded_count} are left out (e.g. ${e.excluded?.[0]?.reason})`
          : null;
        server = null; // the server takes it now
      } catch (e) {
        refused(e);
      } finally {
        if (estimating === control) {
          estimating = null;
          checking = false;
        }
      }
    }, 300);
  });
  function stopChecking(): void {
    estimating?.abort();
  }

  async function upload(event: Event): Promise<void> {
    const file = (event.currentTarget as HTMLInputElement).files?.[0];
    if (file) listText = await file.text();
    touched = { ...touched, "plan.directions": true };
  }

  function paper(): void {
    ({ start, stop, resolution } = { start: -79, stop: 79, resolution: 1 });
    lightOffset = -10;
    n = 30;
  }

  async function submit(): Promise<void> {
    tried = true;
    if (blocking.length) return;
    const control = new AbortController();
    submitting = control;
    try {
      const job = await api.submit(body, control.signal);
      location.hash = `#/job/${job.id}`;
    } catch (e) {
      refused(e);
    } finally {
      submitting = null;
    }
  }
</script>

{#snippet error(field: string)}
  {@const p = problem(field)}
  {#if p}<small class="field-error" data-testid={`error-${field}`} id={`error-${field}`}>{p}</small>{/if}
{/snippet}

<h1>New scan</h1>
{#if from}<p class="muted" data-testid="duplicating">A copy of <a href={`#/scan/${from.id}`}>scan {from.id}</a> ({from.material}); change what you need.</p>{/if}
{#if rigsError}<p class="error" data-testid="rigs-error">{rigsError}</p>{/if}
<section class="card">
  <div class="row">
    <label>Rig
      <select data-testid="rig" bind:value={rig} onchange={touch("rig")}>
        {#each rigs as r (r.name)}<option value={r.name}>{r.name} ({r.state})</option>{/each}
      </select>
      {@render error("rig")}
    </label>
    {#if !rigsLoaded}
      <p class="muted">Loading the rigs…</p>
    {:else if simulated}
      <label>Material (simulated: the virtual camera renders it)
        <select data-testid="material-mode" bind:value={materialMode}>
          <option value="list">from the library</option><option value="random">the random family</option>
          <option value="other">another name (a label only)</option>
        </select></label>
      {#if materialMode === "list"}
        <label>Library material
          <select data-testid="material" bind:value={listed} onchange={touch("material")} aria-invalid={!!problem("material")}>
            <option value="" disabled>choose…</option>
            {#each chosen?.materials ?? [] as m (m)}<option value={m}>{m}</option>{/each}
          </select>
          {@render error("material")}</label>
      {:else if materialMode === "random"}
        <label>Seed (random:SEED) <input type="number" min="0" step="1" data-testid="material-seed" bind:value={seed} oninput={touch("material")} /></label>
      {:else}
        <label>Name <input data-testid="material" bind:value={typed} placeholder="e.g. sample 3 from the shelf" oninput={touch("material")} aria-invalid={!!problem("material")} />
          {@render error("material")}
          <small class="muted">The simulated camera knows no such material and renders {chosen?.default_material}.</small></label>
      {/if}
    {:else}
      <label>Material <input data-testid="material" bind:value={typed} placeholder="e.g. wool felt, sample 3" oninput={touch("material")} aria-invalid={!!problem("material")} />
        {@render error("material")}
        {#if chosen}<small class="muted">A real camera sees what is mounted on the rig: this names it.</small>{/if}</label>
    {/if}
  </div>
  <div class="row">
    <label>Tags (comma-separated) <input bind:value={tags} placeholder="e.g. batch-7, felt" /></label>
    <label>Priority (-100 to 100; higher runs first) <input type="number" step="1" data-testid="priority" bind:value={priority} oninput={touch("priority")} />
      {@render error("priority")}</label>
  </div>
  <label>Notes <textarea rows="2" bind:value={notes}></textarea></label>
  <label>Plan
    <select data-testid="plan-kind" bind:value={kind}>
      <option value="in-plane">the in-plane path (the paper's)</option>
      <option value="hemisphere">a hemisphere: every light x view pair of two direction sets</option>
      <option value="directions">explicit (light, view) pairs, visited in the order given</option>
    </select>
  </label>
  {@render error("plan")}
  {#if kind === "in-plane"}
    <h2 class="h3">Plan: the in-plane path <button onclick={paper} title="-79..79 deg in 1 deg steps, light 10 deg off, n = 30">the paper's setup</button></h2>
    <div class="row">
      <label>Start t (deg) <input type="number" data-testid="start" bind:value={start} oninput={touch("plan.start")} />{@render error("plan.start")}</label>
      <label>Stop t (deg) <input type="number" data-testid="stop" bind:value={stop} oninput={touch("plan.stop")} />{@render error("plan.stop")}</label>
      <label>Resolution (deg) <input type="number" step="any" data-testid="resolution" bind:value={resolution} oninput={touch("plan.resolution")} />{@render error("plan.resolution")}</label>
      <label>Light offset (deg) <input type="number" data-testid="offset" bind:value={lightOffset} oninput={touch("plan.light_offset")} />{@render error("plan.light_offset")}</label>
    </div>
  {:else if kind === "directions"}
    <h2 class="h3">Plan: explicit directions</h2>
    <label>One pair a line: theta_l, phi_l, theta_v, phi_v in degrees (CSV; a header and # comments are fine), or
      the API's JSON list
      <textarea rows="6" data-testid="directions" bind:value={listText} oninput={touch("plan.directions")}></textarea></label>
    {@render error("plan.directions")}
    <label>or upload a .csv or .json file <input type="file" accept=".csv,.json,.txt,text/csv,application/json" data-testid="directions-file" onchange={upload} /></label>
  {:else}
    <h2 class="h3">Plan: a hemisphere</h2>
    {#each ["light", "view"] as const as which (which)}
      <div class="row">
        <label>{which === "light" ? "Lights" : "Views"}
          <select data-testid={`${which}-set`} bind:value={sets[which].set}>
            <option value="ubo81">ubo81 (the Bonn set, 81)</option><option value="rings">rings</option>
          </select></label>
        {#if sets[which].set === "rings"}
          <label>every (deg) <input type="number" step="any" data-testid={`${which}-step`} bind:value={sets[which].step} oninput={touch(`plan.${which}s`)} /></label>
          <label>up to theta (deg) <input type="number" step="any" data-testid={`${which}-top`} bind:value={sets[which].top} oninput={touch(`plan.${which}s`)} /></label>
        {/if}
        {@render error(`plan.${which}s`)}
      </div>
    {/each}
    {#if reachable}<p class="muted" data-testid="reachable">{reachable}</p>{/if}
  {/if}
  <div class="row">
    <label>Strategy
      <select data-testid="strategy" bind:value={strategy}>
        <option value="adaptive">adaptive</option><option value="paper">paper's rule</option><option value="uniform">uniform</option>
      </select>
    </label>
    <label>n (samples) <input type="number" data-testid="n" bind:value={n} oninput={touch("n")} aria-invalid={!!problem("n")} />{@render error("n")}</label>
    <span class="muted">{"points" in points ? `${points.points} ${kind === "in-plane" ? "points on the path" : "pairs in the plan"}` : ""}</span>
  </div>
  {#if kind === "hemisphere"}
    <div class="row">
      <label><input type="checkbox" data-testid="until-on" bind:checked={untilOn} /> Stop when good enough</label>
      {#if untilOn}
        <label>at an estimated sphere score of <input type="number" step="0.005" min="0" max="1" data-testid="until" bind:value={until} oninput={touch("until")} aria-invalid={!!problem("until")} />{@render error("until")}</label>
        <span class="muted">n is then the most it takes</span>
      {/if}
    </div>
  {/if}
  <p aria-live="polite">
    {#if checking}<span data-testid="checking">Checking the plan with the server…</span>
      <button onclick={stopChecking}>stop checking</button>
    {:else if estimate}<span data-testid="estimate">Expected duration: {estimate}</span>{/if}
  </p>
  {#if elsewhere}<p class="error" data-testid="api-error">{elsewhere.message}</p>{/if}
  {#if shownProblems.length}
    <p class="error" data-testid="local-error">Fix {shownProblems.map(fieldLabel).join(", ")} above to submit.</p>
  {/if}
  <div class="row">
    <button class="primary" data-testid="submit" disabled={!!submitting || !!denied("submit") || shownProblems.length > 0}
      onclick={submit}>{submitting ? "Submitting…" : "Submit"}</button>
    {#if submitting}<button data-testid="abandon" onclick={() => submitting?.abort()}>Abandon</button>
      <small class="muted">Abandoning stops waiting; if the server queued the scan already, it is in the queue.</small>{/if}
  </div>
  {#if denied("submit")}<p class="muted" data-testid="submit-denied">{denied("submit")}</p>{/if}
  <small class="muted">The server checks everything again; if it refuses, its reason shows next to the field.</small>
</section>
