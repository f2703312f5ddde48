<script lang="ts">
  import { onMount } from "svelte";
  import { api, type ScanPage } from "../lib/api";

  const LIMIT = 25;
  let q = $state("");
  let material = $state("");
  let tag = $state("");
  let rig = $state("");
  let status = $state("");
  let since = $state("");
  let until = $state("");
  let sort = $state("-created_at");
  let offset = $state(0);
  let page = $state<ScanPage | null>(null);
  let error = $state<string | null>(null);

  async function load(): Promise<void> {
    try {
      page = await api.scans({
        q, material, tag, rig, status, sort, limit: LIMIT, offset,
        since: since ? `${since}T00:00:00Z` : undefined,
        until: until ? `${until}T23:59:59Z` : undefined,
      });
      error = null;
    } catch (e) {
      error = (e as Error).message;
    }
  }
  onMount(load);

  function search(): void {
    offset = 0;
    load();
  }
</script>

<h1>Archive</h1>
<section class="card">
  <form class="row" onsubmit={(e) => { e.preventDefault(); search(); }}>
    <label>Search <input data-testid="search" bind:value={q} placeholder="material, notes, tags" /></label>
    <label>Material <input bind:value={material} /></label>
    <label>Tag <input bind:value={tag} /></label>
    <label>Rig <input bind:value={rig} size="8" /></label>
    <label>Status
      <select bind:value={status}>
        <option value="">any</option>
        {#each ["running", "paused", "completed", "failed", "cancelled", "imported", "damaged"] as s (s)}<option>{s}</option>{/each}
      </select>
    </label>
    <label>From <input type="date" bind:value={since} /></label>
    <label>To <input type="date" bind:value={until} /></label>
    <label>Sort
      <select bind:value={sort}>
        <option value="-created_at">newest</option><option value="created_at">oldest</option>
        <option value="material">material</option><option value="-n">most samples</option>
      </select>
    </label>
    <button class="primary" type="submit">Search</button>
  </form>
</section>
{#if error}<p class="error">{error}</p>{/if}
{#if page}
  <p class="muted" data-testid="total">{page.total} scan(s)</p>
  <div class="table-wrap">
  <table data-testid="scans">
    <thead><tr><th>Scan</th><th>Material</th><th>Status</th><th>Samples</th><th>Strategy</th><th>Rig</th><th>Tags</th><th>Made</th></tr></thead>
    <tbody>
      {#each page.items as s (s.id)}
        <tr>
          <td><a href={`#/scan/${s.id}`}>{s.id}</a></td>
          <td>{s.material}</td>
          <td class={`state ${s.status}`}>{s.status}</td>
          <td>{s.samples} / {s.n}</td>
          <td>{s.strategy}</td>
          <td>{s.rig ?? "–"}</td>
          <td>{s.tags.join(", ")}</td>
          <td>{new Date(s.created_at).toLocaleString()}</td>
        </tr>
      {/each}
    </tbody>
  </table>
  </div>
  <div class="row">
    <button disabled={offset === 0} onclick={() => { offset = Math.max(0, offset - LIMIT); load(); }}>Previous</button>
    <span>{page.total ? offset + 1 : 0}–{Math.min(offset + LIMIT, page.total)} of {page.total}</span>
    <button disabled={offset + LIMIT >= page.total} onclick={() => { offset += LIMIT; load(); }}>Next</button>
  </div>
{/if}
