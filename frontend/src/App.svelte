<script lang="ts">
  import { onMount } from "svelte";
  import { refreshSession, session } from "./lib/session.svelte";
  import Archive from "./views/Archive.svelte";
  import JobPage from "./views/JobPage.svelte";
  import Keys from "./views/Keys.svelte";
  import NewScan from "./views/NewScan.svelte";
  import Rigs from "./views/Rigs.svelte";
  import ScanPage from "./views/ScanPage.svelte";

  let hash = $state(location.hash || "#/");
  const route = $derived(hash.replace(/^#\/?/, "").split("/"));

  onMount(() => {
    refreshSession();
    const on = () => (hash = location.hash || "#/");
    addEventListener("hashchange", on);
    return () => removeEventListener("hashchange", on);
  });

  const links = [
    ["#/", "Rigs and queue"],
    ["#/new", "New scan"],
    ["#/archive", "Archive"],
    ["#/keys", "Keys"],
  ];
</script>

<nav>
  <span class="brand">btfscan</span>
  {#each links as [href, text] (href)}
    <a {href} class:active={hash === href || (href !== "#/" && hash.startsWith(href))}>{text}</a>
  {/each}
  <span class="who" data-testid="who">
    {#if session.me?.role}{session.me.key_name} ({session.me.role}){:else}no key{/if}
  </span>
</nav>
<main>
  {#if session.error}<p class="error">{session.error}</p>{/if}
  {#if route[0] === "new"}
    <NewScan />
  {:else if route[0] === "archive"}
    <Archive />
  {:else if route[0] === "keys"}
    <Keys />
  {:else if route[0] === "job" && route[1]}
    {#key route[1]}<JobPage jobId={Number(route[1])} />{/key}
  {:else if route[0] === "scan" && route[1]}
    {#key route[1]}<ScanPage scanId={Number(route[1])} />{/key}
  {:else}
    <Rigs />
  {/if}
</main>
