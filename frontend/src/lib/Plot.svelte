<script lang="ts">
  import Plotly from "plotly.js-dist-min";
  import { onDestroy } from "svelte";

  type Clicked = { r?: number; theta?: number; x?: number; y?: number };
  let {
    data,
    layout,
    testid,
    onpoint,
  }: { data: object[]; layout: object; testid: string; onpoint?: (point: Clicked) => void } = $props();
  let el: HTMLDivElement;
  let listening = false;
  const dark = globalThis.matchMedia?.("(prefers-color-scheme: dark)").matches ?? false;

  $effect(() => {
    const colours = dark ? { paper_bgcolor: "#1d2024", plot_bgcolor: "#1d2024", font: { color: "#e6e6e6" } } : {};
    Plotly.react(el, data, { margin: { t: 40, r: 20, b: 50, l: 60 }, height: 360, ...colours, ...layout }, {
      responsive: true,
      displaylogo: false,
    }).then(() => {
      const plot = el as unknown as { on?: (event: string, f: (e: { points: Clicked[] }) => void) => void };
      if (onpoint && !listening && plot.on) {
        listening = true; // once: react keeps the listeners
        plot.on("plotly_click", (e) => e.points[0] && onpoint?.(e.points[0]));
      }
    });
  });
  onDestroy(() => el && Plotly.purge(el));
</script>

<div bind:this={el} data-testid={testid}></div>
