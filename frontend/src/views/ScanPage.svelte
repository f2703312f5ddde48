<script lang="ts">
  import { onDestroy, onMount } from "svelte";
  import { api } from "../lib/api";
  import { EventStream } from "../lib/events";
  import ScanView from "./ScanView.svelte";

  let { scanId }: { scanId: number } = $props();
  let version = $state(0);
  let stream: EventStream | null = null;

  onMount(async () => {
    const scan = await api.scan(scanId);
    if (scan.job_id !== null && (scan.status === "running" || scan.status === "paused")) {
      stream = new EventStream(() => (version += 1), [scan.job_id]); // still being measured: follow it
    }
  });
  onDestroy(() => stream?.close());
</script>

<ScanView {scanId} {version} />
