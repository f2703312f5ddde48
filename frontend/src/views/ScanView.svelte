<script lang="ts">
  import { api, fileUrl, type Evaluation, type JobPlan, type Reconstruction, type Sample, type Scan } from "../lib/api";
  import Plot, { type Clicked } from "../lib/Plot.svelte";
  import { fromXY, polarLayout, xy } from "../lib/polar";
  import { theme } from "../lib/theme.svelte";
  import ImageViewer from "../lib/ImageViewer.svelte";
  import { exposureQuery, exposureText, type Exposure } from "../lib/exposure";
  import { setDirections, type DirectionSpec } from "../lib/plan";
  import { denied } from "../lib/session.svelte";
  import { stopOnLeave } from "../lib/leave";
  import { lastOrder, withNewer } from "../lib/live";

  // `held` and `status`: what the page shows of the scan (its sample count and archive status), for the page
  // around it to say once: one count and one state per page
  let {
    scanId,
    version = 0,
    held = $bindable(0),
    status = $bindable(null),
  }: { scanId: number; version?: number; held?: number; status?: string | null } = $props();
  let scan = $state<Scan | null>(null);
  let samples = $state<Sample[]>([]);
  let evaluation = $state<Evaluation | null>(null);
  let error = $state<string | null>(null);
  let evaluating = $state(false);
  let progress = $state<Evaluation | null>(null);

  // one load at a time: samples that arrive while one is in flight are fetched together by one more after it,
  // so a fast scan costs the server as many reloads as it can answer, not one per sample
  let loading = false;
  let again = false;
  let heldOf = -1; // the scan whose samples are in `samples`
  async function load(): Promise<void> {
    if (loading) {
      again = true;
      return;
    }
    loading = true;
    try {
      do {
        again = false;
        try {
          // the samples the page holds of this scan grow by the newer ones alone (a 272-sample list is 105 kB)
          const kept = heldOf === scanId ? samples : [];
          const [s, newer] = await Promise.all([api.scan(scanId), api.samples(scanId, kept.length ? lastOrder(kept) : undefined)]);
          [scan, samples, heldOf] = [s, withNewer(kept, newer), scanId];
          [held, status] = [samples.length, s.status];
          error = null;
        } catch (e) {
          error = (e as Error).message;
        }
      } while (again);
    } finally {
      loading = false;
    }
  }

  $effect(() => {
    void version;
    load();
  });

  // the cylinder or sphere preview follows the samples one render at a time: a new one is asked for when the
  // last has arrived (the server renders each sample count once; a render per sample would queue behind)
  let previewN = $state(0);
  let previewBusy = $state(false);
  $effect(() => {
    if (!previewBusy && samples.length !== previewN) {
      previewBusy = samples.length > 0;
      previewN = samples.length;
    }
  });
  const previewDone = () => (previewBusy = false);

  // notes and tags, edited in place (an operator)
  let editing = $state(false);
  let editNotes = $state("");
  let editTags = $state("");
  let saving = $state(false);
  let editError = $state<string | null>(null);
  function startEdit(): void {
    if (!scan) return;
    [editNotes, editTags, editError, editing] = [scan.notes, scan.tags.join(", "), null, true];
  }
  async function saveEdit(): Promise<void> {
    saving = true;
    try {
      scan = await api.editScan(scanId, { notes: editNotes, tags: editTags.split(",").map((t) => t.trim()).filter(Boolean) });
      editing = false;
    } catch (e) {
      editError = (e as Error).message;
    } finally {
      saving = false;
    }
  }

  // the images: one exposure for all (or each its own), a viewer in angle order, a lightbox
  let exposure = $state<Exposure>({ mode: "own", stops: 0 });
  let sharedWhite = $state<number | null>(null);
  $effect(() => {
    if (exposure.mode === "scan" && samples.length) api.exposure(scanId).then((e) => (sharedWhite = e.white), () => (sharedWhite = null));
  });
  let viewing = $state(0); // index into byAngle
  let boxed = $state(0);
  let lightbox: HTMLDialogElement | undefined = $state();
  function open(order: number): void {
    boxed = Math.max(0, byAngle.findIndex((s) => s.order === order));
    lightbox?.showModal();
  }
  function boxKeys(e: KeyboardEvent): void {
    if (e.key === "ArrowRight") boxed = Math.min(byAngle.length - 1, boxed + 1);
    else if (e.key === "ArrowLeft") boxed = Math.max(0, boxed - 1);
    else return;
    e.preventDefault();
  }
  const caption = (s: Sample) =>
    `${s.order + 1}: light ${s.theta_l.toFixed(1)}°/${s.phi_l.toFixed(0)}°, view ${s.theta_v.toFixed(1)}°/${s.phi_v.toFixed(0)}°`;

  const kind = $derived((scan?.plan?.kind as string | undefined) ?? "in-plane");
  const latest = $derived(scan?.estimates?.length ? scan.estimates[scan.estimates.length - 1] : null);
  const inPlane = $derived(kind === "in-plane");
  const hemisphere = $derived(kind === "hemisphere");
  let sphereLight = $state("45,0");
  let jobPlan = $state<JobPlan | null>(null);
  // asked once: these follow numbers and flags, which do not change with each reload of the scan
  const jobId = $derived(scan?.job_id ?? null);
  const evaluated = $derived(!!scan?.evaluated);
  const reconstructed = $derived(!!scan?.reconstructed);
  $effect(() => {
    if (hemisphere && jobId !== null) api.jobPlan(jobId).then((p) => (jobPlan = p), () => (jobPlan = null));
  });

  // a hemisphere scan: its light and view directions on two polar plots (radius theta, angle phi), the samples
  // coloured by acquisition order on a fixed scale (1 .. n: a colour keeps its meaning as samples arrive)
  function polar(which: "lights" | "views"): object[] {
    const spec = (scan?.plan as Record<string, unknown> | undefined)?.[which] as DirectionSpec | undefined;
    const planned = spec ? setDirections(spec) : [];
    const dirs = Array.isArray(planned) ? planned.map(([theta, phi]) => ({ theta, phi })) : [];
    const light = which === "lights";
    // a direction is unreachable only if every pair it is in is (ubo81 x ubo81: each light's light = view pair
    // alone, so no light is); one with some pairs left out says how many on hover
    const other = (scan?.plan as Record<string, unknown> | undefined)?.[light ? "views" : "lights"] as DirectionSpec | undefined;
    const others = other ? setDirections(other) : [];
    const partners = Array.isArray(others) ? others.length : 0;
    const out = new Map<string, { theta: number; phi: number; reasons: string[] }>();
    for (const e of jobPlan?.excluded ?? []) {
      const d = light ? e.light : e.view;
      const k = spot(d.theta, d.phi);
      out.set(k, { ...d, reasons: [...(out.get(k)?.reasons ?? []), e.reason] });
    }
    const lost = [...out.values()].filter((d) => partners > 0 && d.reasons.length >= partners);
    const taken = samples.map((s) => (light ? { theta: s.theta_l, phi: s.phi_l } : { theta: s.theta_v, phi: s.phi_v }));
    const left = (d: { theta: number; phi: number }) => out.get(spot(d.theta, d.phi))?.reasons.length ?? 0;
    return [
      { type: "scatter", mode: "markers", name: "planned", ...xy(dirs), marker: { size: 5, color: "#bbb" },
        text: dirs.map((d) => `planned: theta ${d.theta}°, phi ${d.phi}°${left(d) ? ` (${left(d)} of its ${partners} pairs out of the rig's reach)` : ""}`),
        hoverinfo: "text" },
      { type: "scatter", mode: "markers", name: "unreachable", ...xy(lost), marker: { size: 7, color: "#999", symbol: "x" },
        text: lost.map((d) => `no pair reachable: ${d.reasons[0]}`), hoverinfo: "text" },
      { type: "scatter", mode: "markers", name: "samples", ...xy(taken),
        customdata: samples.map((s) => s.order + 1),
        text: taken.map((d) => `theta ${d.theta}°, phi ${d.phi}°`),
        marker: { size: 8, color: samples.map((s) => s.order + 1), ...orderScale() },
        hovertemplate: "%{text}<br>sample %{customdata}<extra></extra>" },
    ];
  }
  const spot = (theta: number, phi: number) => `${theta.toFixed(3)},${phi.toFixed(3)}`;
  // acquisition order as a colour scale with its legend, fixed to 1 .. n
  const orderScale = () => ({
    colorscale: "Viridis", cmin: 1, cmax: Math.max(2, scan?.n ?? samples.length),
    colorbar: { title: { text: "order" }, thickness: 12, len: 0.8 },
  });
  // the direction picker: a light and a view (typed, or clicked on the polar plots) and the nearest sample
  let pick = $state({ theta_l: 45, phi_l: 0, theta_v: 0, phi_v: 0 });
  function unit(theta: number, phi: number): [number, number, number] {
    const [t, p] = [(theta * Math.PI) / 180, (phi * Math.PI) / 180];
    return [Math.sin(t) * Math.cos(p), Math.sin(t) * Math.sin(p), Math.cos(t)];
  }
  function angle(a: [number, number, number], b: [number, number, number]): number {
    return (Math.acos(Math.min(1, Math.max(-1, a[0] * b[0] + a[1] * b[1] + a[2] * b[2]))) * 180) / Math.PI;
  }
  const nearest = $derived.by(() => {
    const [l, v] = [unit(pick.theta_l, pick.phi_l), unit(pick.theta_v, pick.phi_v)];
    let best: { sample: Sample; off: number } | null = null;
    for (const s of samples) {
      const off = angle(l, unit(s.theta_l, s.phi_l)) + angle(v, unit(s.theta_v, s.phi_v));
      if (!best || off < best.off) best = { sample: s, off };
    }
    return best;
  });
  const picked = (which: "l" | "v") => (p: Clicked) => {
    if (p.x === undefined || p.y === undefined) return;
    const d = fromXY(p.x, p.y);
    pick = which === "l" ? { ...pick, theta_l: d.theta, phi_l: d.phi } : { ...pick, theta_v: d.theta, phi_v: d.phi };
  };
  const polarView = $derived(polarLayout(theme.dark ? "#444" : "#ddd"));
  const points = $derived.by(() => {
    const p = scan?.plan as { start?: number; stop?: number; resolution?: number } | undefined;
    if (!p?.resolution || p.start === undefined || p.stop === undefined) return 0;
    return Math.round((p.stop - p.start) / p.resolution) + 1;
  });
  // in-plane: every point of the path; a hemisphere: every pair its rig reaches (all of them, if imported)
  const pairs = $derived.by(() => {
    if (!hemisphere) return 0;
    if (jobPlan) return jobPlan.points;
    const p = scan?.plan as Record<string, DirectionSpec> | undefined;
    const [l, v] = p ? [setDirections(p.lights), setDirections(p.views)] : [[], []];
    return Array.isArray(l) && Array.isArray(v) ? l.length * v.length : 0;
  });
  const dense = $derived(
    (inPlane && points > 0 && samples.length === points) || (hemisphere && pairs > 0 && samples.length === pairs),
  );
  const byT = $derived([...samples].sort((a, b) => (a.t ?? 0) - (b.t ?? 0)));
  // angle order: along the path for in-plane scans; by view, then light, for a hemisphere
  const byAngle = $derived(
    inPlane
      ? byT
      : [...samples].sort((a, b) => a.theta_v - b.theta_v || a.phi_v - b.phi_v || a.theta_l - b.theta_l || a.phi_l - b.phi_l),
  );
  const showSample = (p: Clicked) => {
    const order = typeof p.customdata === "number" ? p.customdata - 1 : null;
    if (order !== null) viewing = Math.max(0, byAngle.findIndex((s) => s.order === order));
  };
  const newest = $derived(samples.length ? samples[samples.length - 1] : null);
  // the in-plane placement: x over the whole planned path (not only where samples fell so far), each sample
  // coloured by its order on a fixed 1 .. n scale with a legend, its order and values on hover
  const placement = $derived([
    { type: "scatter", x: byT.map((s) => s.t), y: byT.map((s) => s.mean_luminance), mode: "lines", name: "mean luminance",
      line: { color: "#888", width: 1 }, hoverinfo: "skip" },
    {
      type: "scatter",
      x: samples.map((s) => s.t),
      y: samples.map((s) => s.mean_luminance),
      mode: "markers",
      name: "samples",
      customdata: samples.map((s) => s.order + 1),
      marker: { size: 9, color: samples.map((s) => s.order + 1), ...orderScale() },
      hovertemplate: "sample %{customdata}<br>t = %{x}°<br>mean luminance %{y:.4g}<extra></extra>",
    },
  ]);
  const placementLayout = $derived.by(() => {
    const p = scan?.plan as { start?: number; stop?: number } | undefined;
    const pad = p?.start !== undefined && p?.stop !== undefined ? Math.max(1, (p.stop - p.start) * 0.02) : 0;
    return {
      xaxis: { title: { text: "t: signed view angle on the path (deg)" },
        ...(p?.start !== undefined && p?.stop !== undefined ? { range: [p.start - pad, p.stop + pad] } : {}) },
      yaxis: { title: { text: "mean luminance (linear HDR radiance, relative units)" }, rangemode: "tozero" },
      showlegend: false,
      hovermode: "closest",
    };
  });

  $effect(() => {
    if (dense && evaluated) api.evaluation(scanId).then((e) => (evaluation = e), () => (evaluation = null));
  });

  // the whole BTF of a hemisphere scan, reconstructed on the server: the stored one, or one being made
  let rebuilt = $state<Reconstruction | null>(null);
  let rebuilding = $state(false);
  let rebuildMethod = $state<"auto" | "prior" | "interpolation">("auto");
  const ended = $derived(!!scan && !["queued", "running", "pausing", "paused"].includes(scan.status));
  $effect(() => {
    if (hemisphere && ended && reconstructed) api.reconstruction(scanId).then((r) => (rebuilt = r), () => (rebuilt = null));
  });
  async function rebuild(): Promise<void> {
    rebuilding = true;
    try {
      let current = await api.reconstruct(scanId, rebuildMethod);
      rebuilt = current;
      while (current.state === "running") {
        await new Promise((r) => setTimeout(r, 500));
        current = await api.reconstruction(scanId);
        rebuilt = current;
      }
      if (current.state === "failed") error = `the reconstruction failed: ${current.error}`;
    } catch (e) {
      error = (e as Error).message;
    } finally {
      rebuilding = false;
    }
  }

  async function evaluate(): Promise<void> {
    evaluating = true;
    try {
      const ns = inPlane ? [5, 10, 15, 20, 30, 40, 60].filter((n) => n <= points) : undefined; // hemisphere: 2, 5, 10 %
      let current = await api.evaluate(scanId, ns);
      progress = current;
      while (current.state === "running") {
        // the server evaluates in the background: follow its progress
        await new Promise((r) => setTimeout(r, 500));
        current = await api.evaluation(scanId);
        progress = current;
      }
      if (current.state === "failed") error = `the evaluation failed: ${current.error}`;
      else evaluation = current;
    } catch (e) {
      error = (e as Error).message;
    } finally {
      evaluating = false;
      progress = null;
    }
  }

  const curves = $derived(
    evaluation
      ? [...new Set(evaluation.scores.map((s) => s.strategy))].map((st) => ({
          x: evaluation!.scores.filter((s) => s.strategy === st).map((s) => s.n),
          y: evaluation!.scores.filter((s) => s.strategy === st).map((s) => s.ssim),
          mode: "lines+markers",
          name: st,
        }))
      : [],
  );
</script>

{#if error}<p class="error">{error}</p>{/if}
{#if scan}
  <section class="card">
    {#if scan.until != null || scan.tags.length}<p class="muted" data-testid="scan-status-line">
      {#if scan.until != null}
        <span data-testid="quality">Stops at an estimated sphere score of {scan.until}{#if latest}: {latest.sphere.toFixed(3)} after {latest.samples} samples ({latest.method}){#if latest.sphere >= scan.until}{#if latest.views_measured === false}, not stopping before every view of its layout has a sample{:else}, reached{/if}{/if}{:else}: no estimate yet (one after each batch of 16, from 20 samples){/if}</span>
      {/if}
      {#if scan.tags.length}{scan.until != null ? " · " : ""}Tags {scan.tags.join(", ")}{/if}</p>{/if}
    {#if editing}
      <form class="edit" onsubmit={(e) => { e.preventDefault(); saveEdit(); }}>
        <label>Notes <textarea rows="3" bind:value={editNotes} data-testid="edit-notes"></textarea></label>
        <label>Tags (comma-separated) <input bind:value={editTags} data-testid="edit-tags" /></label>
        <div class="row">
          <button class="primary" type="submit" data-testid="save-edit" disabled={saving}>{saving ? "Saving…" : "Save"}</button>
          <button type="button" onclick={() => (editing = false)}>Cancel</button>
        </div>
        {#if editError}<p class="error">{editError}</p>{/if}
      </form>
    {:else}
      {#if scan.notes}<p data-testid="scan-notes">{scan.notes}</p>{/if}
      {#if !denied("submit")}<button class="small" data-testid="edit" onclick={startEdit}>edit notes and tags</button>{/if}
    {/if}
    <div class="row">
      {#if scan.status === "queued"}
        <p class="muted" data-testid="scan-queued">Reserved for job {scan.job_id}, which has not begun: nothing to download yet.</p>
      {:else}
        <a href={fileUrl(`/api/scans/${scan.id}/export.zip`)} download data-testid="download-zip">dataset (zip)</a>
        <a href={fileUrl(`/api/scans/${scan.id}/export`, { format: "ubo2003" })} download data-testid="download-ubo">Bonn layout (EXR)</a>
        <a href={fileUrl(`/api/scans/${scan.id}/export`, { format: "ubo2003", images: "half" })} download data-testid="download-ubo-half"
          title="16-bit floats: a third of the size, 3 significant digits">Bonn layout (half-float EXR)</a>
        <a href={fileUrl(`/api/scans/${scan.id}/export`, { format: "ubo2003", images: "jpeg" })} download>Bonn layout (JPEG)</a>
      {/if}
      {#if inPlane && samples.length}
        <a href={fileUrl(`/api/scans/${scan.id}/cylinder.png`)} download data-testid="download-cylinder-png">cylinder (PNG)</a>
        <a href={fileUrl(`/api/scans/${scan.id}/cylinder.exr`)} download>cylinder (EXR)</a>
      {/if}
      {#if scan.plan?.kind}<a href={`#/new?from=${scan.id}`} data-testid="duplicate">duplicate this scan…</a>{/if}
    </div>
  </section>
  <div class="grid">
    {#if hemisphere}
      <section class="card">
        <h2 class="h3">Lights (radius theta, angle phi; colour: acquisition order{jobPlan?.excluded.length ? `; ${jobPlan.excluded.length} pairs out of the rig's reach, on hover; x: a direction none of whose pairs it reaches` : ""})</h2>
        <Plot testid="polar-lights" data={polar("lights")} layout={polarView} onpoint={picked("l")} />
        <h2 class="h3">Views</h2>
        <Plot testid="polar-views" data={polar("views")} layout={polarView} onpoint={picked("v")} />
        <h2 class="h3">Nearest measured image (click a direction above, or type one)</h2>
        <div class="row">
          <label>light theta <input type="number" step="any" data-testid="pick-theta-l" bind:value={pick.theta_l} /></label>
          <label>phi <input type="number" step="any" data-testid="pick-phi-l" bind:value={pick.phi_l} /></label>
          <label>view theta <input type="number" step="any" data-testid="pick-theta-v" bind:value={pick.theta_v} /></label>
          <label>phi <input type="number" step="any" data-testid="pick-phi-v" bind:value={pick.phi_v} /></label>
        </div>
        {#if nearest}
          {@const s = nearest.sample}
          <p data-testid="picked">sample {s.order + 1}: light {s.theta_l}°/{s.phi_l}°, view {s.theta_v}°/{s.phi_v}°
            ({nearest.off.toFixed(1)}° away)</p>
          <img {@attach stopOnLeave} class="preview" alt="the nearest measured sample" data-testid="picked-image"
            src={fileUrl(`/api/scans/${scan.id}/samples/${s.order}/thumbnail.png`, { size: 256 })} />
        {/if}
      </section>
    {:else}
      <section class="card">
        <h2 class="h3">Sample placement (colour: acquisition order; hover for each sample)</h2>
        <Plot testid="placement" data={placement} layout={placementLayout} onpoint={showSample} />
        <p class="muted">Click a sample to see it in the viewer below.</p>
      </section>
    {/if}
    <section class="card">
      {#if newest}
        <h2 class="h3">Newest sample ({newest.order + 1}: {inPlane
            ? `t = ${newest.t ?? "–"}°`
            : `light ${newest.theta_l}°/${newest.phi_l}°, view ${newest.theta_v}°/${newest.phi_v}°`})</h2>
        <img {@attach stopOnLeave} class="preview" alt="newest sample" data-testid="newest" src={fileUrl(`/api/scans/${scan.id}/samples/${newest.order}/thumbnail.png`, { size: 512 })} />
      {/if}
      {#if inPlane && samples.length}
        <h2 class="h3">Cylinder from the samples so far</h2>
        <img {@attach stopOnLeave} class="preview" alt="cylinder preview" data-testid="cylinder" src={fileUrl(`/api/scans/${scan.id}/cylinder.png`, { n: previewN })} onload={previewDone} onerror={previewDone} />
      {/if}
      {#if hemisphere && samples.length}
        <h2 class="h3">Sphere from the samples so far</h2>
        <label>light (theta, phi from the view)
          <select bind:value={sphereLight} data-testid="sphere-light">
            <option value="0,0">frontal (0°)</option>
            <option value="45,0">45°</option>
            <option value="70,0">grazing (70°)</option>
          </select></label>
        <img {@attach stopOnLeave} class="preview" alt="sphere preview" data-testid="sphere" src={fileUrl(`/api/scans/${scan.id}/sphere.png`, { light: sphereLight, n: previewN })} onload={previewDone} onerror={previewDone} />
        <p class="row">
          <a href={fileUrl(`/api/scans/${scan.id}/sphere.png`, { light: sphereLight, size: 512 })} download={`scan${String(scan.id).padStart(6, "0")}-sphere-${sphereLight.replace(",", "-")}.png`}
            data-testid="download-sphere-png">sphere, this light (PNG, 512 px)</a>
          <a href={fileUrl(`/api/scans/${scan.id}/sphere.exr`, { light: sphereLight, size: 512 })} download
            data-testid="download-sphere-exr">sphere (EXR, linear)</a>
        </p>
      {/if}
    </section>
  </div>
  {#if hemisphere && ended}
    <section class="card" aria-label="the whole BTF">
      <h2 class="h3">The whole BTF</h2>
      <p class="muted">Every pair of the plan from this scan's {samples.length} samples, made on the server; the manifest says which pairs were measured.</p>
      <div class="row">
        <label>Reconstructor
          <select data-testid="reconstruct-method" bind:value={rebuildMethod}>
            <option value="auto">auto (the one that cross-validates best)</option>
            <option value="prior">the learned prior</option>
            <option value="interpolation">interpolation</option>
          </select></label>
        <button data-testid="reconstruct" disabled={rebuilding || !!denied("submit")} title={denied("submit") ?? "reconstruct every pair in the background"} onclick={rebuild}>
          {rebuilding ? "reconstructing…" : rebuilt?.state === "done" ? "reconstruct again" : "reconstruct every pair"}</button>
      </div>
      {#if rebuilt}
        <p data-testid="reconstruction" aria-live="polite">
          {#if rebuilt.state === "running"}{rebuilt.done} of {rebuilt.pairs} pairs written
          {:else if rebuilt.state === "failed"}failed: {rebuilt.error}
          {:else}{rebuilt.pairs} pairs from {rebuilt.samples} samples, made by {rebuilt.made_by} ({rebuilt.method}):
            <a href={fileUrl(`/api/scans/${scan.id}/reconstruction/export`)} download data-testid="download-reconstruction">dataset (zip)</a>
            <a href={fileUrl(`/api/scans/${scan.id}/reconstruction/export`, { format: "ubo2003" })} download data-testid="download-reconstruction-ubo">Bonn layout (EXR)</a>
            <a href={fileUrl(`/api/scans/${scan.id}/reconstruction/export`, { format: "ubo2003", images: "half" })} download
              title="16-bit floats: a third of the size">Bonn layout (half-float EXR)</a>
          {/if}
        </p>
      {/if}
    </section>
  {/if}
  {#if dense}
    <section class="card">
      <h2 class="h3">Strategy comparison on this dense scan {inPlane ? "(the paper's Figure 6)" : "(the sphere score)"}</h2>
      {#if evaluation}
        <Plot testid="comparison" data={curves} layout={{ xaxis: { title: { text: "n" } }, yaxis: { title: { text: evaluation.score === "sphere" ? "sphere score (SSIM of the renders)" : "SSIM of the cylinder" } } }} />
      {/if}
      <button disabled={evaluating || !!denied("submit")} title={denied("submit") ?? "score every strategy at several n"} onclick={evaluate}>
        {evaluating ? "evaluating…" : evaluation ? "evaluate again" : "evaluate the strategies"}</button>
      {#if progress}<span class="muted" data-testid="evaluation-progress">{progress.done} of {progress.of} scored</span>{/if}
    </section>
  {/if}
  {#if samples.length}
    <section class="card" aria-label="images by angle">
      <h2 class="h3">Images by angle</h2>
      <div class="row">
        <label>Exposure
          <select bind:value={exposure.mode} data-testid="exposure-mode">
            <option value="own">each image its own white point</option>
            <option value="scan">one white point for the scan</option>
          </select></label>
        <label>Stops ({exposure.stops > 0 ? "+" : ""}{exposure.stops})
          <input type="range" min="-4" max="4" step="0.5" bind:value={exposure.stops} data-testid="exposure-stops" /></label>
      </div>
      <p class="muted" data-testid="exposure-shown">{exposureText(exposure, sharedWhite)}</p>
      <ImageViewer scanId={scan.id} samples={byAngle} bind:index={viewing} {exposure} {inPlane} />
    </section>
  {/if}
  <section class="card">
    <h2 class="h3">Samples (acquisition order; click one for the lightbox)</h2>
    <div class="thumbs">
      {#each samples as s (s.order)}
        <figure>
          <button class="thumb" onclick={() => open(s.order)} aria-label={`open ${caption(s)} in the lightbox`}>
            <img {@attach stopOnLeave} alt={caption(s)} loading="lazy" src={fileUrl(`/api/scans/${scan.id}/samples/${s.order}/thumbnail.png`, { size: 128, ...exposureQuery(exposure, samples.length) })} />
          </button>
          <figcaption>
            {caption(s)}
            <a href={fileUrl(`/api/scans/${scan.id}/samples/${s.order}/image.exr`)} download>EXR</a>
          </figcaption>
        </figure>
      {/each}
    </div>
  </section>
  <dialog bind:this={lightbox} class="lightbox" onkeydown={boxKeys} data-testid="lightbox" aria-label="lightbox: arrow keys for the next image">
    <form method="dialog"><button class="close" aria-label="close the lightbox">✕</button></form>
    <ImageViewer scanId={scan.id} samples={byAngle} bind:index={boxed} {exposure} {inPlane} testid="lightbox-viewer" size={1024} />
    <p class="muted">← → the next image by angle · Esc closes · {exposureText(exposure, sharedWhite)}</p>
  </dialog>
{/if}
