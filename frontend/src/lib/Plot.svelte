<script lang="ts" module>
  // plotly (scatter, bar and pie only: the partial bundle) is fetched by the first view that draws a plot,
  // not with the page: the entry chunk stays small and views without a plot never parse it
  let loading: Promise<typeof import("plotly.js-basic-dist-min").default> | null = null;
  export type Clicked = { x?: number; y?: number; customdata?: unknown };
  const plotly = () => (loading ??= import("plotly.js-basic-dist-min").then((m) => m.default));
  /** Start fetching plotly now: a view that will draw a plot once its data is in (the scan page: a job, its scan,
   *  its samples, one after the other) does not wait for them to ask for it. */
  export function preloadPlotly(): void {
    void plotly();
  }
</script>

<script lang="ts">
  import { onDestroy } from "svelte";
  import { theme } from "./theme.svelte";

  let {
    data,
    layout,
    testid,
    onpoint,
    height = 360,
  }: { data: object[]; layout: object; testid: string; onpoint?: (point: Clicked) => void; height?: number } = $props();
  let el: HTMLDivElement;
  let listening = false;
  let drawn = $state(false);
  let gone = false;

  $effect(() => {
    const colours = theme.dark
      ? { paper_bgcolor: "#1d2024", plot_bgcolor: "#1d2024", font: { color: "#e6e6e6" } }
      : { paper_bgcolor: "#ffffff", plot_bgcolor: "#ffffff", font: { color: "#222222" } };
    const full = { margin: { t: 30, r: 20, b: 50, l: 60 }, height, ...colours, ...layout };
    const traces = data;
    const node = el; // as it is now: by the time plotly has loaded, the view may have gone
    plotly().then(async (Plotly) => {
      if (gone || !node?.isConnected) return;
      await Plotly.react(node, traces, full, { responsive: true, displaylogo: false });
      drawn = true;
      const plot = node as unknown as { on?: (event: string, f: (e: { points: Clicked[] }) => void) => void };
      if (onpoint && !listening && plot.on) {
        listening = true; // once: react keeps the listeners
        plot.on("plotly_click", (e) => e.points[0] && onpoint?.(e.points[0]));
      }
    });
  });
  onDestroy(() => {
    gone = true;
    const node = el;
    if (node && loading) loading.then((Plotly) => Plotly.purge(node));
  });
</script>

{#if !drawn}<p class="muted">drawing the plot…</p>{/if}
<div bind:this={el} data-testid={testid} class="plot" aria-busy={!drawn}></div>
