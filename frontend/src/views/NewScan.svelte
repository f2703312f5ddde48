<script lang="ts">
  import { onMount } from "svelte";
  import { api, type JobIn, type Rig } from "../lib/api";
  import { checkN, duration, PAPER, parseDirections, planPoints, setDirections, type DirectionSpec } from "../lib/plan";
  import { denied } from "../lib/session.svelte";

  let rigs = $state<Rig[]>([]);
  let rig = $state("");
  let material = $state("");
  let notes = $state("");
  let tags = $state("");
  let strategy = $state<JobIn["strategy"]>("adaptive");
  let n = $state(30);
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
  let reachable = $state<string | null>(null);
  let estimate = $state<string | null>(null);
  let apiError = $state<string | null>(null);
  let busy = $state(false);

  onMount(async () => {
    rigs = await api.rigs();
    if (!rig && rigs.length) rig = rigs[0].name;
  });

  const spec = (f: SetForm): DirectionSpec => (f.set === "ubo81" ? "ubo81" : { theta_step: f.step, theta_max: f.top });
  const lights = $derived(spec(sets.light));
  const views = $derived(spec(sets.view));
  const listed = $derived(kind === "directions" ? parseDirections(listText) : null);
  const plan = $derived<JobIn["plan"]>(
    kind === "hemisphere"
      ? ({ kind: "hemisphere", lights, views } as JobIn["plan"])
      : kind === "directions"
        ? { kind: "directions", directions: listed && "directions" in listed ? listed.directions : [] }
        : { kind: "in-plane" as const, start, stop, resolution, light_offset: lightOffset },
  );
  // the pairs a hemisphere has before the rig drops what it cannot reach (the estimate says how many remain)
  const points = $derived.by((): { points: number } | { field: string; message: string } => {
    if (kind === "directions") {
      return listed && "directions" in listed ? { points: listed.directions.length } : { field: "plan.directions", message: listed?.message ?? "" };
    }
    if (kind !== "hemisphere") return planPoints({ kind: "in-plane", start, stop, resolution, light_offset: lightOffset });
    const l = setDirections(lights);
    const v = setDirections(views);
    if (!Array.isArray(l)) return { field: "plan.lights", message: l.message };
    if (!Array.isArray(v)) return { field: "plan.views", message: v.message };
    if (l.length * v.length > 10000) return { field: "plan", message: `${l.length} x ${v.length} pairs; at most 10,000 are allowed` };
    return { points: l.length * v.length };
  });
  const localError = $derived(
    "message" in points ? `${points.field}: ${points.message}` : (checkN(n, points.points) ?? (material.trim() ? null : "material: give the material's name")),
  );
  const body = $derived<JobIn>({
    rig,
    material,
    notes,
    strategy,
    n,
    plan,
    priority: 0,
    tags: tags.split(",").map((t) => t.trim()).filter(Boolean),
  });

  let timer: ReturnType<typeof setTimeout> | undefined;
  $effect(() => {
    const job = body;
    const bad = localError;
    clearTimeout(timer);
    estimate = null;
    if (bad || !job.rig) return;
    timer = setTimeout(async () => {
      try {
        const e = await api.estimate(job);
        estimate = `about ${duration(e.seconds)} for ${e.samples} samples (${e.basis})`;
        reachable = e.excluded_count
          ? `the rig reaches ${e.points} of the pairs; ${e.excluded_count} are left out (e.g. ${e.excluded?.[0]?.reason})`
          : null;
        apiError = null;
      } catch (e) {
        apiError = (e as Error).message;
      }
    }, 300);
  });

  async function upload(event: Event): Promise<void> {
    const file = (event.currentTarget as HTMLInputElement).files?.[0];
    if (file) listText = await file.text();
  }

  function paper(): void {
    ({ start, stop, resolution } = { start: -79, stop: 79, resolution: 1 });
    lightOffset = -10;
    n = 30;
  }

  async function submit(): Promise<void> {
    busy = true;
    try {
      const job = await api.submit(body);
      location.hash = `#/job/${job.id}`;
    } catch (e) {
      apiError = (e as Error).message;
    } finally {
      busy = false;
    }
  }
</script>

<h1>New scan</h1>
<section class="card">
  <div class="row">
    <label>Rig
      <select data-testid="rig" bind:value={rig}>
        {#each rigs as r (r.name)}<option value={r.name}>{r.name} ({r.state})</option>{/each}
      </select>
    </label>
    <label>Material <input data-testid="material" bind:value={material} placeholder="green-resin" /></label>
    <label>Tags (comma-separated) <input bind:value={tags} /></label>
  </div>
  <label>Notes <textarea rows="2" bind:value={notes}></textarea></label>
  <label>Plan
    <select data-testid="plan-kind" bind:value={kind}>
      <option value="in-plane">the in-plane path (the paper's)</option>
      <option value="hemisphere">a hemisphere: every light x view pair of two direction sets</option>
      <option value="directions">explicit (light, view) pairs, visited in the order given</option>
    </select>
  </label>
  {#if kind === "in-plane"}
    <h3>Plan: the in-plane path <button onclick={paper} title="-79..79 deg in 1 deg steps, light 10 deg off, n = 30">the paper's setup</button></h3>
    <div class="row">
      <label>Start t (deg) <input type="number" data-testid="start" bind:value={start} /></label>
      <label>Stop t (deg) <input type="number" data-testid="stop" bind:value={stop} /></label>
      <label>Resolution (deg) <input type="number" step="any" data-testid="resolution" bind:value={resolution} /></label>
      <label>Light offset (deg) <input type="number" data-testid="offset" bind:value={lightOffset} /></label>
    </div>
  {:else if kind === "directions"}
    <h3>Plan: explicit directions</h3>
    <label>One pair a line: theta_l, phi_l, theta_v, phi_v in degrees (CSV; a header and # comments are fine), or
      the API's JSON list
      <textarea rows="6" data-testid="directions" bind:value={listText}></textarea></label>
    <label>or upload a .csv or .json file <input type="file" accept=".csv,.json,.txt,text/csv,application/json" data-testid="directions-file" onchange={upload} /></label>
  {:else}
    <h3>Plan: a hemisphere</h3>
    {#each ["light", "view"] as const as which (which)}
      <div class="row">
        <label>{which === "light" ? "Lights" : "Views"}
          <select data-testid={`${which}-set`} bind:value={sets[which].set}>
            <option value="ubo81">ubo81 (the Bonn set, 81)</option><option value="rings">rings</option>
          </select></label>
        {#if sets[which].set === "rings"}
          <label>every (deg) <input type="number" step="any" data-testid={`${which}-step`} bind:value={sets[which].step} /></label>
          <label>up to theta (deg) <input type="number" step="any" data-testid={`${which}-top`} bind:value={sets[which].top} /></label>
        {/if}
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
    <label>n (samples) <input type="number" data-testid="n" bind:value={n} /></label>
    <span class="muted">{"points" in points ? `${points.points} ${kind === "in-plane" ? "points on the path" : "pairs in the plan"}` : ""}</span>
  </div>
  {#if localError}<p class="error" data-testid="local-error">{localError}</p>{/if}
  {#if estimate}<p data-testid="estimate">Expected duration: {estimate}</p>{/if}
  {#if apiError}<p class="error" data-testid="api-error">{apiError}</p>{/if}
  <button class="primary" data-testid="submit" disabled={busy || !!denied("submit")} title={denied("submit") ?? "queue the scan"}
    onclick={submit}>Submit</button>
  <small class="muted">The server checks everything again; its message shows here when it refuses.</small>
</section>
