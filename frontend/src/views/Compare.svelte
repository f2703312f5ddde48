<script lang="ts">
  // Two scans side by side (e.g. adaptive and uniform of one material): their placements on one plot, their
  // cylinders next to each other, and, given a dense scan of the material, how well each stands in for it.
  import { onMount } from "svelte";
  import { api, fileUrl, type Sample, type Scan } from "../lib/api";
  import { Latest } from "../lib/latest";
  import Plot from "../lib/Plot.svelte";
  import { stopOnLeave } from "../lib/leave";

  const start = new URLSearchParams(location.hash.split("?")[1] ?? "");
  let ids = $state({ a: start.get("a") ?? "", b: start.get("b") ?? "", ref: start.get("ref") ?? "" });
  type Side = { scan: Scan; samples: Sample[] } | null;
  let a = $state<Side>(null);
  let b = $state<Side>(null);
  let scores = $state<{ a: number | null; b: number | null; flipA: number | null; flipB: number | null } | null>(null);
  let error = $state<string | null>(null);
  let scoring = $state(false);

  async function side(id: string): Promise<Side> {
    if (!/^\d+$/.test(id)) return null;
    const [scan, samples] = await Promise.all([api.scan(Number(id)), api.samples(Number(id))]);
    return { scan, samples };
  }

  // one comparison per Compare (or per address it was opened with), not one per keystroke in the fields: a
  // score is a render of both cylinders on the server; an answer to an older Compare is dropped
  const latest = new Latest();
  async function load(): Promise<void> {
    const ticket = latest.ticket();
    const wanted = { ...ids };
    const q = new URLSearchParams(Object.entries(wanted).filter(([, v]) => v));
    history.replaceState(null, "", `#/compare${q.size ? `?${q}` : ""}`);
    error = null;
    scores = null;
    let sides: [Side, Side];
    try {
      sides = await Promise.all([side(wanted.a), side(wanted.b)]);
    } catch (e) {
      if (latest.fresh(ticket)) error = (e as Error).message;
      return;
    }
    if (!latest.fresh(ticket)) return;
    [a, b] = sides;
    if (a && b && /^\d+$/.test(wanted.ref)) {
      scoring = true;
      try {
        const [sa, sb] = await Promise.all([api.score(a.scan.id, Number(wanted.ref)), api.score(b.scan.id, Number(wanted.ref))]);
        if (latest.fresh(ticket)) scores = { a: sa.ssim, b: sb.ssim, flipA: sa.flip ?? null, flipB: sb.flip ?? null };
      } catch (e) {
        if (latest.fresh(ticket)) error = `scores: ${(e as Error).message}`;
      } finally {
        if (latest.fresh(ticket)) scoring = false;
      }
    }
  }
  onMount(() => void load());

  const inPlane = (s: Side) => (s?.scan.plan as { kind?: string } | undefined)?.kind === "in-plane";
  const trace = (s: Side, name: string, symbol: string) => {
    const sorted = [...(s?.samples ?? [])].sort((x, y) => (x.t ?? 0) - (y.t ?? 0));
    return {
      type: "scatter", mode: "lines+markers", name, x: sorted.map((x) => x.t), y: sorted.map((x) => x.mean_luminance),
      marker: { symbol, size: 9 }, hovertemplate: `${name}: t = %{x}°, mean luminance %{y:.4g}<extra></extra>`,
    };
  };
  const label = (s: Side, which: string) => (s ? `${which}: scan ${s.scan.id} (${s.scan.strategy || "imported"}, ${s.samples.length} samples)` : which);
  const placements = $derived(a && b && inPlane(a) && inPlane(b) ? [trace(a, label(a, "A"), "circle"), trace(b, label(b, "B"), "diamond")] : []);
</script>

<h1>Compare two scans</h1>
<section class="card">
  <form class="row" onsubmit={(e) => { e.preventDefault(); load(); }}>
    <label>Scan A <input data-testid="compare-a" bind:value={ids.a} inputmode="numeric" size="6" /></label>
    <label>Scan B <input data-testid="compare-b" bind:value={ids.b} inputmode="numeric" size="6" /></label>
    <label>Dense reference (for scores) <input data-testid="compare-ref" bind:value={ids.ref} inputmode="numeric" size="6" placeholder="e.g. an imported dense scan" /></label>
    <button class="primary" type="submit">Compare</button>
  </form>
  <p class="muted">Tick two scans in the <a href="#/archive">archive</a> to come here with them.</p>
</section>
{#if error}<p class="error" data-testid="compare-error">{error}</p>{/if}
{#if a && b}
  {#if placements.length}
    <section class="card">
      <h2 class="h3">Placements (mean luminance along the path)</h2>
      <Plot testid="compare-placement" data={placements}
        layout={{ xaxis: { title: { text: "t: signed view angle on the path (deg)" } }, yaxis: { title: { text: "mean luminance (linear, relative units)" }, rangemode: "tozero" }, showlegend: true, legend: { orientation: "h" } }} />
    </section>
    <div class="grid">
      {#each [["A", a], ["B", b]] as const as [which, s] (which)}
        <section class="card">
          <h2 class="h3"><a href={`#/scan/${s.scan.id}`}>{label(s, which)}</a>: {s.scan.material}</h2>
          <img {@attach stopOnLeave} class="preview" alt={`the cylinder of scan ${s.scan.id}`} src={fileUrl(`/api/scans/${s.scan.id}/cylinder.png`, { n: s.samples.length })} />
        </section>
      {/each}
    </div>
  {:else}
    <p class="muted">Placements and cylinders compare in-plane scans; for hemisphere scans, open each scan's page.</p>
  {/if}
  {#if scoring}<p class="muted">Scoring against scan {ids.ref}…</p>{/if}
  {#if scores}
    <section class="card" data-testid="compare-scores">
      <h2 class="h3">Against the dense scan {ids.ref}</h2>
      <table>
        <thead><tr><th scope="col">Scan</th><th scope="col">SSIM of the cylinder (1: the same)</th><th scope="col">FLIP (0: the same)</th></tr></thead>
        <tbody>
          <tr><td>{label(a, "A")}</td><td data-testid="score-a">{scores.a?.toFixed(4)}</td><td>{scores.flipA?.toFixed(4) ?? "–"}</td></tr>
          <tr><td>{label(b, "B")}</td><td data-testid="score-b">{scores.b?.toFixed(4)}</td><td>{scores.flipB?.toFixed(4) ?? "–"}</td></tr>
        </tbody>
      </table>
    </section>
  {/if}
{/if}
