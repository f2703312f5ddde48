<script lang="ts">
  // One page for one scan, reached by its job's number (#/job/N, from the queue) or its scan number
  // (#/scan/N, from the archive): one heading, the job's controls, times and history, then the scan itself.
  import { onDestroy, onMount } from "svelte";
  import { api, ApiError, type Job, type LogEvent, type Rig, type Scan } from "../lib/api";
  import { clockTime, connection, onReconnect } from "../lib/connection.svelte";
  import { EventStream } from "../lib/events";
  import { Latest } from "../lib/latest";
  import { jobState } from "../lib/live";
  import { duration } from "../lib/plan";
  import { denied } from "../lib/session.svelte";
  import { preloadPlotly } from "../lib/Plot.svelte";
  import NotFound from "./NotFound.svelte";
  import ScanView from "./ScanView.svelte";

  let { jobId, scanId }: { jobId?: number; scanId?: number } = $props();
  let job = $state<Job | null>(null);
  let scan = $state<Scan | null>(null);
  let rig = $state<Rig | null>(null);
  let log = $state<LogEvent[]>([]);
  let missing = $state<string | null>(null);
  let error = $state<string | null>(null);
  let acting = $state<string | null>(null);
  let version = $state(0); // bumps with every stored sample: the scan view reloads
  // what the scan view holds: the one sample count and archive status this page shows
  let held = $state(0);
  let status = $state<string | null>(null);
  let now = $state(Date.now());
  let stream: EventStream | null = null;
  const latest = new Latest(); // loads and actions answered out of order: the older answer is dropped
  const FINAL = ["completed", "failed", "cancelled"];

  async function load(): Promise<void> {
    const ticket = latest.ticket();
    try {
      let [j, s] = [job, scan];
      if (jobId !== undefined) {
        j = await api.job(jobId);
        if (j.scan_id !== null && s?.id !== j.scan_id) s = await api.scan(j.scan_id);
      } else if (scanId !== undefined) {
        s = await api.scan(scanId);
        if (s.job_id !== null) j = await api.job(s.job_id);
      }
      if (!latest.fresh(ticket)) return; // a later answer is shown already
      [job, scan] = [j, s];
      if (j) {
        const [r, l] = await Promise.all([api.rigs().then((rs) => rs.find((x) => x.name === j.rig) ?? null), api.jobEvents(j.id)]);
        if (!latest.fresh(ticket)) return;
        [rig, log] = [r, l];
        if (!stream && !FINAL.includes(j.state)) follow(j.id);
      }
      error = null;
    } catch (e) {
      if (e instanceof ApiError && e.status === 404) missing = jobId !== undefined ? `job ${jobId}` : `scan ${scanId}`;
      else error = (e as Error).message;
    }
  }

  function follow(id: number): void {
    stream = new EventStream((e) => {
      if (!job) return;
      if (e.kind === "sample") {
        job.done = e.done ?? job.done;
        job.eta_s = e.eta_s ?? job.eta_s;
        if (job.scan_id === null) load();
        version += 1;
      } else {
        load();
        version += 1;
      }
    }, [id]);
  }

  onMount(() => {
    preloadPlotly(); // every scan page draws a plot: fetched beside the job and scan, not after them
    load();
    const timer = setInterval(() => (now = Date.now()), 1000);
    const off = onReconnect(() => {
      load();
      version += 1;
    });
    return () => {
      clearInterval(timer);
      off();
    };
  });
  onDestroy(() => stream?.close());

  async function act(action: "pause" | "resume" | "cancel"): Promise<void> {
    if (!job) return;
    if (action === "cancel" && !confirm(`Cancel ${scan ? `scan ${scan.id}` : `job ${job.id}`}? The samples taken so far are kept.`)) return;
    acting = action;
    const ticket = latest.ticket();
    try {
      const answer = await api.act(job.id, action);
      if (latest.fresh(ticket)) job = answer;
      error = null;
      await load();
    } catch (e) {
      error = (e as Error).message;
    } finally {
      acting = null;
    }
  }

  const at = (iso: string | null | undefined) => (iso ? new Date(iso) : null);
  const started = $derived(at(job?.started_at ?? scan?.started_at));
  const ended = $derived(at(job?.finished_at ?? scan?.finished_at));
  const elapsed = $derived(started ? ((ended?.getTime() ?? now) - started.getTime()) / 1000 : null);
  const live = $derived(connection.state === "connected");
  const running = $derived(job?.state === "running");
  const stopped = $derived(rig !== null && (rig.state === "stopped" || rig.state === "error"));
  // one state for the page: the job's (pausing while its pause waits for the sample in flight), unless the
  // archive knows worse of the scan (damaged: an image lost after its row was written)
  const archived = $derived(status ?? scan?.status ?? null);
  const shown = $derived(
    archived === "damaged" ? "damaged" : job ? (archived === "pausing" && job.state === "paused" ? "pausing" : jobState(job)) : (archived ?? ""),
  );
  // one sample count for the page: what its scan view holds (the images it shows), else the job's
  const count = $derived(scan ? held : (job?.done ?? 0));
  const when = (d: Date | null) => (d ? `${d.toLocaleDateString()} ${clockTime(d.getTime())}` : "–");
</script>

{#if missing}
  <NotFound what={missing} back="#/archive" backText="the archive" />
{:else}
  {#if error}<p class="error" data-testid="page-error">{error}</p>{/if}
  {#if job || scan}
    <h1>
      {#if scan}Scan {scan.id}: {scan.material}{:else if job}Job {job.id}: {job.material}{/if}
      <span class={`state ${shown}`} data-testid="job-state">{shown}</span>
      {#if !live && job && !FINAL.includes(job.state)}<small class="muted" data-testid="state-stale">(as of {clockTime(connection.asOf)})</small>{/if}
    </h1>
    <p class="muted">
      {#if scan && job}from <a href={`#/job/${job.id}`}>job {job.id}</a> on rig {job.rig} · {/if}
      {#if !scan && job}queued on rig {job.rig}; it gets a scan number when it starts ·{/if}
      {#if job}{job.strategy}, n = {job.n}, by {job.operator || "–"}{:else if scan}{scan.strategy || "imported"}, {scan.operator || "–"} ·
        <span data-testid="scan-count">{count} samples</span>{/if}
    </p>
    {#if scan?.processing}
      <p class="muted" data-testid="processing">Camera mode: images rectified to {scan.processing.texels} × {scan.processing.texels}
        texels, in {scan.processing.units}, with the calibration <code>{scan.processing.calibration}</code>
        (white reference {scan.processing.white_reference}).</p>
    {/if}
    {#if job}
      <section class="card" aria-label="progress">
        <progress max={job.n} value={count} data-testid="job-progress" aria-label="samples taken"></progress>
        <p data-testid="job-done">{count} / {job.n} samples ({Math.round((100 * count) / job.n)} %)
          {#if running && live && job.eta_s !== null}· about <span data-testid="eta" class="nowrap">{duration(job.eta_s)}</span> to go,
            done near {clockTime(now + job.eta_s * 1000)}{/if}
          {#if job.state === "queued" && job.queue_position !== null}· number {job.queue_position + 1} in the queue{/if}</p>
        <p class="muted" data-testid="times">submitted {when(at(job.created_at))} · started {when(started)} ·
          {ended ? `ended ${when(ended)}` : "not ended"} · elapsed <span class="nowrap">{duration(elapsed)}</span></p>
        {#if job.error}<p class={job.state === "failed" ? "error" : "warn"} data-testid="job-error">{job.error}</p>{/if}
        {#if job.state === "running" || job.state === "paused" || job.state === "queued"}
          <div class="row">
            {#if job.state === "running"}
              <button disabled={!!denied("control") || acting !== null} title={denied("control") ?? ""} onclick={() => act("pause")}>
                {acting === "pause" ? "Pausing…" : "Pause"}</button>
            {/if}
            {#if job.state === "paused"}
              <button disabled={!!denied("control") || stopped || acting !== null} onclick={() => act("resume")}>
                {acting === "resume" ? "Resuming…" : "Resume"}</button>
            {/if}
            <button disabled={!!denied("control") || acting !== null} onclick={() => act("cancel")}>
              {acting === "cancel" ? "Cancelling…" : "Cancel"}</button>
          </div>
          {#if denied("control")}<p class="muted">{denied("control")}</p>{/if}
          {#if job.state === "paused" && stopped}
            <p class="warn" data-testid="resume-blocked">Resume waits for the rig: it is {rig?.state}. Reset or home it on the
              <a href="#/">rigs view</a> first.</p>
          {/if}
        {/if}
      </section>
    {/if}
    {#if scan}
      <ScanView scanId={scan.id} {version} bind:held bind:status />
    {:else if job && job.state === "queued"}
      <p class="muted">Waiting for the rig.</p>
    {/if}
    {#if job && log.length}
      <details class="card" data-testid="job-log">
        <summary>History ({log.length} events)</summary>
        <ul class="log">
          {#each log as e (e.id)}<li><time>{when(at(e.at))}</time> {e.text}</li>{/each}
        </ul>
      </details>
    {/if}
  {:else if !error}
    <h1 class="muted">Loading {jobId !== undefined ? `job ${jobId}` : `scan ${scanId}`}…</h1>
  {:else}
    <h1>{jobId !== undefined ? `Job ${jobId}` : `Scan ${scanId}`}</h1>
  {/if}
{/if}
