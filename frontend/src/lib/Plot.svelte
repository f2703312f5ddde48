<script lang="ts">
  import Plotly from "plotly.js-dist-min";
  import { onDestroy } from "svelte";

  let { data, layout, testid }: { data: object[]; layout: object; testid: string } = $props();
  let el: HTMLDivElement;
  const dark = globalThis.matchMedia?.("(prefers-color-scheme: dark)").matches ?? false;

  $effect(() => {
    const colours = dark ? { paper_bgcolor: "#1d2024", plot_bgcolor: "#1d2024", font: { color: "#e6e6e6" } } : {};
    Plotly.react(el, data, { margin: { t: 40, r: 20, b: 50, l: 60 }, height: 360, ...colours, ...layout }, {
      responsive: true,
      displaylogo: false,
    });
  });
  onDestroy(() => el && Plotly.purge(el));
</script>

<div bind:this={el} data-testid={testid}></div>
