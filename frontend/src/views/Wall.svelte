<script lang="ts">
  // Every rig at a glance, for a wall screen: state, its job, progress, ETA and the newest image, large and
  // live. `#/wall?kiosk` drops the navigation and every control (a screen nobody should click on).
  import { onDestroy, onMount } from "svelte";
  import { api, fileUrl, type Job, type Rig } from "../lib/api";
  import { clockTime, connection, onReconnect } from "../lib/connection.svelte";
  import { EventStream } from "../lib/events";
  import { Latest } from "../lib/latest";
  import { applySample, jobName, jobState } from "../lib/live";
  import { duration } from "../lib/plan";
  import { stopOnLeave } from "../lib/leave";

  let { kiosk = false }: { kiosk?: boolean } = $props();
  let rigs = $state<Rig[]>([]);
  let jobs = $state<Job[]>([]);
  let error = $state<string | null>(null);
  let stream: EventStream | null = null;
  let timer: ReturnType<typeof setInterval> | undefined;
  let off: (() => void) | undefined;
  let now = $state(Date.now());
  const latest = new Latest(); // loads answered out of order: the older is dropped

  async function load(): Promise<void> {
    const ticket = latest.ticket();
    try {
      const answer = await Promise.all([api.rigs(), api.jobs({ limit: 100 })]);
      if (!latest.fresh(ticket)) return; // a later load is shown already
      [rigs, jobs] = answer;
      error = null;
    } catch (e) {
      error = (e as Error).message;
    }
  }
  onMount(() => {
    load();
    stream = new EventStream((e) => (e.kind === "sample" ? applySample(e, jobs, rigs) : load()));
    off = onReconnect(load);
    timer = setInterval(() => {
      now = Date.now();
      if (now % 15000 < 1000) load(); // heartbeat positions and states now and then
    }, 1000);
  });
  onDestroy(() => {
    stream?.close();
    clearInterval(timer);
    off?.();
  });
  const current = (rig: string) =>
    jobs.find((j) => j.rig === rig && (j.state === "running" || j.state === "paused")) ??
    jobs.filter((j) => j.rig === rig && j.scan_id !== null).sort((a, b) => b.id - a.id)[0];
  const live = $derived(connection.state === "connected");
</script>

<div class:kiosk class="wall" data-testid="wall">
  <h1>{kiosk ? "btfscan" : "All rigs"} <small class="muted">{live ? `live · ${clockTime(now)}` : `not live: as of ${clockTime(connection.asOf)}`}</small></h1>
  {#if error}<p class="error">{error}</p>{/if}
  <div class="wall-grid">
    {#each rigs as rig (rig.name)}
      {@const job = current(rig.name)}
      <section class="card wall-rig" data-testid={`wall-${rig.name}`}>
        <h2>{rig.name} <span class={`state ${rig.state}`}>{rig.state}</span></h2>
        {#if rig.message}<p class="warn">{rig.message}</p>{/if}
        {#if job}
          {@const active = job.state === "running" || job.state === "paused"}
          <p data-testid="wall-job">{active ? "" : "last: "}{jobName(job)}{job.scan_id !== null ? ` (job ${job.id})` : ""} · {job.material}
            <span class={`state ${jobState(job)}`}>{jobState(job)}</span></p>
          <progress max={job.n} value={job.done} aria-label={`${rig.name}: samples taken`}></progress>
          <p class="big" data-testid="wall-progress">{job.done} / {job.n}
            {#if job.state === "running" && live && job.eta_s !== null}· <span class="nowrap">{duration(job.eta_s)}</span> to go (near {clockTime(now + job.eta_s * 1000)}){/if}</p>
          {#if job.scan_id !== null && job.done > 0}
            <img {@attach stopOnLeave} class="preview" alt={`${rig.name}: the newest image (sample ${job.done})`}
              src={fileUrl(`/api/scans/${job.scan_id}/samples/${job.done - 1}/thumbnail.png`, { size: 384 })} />
          {/if}
          {#if !kiosk}<p><a href={`#/job/${job.id}`}>open</a></p>{/if}
        {:else}
          <p class="muted">No scan yet.</p>
        {/if}
        {#if rig.queued}<p class="muted">{rig.queued} queued</p>{/if}
      </section>
    {:else}
      <p class="muted">No rigs.</p>
    {/each}
  </div>
  {#if !kiosk}<p class="muted">For a wall screen: <a href="#/wall?kiosk">#/wall?kiosk</a> shows this without navigation or controls.</p>{/if}
</div>
