<script lang="ts">
  import { onMount } from "svelte";
  import { api, type JobIn, type Rig } from "../lib/api";
  import { checkN, duration, PAPER, planPoints } from "../lib/plan";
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
  let estimate = $state<string | null>(null);
  let apiError = $state<string | null>(null);
  let busy = $state(false);

  onMount(async () => {
    rigs = await api.rigs();
    if (!rig && rigs.length) rig = rigs[0].name;
  });

  const plan = $derived({ kind: "in-plane" as const, start, stop, resolution, light_offset: lightOffset });
  const points = $derived(planPoints(plan));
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
        apiError = null;
      } catch (e) {
        apiError = (e as Error).message;
      }
    }, 300);
  });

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
  <h3>Plan: the in-plane path <button onclick={paper} title="-79..79 deg in 1 deg steps, light 10 deg off, n = 30">the paper's setup</button></h3>
  <div class="row">
    <label>Start t (deg) <input type="number" data-testid="start" bind:value={start} /></label>
    <label>Stop t (deg) <input type="number" data-testid="stop" bind:value={stop} /></label>
    <label>Resolution (deg) <input type="number" step="any" data-testid="resolution" bind:value={resolution} /></label>
    <label>Light offset (deg) <input type="number" data-testid="offset" bind:value={lightOffset} /></label>
  </div>
  <div class="row">
    <label>Strategy
      <select data-testid="strategy" bind:value={strategy}>
        <option value="adaptive">adaptive</option><option value="paper">paper's rule</option><option value="uniform">uniform</option>
      </select>
    </label>
    <label>n (samples) <input type="number" data-testid="n" bind:value={n} /></label>
    <span class="muted">{"points" in points ? `${points.points} points on the path` : ""}</span>
  </div>
  {#if localError}<p class="error" data-testid="local-error">{localError}</p>{/if}
  {#if estimate}<p data-testid="estimate">Expected duration: {estimate}</p>{/if}
  {#if apiError}<p class="error" data-testid="api-error">{apiError}</p>{/if}
  <button class="primary" data-testid="submit" disabled={busy || !!denied("submit")} title={denied("submit") ?? "queue the scan"}
    onclick={submit}>Submit</button>
  <small class="muted">The server checks everything again; its message shows here when it refuses.</small>
</section>
