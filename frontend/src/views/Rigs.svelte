<script lang="ts">
  import { onDestroy, onMount } from "svelte";
  import { api, type Job, type Rig } from "../lib/api";
  import { EventStream } from "../lib/events";
  import { duration, moved } from "../lib/plan";
  import { denied } from "../lib/session.svelte";

  let rigs = $state<Rig[]>([]);
  let jobs = $state<Job[]>([]);
  let error = $state<string | null>(null);
  let live = $state(false);
  let stream: EventStream | null = null;
  let timer: ReturnType<typeof setInterval> | undefined;

  async function load(): Promise<void> {
    try {
      [rigs, jobs] = await Promise.all([api.rigs(), api.jobs({ limit: 200 })]);
      error = null;
    } catch (e) {
      error = (e as Error).message;
    }
  }

  onMount(() => {
    load();
    stream = new EventStream(
      (e) => {
        if (e.kind === "sample") {
          const j = jobs.find((x) => x.id === e.job);
          if (j) {
            j.done = e.done ?? j.done;
            j.eta_s = e.eta_s ?? j.eta_s;
          }
          const r = rigs.find((x) => x.name === e.rig);
          if (r && e.axes) r.position = e.axes as Record<string, number>; // where the sample was taken
        } else load();
      },
      [],
      undefined,
      undefined,
      (c) => {
        live = c;
        if (c) load(); // after a reconnect, whatever changed meanwhile
      },
    );
    timer = setInterval(load, 5000); // axis positions come with the heartbeat
  });
  onDestroy(() => {
    stream?.close();
    clearInterval(timer);
  });

  const active = (rig: string) => jobs.find((j) => j.rig === rig && (j.state === "running" || j.state === "paused"));
  const waiting = (rig: string) =>
    jobs.filter((j) => j.rig === rig && j.state === "queued").sort((a, b) => (a.queue_position ?? 0) - (b.queue_position ?? 0));

  async function act(fn: () => Promise<unknown>): Promise<void> {
    try {
      await fn();
      error = null;
    } catch (e) {
      error = (e as Error).message;
    }
    await load();
  }

  function reorder(rig: string, id: number, by: -1 | 1): Promise<void> {
    const order = moved(waiting(rig).map((j) => j.id), id, by);
    return act(() => api.reorder(rig, order));
  }
</script>

<h1>Rigs and queue <small class="muted" data-testid="live">{live ? "live" : "reconnecting…"}</small></h1>
{#if error}<p class="error" data-testid="error">{error}</p>{/if}
<div class="grid">
  {#each rigs as rig (rig.name)}
    {@const job = active(rig.name)}
    <section class="card" data-testid={`rig-${rig.name}`}>
      <h2>{rig.name} <span class={`state ${rig.state}`} data-testid="rig-state">{rig.state}</span></h2>
      {#if rig.message}<p class="error">{rig.message}</p>{/if}
      <p class="muted">{rig.stage} stage, {rig.camera} camera{rig.worker ? `, worker ${rig.worker}` : ""}</p>
      {#if rig.position}
        <p data-testid="position">
          {#each Object.entries(rig.position) as [axis, deg] (axis)}<span>{axis} {deg.toFixed(2)}°&nbsp;&nbsp;</span>{/each}
        </p>
      {/if}
      <div class="row">
        <button class="danger" data-testid="estop" disabled={!!denied("control")} title={denied("control") ?? "stop the stage now"}
          onclick={() => act(() => api.rigCommand(rig.name, "stop"))}>STOP</button>
        {#if rig.state === "stopped" || rig.state === "error"}
          <button disabled={!!denied("control")} title={denied("control") ?? ""} onclick={() => act(() => api.rigCommand(rig.name, "reset"))}>Reset</button>
        {/if}
      </div>
      {#if job}
        <h3>Job <a href={`#/job/${job.id}`}>{job.id}</a>: {job.material} <span class={`state ${job.state}`}>{job.state}</span></h3>
        <progress max={job.n} value={job.done}></progress>
        <p data-testid="progress">{job.done} / {job.n} samples, {duration(job.eta_s)} to go</p>
        {#if job.error}<p class="muted">{job.error}</p>{/if}
        <div class="row">
          {#if job.state === "running"}
            <button disabled={!!denied("control")} title={denied("control") ?? ""} onclick={() => act(() => api.act(job.id, "pause"))}>Pause</button>
          {:else}
            <button disabled={!!denied("control")} title={denied("control") ?? ""} onclick={() => act(() => api.act(job.id, "resume"))}>Resume</button>
          {/if}
          <button disabled={!!denied("control")} title={denied("control") ?? ""} onclick={() => act(() => api.act(job.id, "cancel"))}>Cancel</button>
        </div>
      {:else}
        <p class="muted">No job running.</p>
      {/if}
      <h3>Queue ({rig.queued})</h3>
      <table>
        <tbody>
          {#each waiting(rig.name) as q, i (q.id)}
            <tr data-testid="queued">
              <td><a href={`#/job/${q.id}`}>{q.id}</a></td>
              <td>{q.material}, n = {q.n}{q.priority ? `, priority ${q.priority}` : ""}</td>
              <td>{duration(q.eta_s)}</td>
              <td>
                <button disabled={!!denied("control") || i === 0} title={denied("control") ?? "run earlier"} onclick={() => reorder(rig.name, q.id, -1)}>↑</button>
                <button disabled={!!denied("control")} title={denied("control") ?? "run later"} onclick={() => reorder(rig.name, q.id, 1)}>↓</button>
                <button disabled={!!denied("control")} title={denied("control") ?? ""} onclick={() => act(() => api.act(q.id, "cancel"))}>Cancel</button>
              </td>
            </tr>
          {:else}
            <tr><td class="muted">empty</td></tr>
          {/each}
        </tbody>
      </table>
    </section>
  {:else}
    <p class="muted">No rigs yet.</p>
  {/each}
</div>
