<script lang="ts">
  import { onDestroy, onMount } from "svelte";
  import { api, type Job, type LogEvent, type Rig } from "../lib/api";
  import { clockTime, connection, onReconnect } from "../lib/connection.svelte";
  import { EventStream } from "../lib/events";
  import { calibrationText } from "../lib/calibration";
  import { Latest } from "../lib/latest";
  import { applySample, jobName, jobState } from "../lib/live";
  import { duration, moved } from "../lib/plan";
  import { denied } from "../lib/session.svelte";

  let rigs = $state<Rig[]>([]);
  let jobs = $state<Job[]>([]);
  let logs = $state<Record<string, LogEvent[]>>({});
  let loaded = $state(false);
  let error = $state<string | null>(null);
  let busy = $state<Record<string, string>>({}); // rig or job -> what is being asked of it ("stopping…")
  let stream: EventStream | null = null;
  let timer: ReturnType<typeof setInterval> | undefined;
  let offReconnect: (() => void) | undefined;
  const latest = new Latest(); // loads answered out of order (events, the 5 s timer, actions): the older is dropped

  async function load(): Promise<void> {
    const ticket = latest.ticket();
    try {
      const [rs, js] = await Promise.all([api.rigs(), api.jobs({ limit: 200 })]);
      const entries = await Promise.all(rs.map(async (r) => [r.name, await api.rigEvents(r.name, 12)] as const));
      if (!latest.fresh(ticket)) return; // a later load is shown already
      [rigs, jobs, logs] = [rs, js, Object.fromEntries(entries)];
      loaded = true;
      error = null;
    } catch (e) {
      error = (e as Error).message;
    }
  }

  onMount(() => {
    load();
    stream = new EventStream((e) => (e.kind === "sample" ? applySample(e, jobs, rigs) : load()));
    offReconnect = onReconnect(load); // after a reconnect, whatever changed meanwhile
    timer = setInterval(load, 5000); // axis positions come with the heartbeat
  });
  onDestroy(() => {
    stream?.close();
    clearInterval(timer);
    offReconnect?.();
  });

  const active = (rig: string) => jobs.find((j) => j.rig === rig && (j.state === "running" || j.state === "paused"));
  const waiting = (rig: string) =>
    jobs.filter((j) => j.rig === rig && j.state === "queued").sort((a, b) => (a.queue_position ?? 0) - (b.queue_position ?? 0));
  const live = $derived(connection.state === "connected");

  async function act(what: string, doing: string, fn: () => Promise<unknown>): Promise<void> {
    busy = { ...busy, [what]: doing };
    try {
      await fn();
      error = null;
    } catch (e) {
      error = (e as Error).message;
    } finally {
      const { [what]: _, ...rest } = busy;
      busy = rest;
    }
    await load();
  }

  function cancel(job: Job): Promise<void> {
    if (!confirm(`Cancel ${jobName(job)} (${job.material})?${job.done ? " The samples taken so far are kept." : ""}`)) return Promise.resolve();
    return act(`job-${job.id}`, "cancelling…", () => api.act(job.id, "cancel"));
  }

  function reorder(rig: string, id: number, by: -1 | 1): Promise<void> {
    const order = moved(waiting(rig).map((j) => j.id), id, by);
    return act(`job-${id}`, "moving…", () => api.reorder(rig, order));
  }
  const when = (iso: string) => clockTime(new Date(iso).getTime());
  const upper = (s: string) => s.charAt(0).toUpperCase() + s.slice(1);
</script>

<h1>Rigs and queue</h1>
{#if error}<p class="error" data-testid="error">{error}</p>{/if}
<div class="grid">
  {#each rigs as rig (rig.name)}
    {@const job = active(rig.name)}
    {@const held = rig.state === "stopped" || rig.state === "error"}
    <section class="card" data-testid={`rig-${rig.name}`}>
      <h2>{rig.name} <span class={`state ${rig.state}`} data-testid="rig-state">{rig.state}</span></h2>
      {#if rig.message}<p class={held ? "error" : "muted"}>{rig.message}</p>{/if}
      <p class="muted">{rig.stage} stage, {rig.camera} camera{rig.camera === "virtual" && rig.needs_calibration ? " (camera mode)" : ""}{rig.worker ? `, worker ${rig.worker}` : ""}</p>
      {#if rig.needs_calibration}
        <p class={rig.calibration || rig.camera === "virtual" ? "muted" : "warn"} data-testid="calibration">
          {calibrationText(rig.name, rig.camera, rig.calibration)}</p>
      {/if}
      {#if rig.position}
        <p data-testid="position" class="axes" aria-label="axis positions">
          {#each Object.entries(rig.position) as [axis, deg] (axis)}<span class="nowrap">{axis} {deg.toFixed(2)}°</span>{" "}{/each}
        </p>
      {/if}
      <div class="row">
        <button class="danger" data-testid="estop" disabled={!!denied("control") || !!busy[rig.name]}
          onclick={() => act(rig.name, "stopping…", () => api.rigCommand(rig.name, "stop"))}>
          {busy[rig.name] === "stopping…" ? "STOPPING…" : "STOP"}</button>
        {#if held}
          <button disabled={!!denied("control") || !!busy[rig.name]} onclick={() => act(rig.name, "resetting…", () => api.rigCommand(rig.name, "reset"))}>
            {busy[rig.name] === "resetting…" ? "Resetting…" : "Reset"}</button>
          <button disabled={!!denied("control") || !!busy[rig.name]} title="move every axis to its home position"
            onclick={() => act(rig.name, "homing…", () => api.rigCommand(rig.name, "home"))}>
            {busy[rig.name] === "homing…" ? "Homing…" : "Home"}</button>
        {/if}
      </div>
      {#if denied("control")}<p class="muted">{denied("control")}</p>{/if}
      {#if job}
        <h3 data-testid="rig-job"><a href={`#/job/${job.id}`}>{upper(jobName(job))}</a>{job.scan_id !== null ? ` (job ${job.id})` : ""}: {job.material}
          <span class={`state ${jobState(job)}`}>{jobState(job)}</span></h3>
        <progress max={job.n} value={job.done} aria-label={`${jobName(job)}: samples taken`}></progress>
        <p data-testid="progress">{job.done} / {job.n} samples{#if job.state === "running" && live && job.eta_s !== null}, <span class="nowrap">{duration(job.eta_s)}</span> to go
          (done near {clockTime(Date.now() + job.eta_s * 1000)}){/if}</p>
        {#if job.error}<p class="muted">{job.error}</p>{/if}
        <div class="row">
          {#if job.state === "running"}
            <button disabled={!!denied("control") || !!busy[`job-${job.id}`]} onclick={() => act(`job-${job.id}`, "pausing…", () => api.act(job.id, "pause"))}>
              {busy[`job-${job.id}`] === "pausing…" ? "Pausing…" : "Pause"}</button>
          {:else}
            <button disabled={!!denied("control") || held || !!busy[`job-${job.id}`]} onclick={() => act(`job-${job.id}`, "resuming…", () => api.act(job.id, "resume"))}>
              {busy[`job-${job.id}`] === "resuming…" ? "Resuming…" : "Resume"}</button>
          {/if}
          <button disabled={!!denied("control") || !!busy[`job-${job.id}`]} onclick={() => cancel(job)}>Cancel</button>
        </div>
        {#if job.state === "paused" && held}<p class="warn" data-testid="resume-blocked">Resume waits for the rig: reset or home it first.</p>{/if}
      {:else}
        <p class="muted">No job running.</p>
      {/if}
      <h3>Queue ({rig.queued})</h3>
      <table class="queue">
        <tbody>
          {#each waiting(rig.name) as q, i (q.id)}
            {@const last = i === waiting(rig.name).length - 1}
            <tr data-testid="queued">
              <td><a href={`#/job/${q.id}`}>{jobName(q)}</a></td>
              <td>{q.material}, n = {q.n}{q.priority ? `, priority ${q.priority}` : ""}</td>
              <td class="nowrap">{duration(q.eta_s)}</td>
              <td class="nowrap">
                <button disabled={!!denied("control") || i === 0} aria-label={`run ${jobName(q)} earlier`} onclick={() => reorder(rig.name, q.id, -1)}>↑</button>
                <button disabled={!!denied("control") || last} aria-label={`run ${jobName(q)} later`} onclick={() => reorder(rig.name, q.id, 1)}>↓</button>
                <button disabled={!!denied("control")} onclick={() => cancel(q)}>Cancel</button>
              </td>
            </tr>
          {:else}
            <tr><td class="muted">empty</td></tr>
          {/each}
        </tbody>
      </table>
      {#if logs[rig.name]?.length}
        <details data-testid="rig-log">
          <summary>Log (latest {logs[rig.name].length})</summary>
          <ul class="log">{#each logs[rig.name] as e (e.id)}<li><time>{when(e.at)}</time> {e.text}</li>{/each}</ul>
        </details>
      {/if}
    </section>
  {:else}
    {#if loaded}<p class="muted">No rigs are configured on this server (see the docs: reference/configuration.html, rigs.toml).</p>{:else if !error}<p class="muted">Loading…</p>{/if}
  {/each}
</div>
