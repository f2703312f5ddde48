<script lang="ts">
  import { onMount, tick } from "svelte";
  import { clockTime, connection, onReconnect, stopWatching, watch } from "./lib/connection.svelte";
  import { askPermission, dismiss, notices, startNotices } from "./lib/notices.svelte";
  import { refreshSession, session } from "./lib/session.svelte";
  import Archive from "./views/Archive.svelte";
  import Compare from "./views/Compare.svelte";
  import Keys from "./views/Keys.svelte";
  import NewScan from "./views/NewScan.svelte";
  import NotFound from "./views/NotFound.svelte";
  import Rigs from "./views/Rigs.svelte";
  import Wall from "./views/Wall.svelte";
  import ScanPage from "./views/ScanPage.svelte";

  let hash = $state(location.hash || "#/");
  const parts = $derived(hash.replace(/^#\/?/, "").split("?")[0].split("/"));
  const id = (s: string | undefined) => (s && /^\d{1,10}$/.test(s) ? Number(s) : null);
  // the view a hash names, or null: an unknown route is said to be unknown, not shown as the rigs view
  const route = $derived.by((): { view: string; id?: number } | null => {
    const [head, arg, ...rest] = parts;
    if (rest.length) return null;
    if (head === "" && arg === undefined) return { view: "rigs" };
    if (["new", "archive", "keys", "wall", "compare"].includes(head) && arg === undefined) return { view: head };
    if ((head === "job" || head === "scan") && id(arg) !== null) return { view: head, id: id(arg)! };
    return null;
  });

  let now = $state(Date.now());
  onMount(() => {
    refreshSession().then(() => {
      watch();
      startNotices();
    });
    const on = async () => {
      hash = location.hash || "#/";
      await tick();
      document.getElementById("main")?.focus(); // a screen reader hears the new view, keyboard starts there
    };
    addEventListener("hashchange", on);
    const timer = setInterval(() => (now = Date.now()), 1000);
    // an image that fails (the server went away) is hidden, not shown broken, and asked for again once the
    // connection is back
    const broken = (e: Event) => {
      if (e.target instanceof HTMLImageElement) e.target.classList.add("broken");
    };
    document.addEventListener("error", broken, true);
    const offBack = onReconnect(() => {
      for (const img of document.querySelectorAll<HTMLImageElement>("img.broken")) {
        img.classList.remove("broken");
        img.src = img.src; // the same address: asked again
      }
    });
    return () => {
      document.removeEventListener("error", broken, true);
      offBack();
      removeEventListener("hashchange", on);
      clearInterval(timer);
      stopWatching();
    };
  });

  const kiosk = $derived(parts[0] === "wall" && new URLSearchParams(hash.split("?")[1] ?? "").has("kiosk"));
  const links = [
    ["#/", "Rigs and queue"],
    ["#/wall", "Wall"],
    ["#/new", "New scan"],
    ["#/archive", "Archive"],
    ["#/keys", "Keys"],
  ];
  const stale = $derived(connection.state === "reconnecting" || connection.state === "offline");
  const link = $derived(
    connection.state === "connected"
      ? "connected"
      : connection.state === "connecting"
        ? "connecting…"
        : connection.state === "refused"
          ? "not watching: key refused"
          : `${connection.state === "offline" ? "offline" : "reconnecting"} since ${clockTime(connection.since)}`,
  );
</script>

{#if !kiosk}
<a class="skip" href="#main" onclick={(e) => { e.preventDefault(); document.getElementById("main")?.focus(); }}>Skip to the content</a>
<nav aria-label="views">
  <span class="brand">btfscan</span>
  {#each links as [href, text] (href)}
    <a {href} class:active={hash === href || (href !== "#/" && hash.startsWith(href))}
      aria-current={hash === href || (href !== "#/" && hash.startsWith(href)) ? "page" : undefined}>{text}</a>
  {/each}
  <span class={`link ${connection.state}`} data-testid="connection" title={connection.reason ?? ""}>{link}</span>
  {#if notices.permission === "default"}
    <button class="small" onclick={askPermission} title="a browser notification when a scan ends or fails">notify me</button>
  {/if}
  <span class="who" data-testid="who">
    {#if session.me?.role}{session.me.key_name} ({session.me.role}){:else if session.refused}key refused{:else}no key{/if}
  </span>
</nav>
{/if}
<main id="main" tabindex="-1" class:stale class:full={route?.view === "wall"}>
  {#if session.refused}
    <p class="banner error" data-testid="key-refused">{session.refused}
      {session.me?.can.read ? "You are reading without a key; " : "This server needs a key even to read; "}
      <a href="#/keys">enter another key</a>.</p>
  {:else if session.error}
    <p class="banner error">{session.error}</p>
  {/if}
  {#each kiosk ? [] : notices.list as n (n.id)}
    <p class={`banner ${n.failed ? "warn" : "ok"}`} data-testid="notice" role="status">{n.text}
      <a href={`#/job/${n.job}`}>open</a> <button class="small" onclick={() => dismiss(n.id)} aria-label="dismiss">✕</button></p>
  {/each}
  {#if stale}
    <p class="banner warn" data-testid="stale">
      {connection.state === "offline" ? "Offline" : "The server is not answering"}: what this page shows is as of
      {clockTime(connection.asOf)} ({Math.round((now - (connection.asOf ?? now)) / 1000)} s ago) and may be out of
      date. It catches up by itself when the server is back.</p>
  {/if}
  {#if route === null}
    <NotFound what={`page ${hash}`} />
  {:else if route.view === "new"}
    <NewScan />
  {:else if route.view === "archive"}
    <Archive />
  {:else if route.view === "keys"}
    <Keys />
  {:else if route.view === "compare"}
    <Compare />
  {:else if route.view === "wall"}
    <Wall {kiosk} />
  {:else if route.view === "job" || route.view === "scan"}
    {#key hash}<ScanPage jobId={route.view === "job" ? route.id : undefined} scanId={route.view === "scan" ? route.id : undefined} />{/key}
  {:else}
    <Rigs />
  {/if}
</main>
