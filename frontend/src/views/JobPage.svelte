<script lang="ts">
  import { onDestroy, onMount } from "svelte";
  import { api, type Job } from "../lib/api";
  import { EventStream } from "../lib/events";
  import { duration } from "../lib/plan";
  import { denied } from "../lib/session.svelte";
  import ScanView from "./ScanView.svelte";

  let { jobId }: { jobId: number } = $props();
  let job = $state<Job | null>(null);
  let error = $state<string | null>(null);
  let version = $state(0); // bumps with every stored sample: the scan view reloads
  let stream: EventStream | null = null;

  async function load(): Promise<void> {
    try {
      job = await api.job(jobId);
    } catch (e) {
      error = (e as Error).message;
    }
  }

  onMount(() => {
    load();
    stream = new EventStream(
      (e) => {
        if (!job) return;
        if (e.kind === "sample") {
          job.done = e.done ?? job.done;
          job.eta_s = e.eta_s ?? job.eta_s;
          if (job.scan_id === null) load();
          version += 1;
        } else if (e.kind === "job") {
          load();
          version += 1;
        }
      },
      [jobId],
    );
  });
  onDestroy(() => stream?.close());

  async function act(action: "pause" | "resume" | "cancel"): Promise<void> {
    try {
      job = await api.act(jobId, action);
    } catch (e) {
      error = (e as Error).message;
    }
  }
</script>

{#if error}<p class="error">{error}</p>{/if}
{#if job}
  <h1>Job {job.id}: {job.material} <span class={`state ${job.state}`} data-testid="job-state">{job.state}</span></h1>
  <section class="card">
    <progress max={job.n} value={job.done} data-testid="job-progress"></progress>
    <p data-testid="job-done">{job.done} / {job.n} samples ({Math.round((100 * job.done) / job.n)} %) · {job.strategy} on rig {job.rig}
      {#if job.eta_s}· {duration(job.eta_s)} to go{/if}</p>
    {#if job.error}<p class="muted">{job.error}</p>{/if}
    {#if job.state === "running" || job.state === "paused" || job.state === "queued"}
      <div class="row">
        {#if job.state === "running"}<button disabled={!!denied("control")} title={denied("control") ?? ""} onclick={() => act("pause")}>Pause</button>{/if}
        {#if job.state === "paused"}<button disabled={!!denied("control")} title={denied("control") ?? ""} onclick={() => act("resume")}>Resume</button>{/if}
        <button disabled={!!denied("control")} title={denied("control") ?? ""} onclick={() => act("cancel")}>Cancel</button>
      </div>
    {/if}
  </section>
  {#if job.scan_id !== null}
    <ScanView scanId={job.scan_id} {version} />
  {:else}
    <p class="muted">Waiting for the rig{job.queue_position !== null ? `: number ${job.queue_position + 1} in the queue` : ""}.</p>
  {/if}
{/if}
