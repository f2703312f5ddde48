<script lang="ts">
  import { stopOnLeave } from "./leave";
  let { src }: { src: string } = $props();
</script>

<img alt="" {src} {@attach stopOnLeave} />
