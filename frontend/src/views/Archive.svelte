<script lang="ts">
  // The archive: filters that apply as they change and live in the address (a filtered list is a link to
  // share), sortable columns, rows that open their scan, and a zip import with its upload's progress.
  import { onMount } from "svelte";
  import { api, type ScanPage } from "../lib/api";
  import { apiKey } from "../lib/key";
  import { Latest } from "../lib/latest";
  import { denied } from "../lib/session.svelte";

  const LIMIT = 25;
  const FILTERS = ["q", "material", "tag", "rig", "status", "since", "until", "sort", "offset"] as const;
  type Filters = Record<(typeof FILTERS)[number], string>;
  const start = new URLSearchParams(location.hash.split("?")[1] ?? "");
  let f = $state<Filters>(
    Object.fromEntries(FILTERS.map((k) => [k, start.get(k) ?? (k === "sort" ? "-created_at" : k === "offset" ? "0" : "")])) as Filters,
  );
  let page = $state<ScanPage | null>(null);
  let error = $state<string | null>(null);
  let loading = $state(false);
  const latest = new Latest(); // one filter's answer may arrive after the next one's: the older is dropped

  const backwards = $derived(!!f.since && !!f.until && f.since > f.until);
  const offset = $derived(Number(f.offset) || 0);
  const filtered = $derived(FILTERS.some((k) => k !== "sort" && k !== "offset" && f[k]));

  async function load(): Promise<void> {
    if (backwards) return;
    loading = true;
    const ticket = latest.ticket();
    try {
      const answer = await api.scans({
        q: f.q, material: f.material, tag: f.tag, rig: f.rig, status: f.status, sort: f.sort, limit: LIMIT, offset,
        since: f.since ? `${f.since}T00:00:00Z` : undefined,
        until: f.until ? `${f.until}T23:59:59Z` : undefined,
      });
      if (!latest.fresh(ticket)) return; // the answer to an older filter, after the newer one's
      page = answer;
      error = null;
    } catch (e) {
      if (latest.fresh(ticket)) error = (e as Error).message;
    } finally {
      if (latest.fresh(ticket)) loading = false;
    }
  }

  // every change: into the address (replaceState: no history entry per keystroke, no view change) and a
  // load after a short pause in typing
  let timer: ReturnType<typeof setTimeout> | undefined;
  let mounted = false;
  $effect(() => {
    const q = new URLSearchParams();
    for (const k of FILTERS) if (f[k] && !(k === "sort" && f[k] === "-created_at") && !(k === "offset" && f[k] === "0")) q.set(k, f[k]);
    const hash = `#/archive${q.size ? `?${q}` : ""}`;
    if (location.hash !== hash) history.replaceState(null, "", hash);
    clearTimeout(timer);
    if (!mounted) return;
    timer = setTimeout(load, 250);
  });
  onMount(() => {
    mounted = true;
    load();
    return () => clearTimeout(timer);
  });

  function filter(k: keyof Filters, v: string): void {
    f = { ...f, [k]: v, offset: k === "offset" ? v : "0" }; // a new filter starts at the first page
  }
  function sortBy(column: string): void {
    filter("sort", f.sort === `-${column}` ? column : `-${column}`);
  }
  const sorted = (column: string) => (f.sort === column ? "ascending" : f.sort === `-${column}` ? "descending" : "none");
  const arrow = (column: string) => ({ ascending: " ▲", descending: " ▼", none: "" })[sorted(column)];

  // import: the zip goes up with its progress shown (XMLHttpRequest: fetch reports no upload progress)
  let file = $state<File | null>(null);
  let sent = $state<number | null>(null);
  let importError = $state<string | null>(null);
  let request: XMLHttpRequest | null = null;
  function upload(): void {
    if (!file) return;
    const form = new FormData();
    form.append("file", file, file.name);
    const xhr = new XMLHttpRequest();
    request = xhr;
    xhr.onabort = () => {
      sent = null;
      importError = "abandoned: nothing was imported unless the server had it all already (see the list)";
    };
    xhr.open("POST", "/api/scans/import");
    const key = apiKey();
    if (key) xhr.setRequestHeader("Authorization", `Bearer ${key}`);
    xhr.upload.onprogress = (e) => (sent = e.lengthComputable ? e.loaded / e.total : null);
    xhr.onload = () => {
      sent = null;
      let body: { id?: number; detail?: string } = {};
      try {
        body = JSON.parse(xhr.responseText);
      } catch {
        /* not JSON */
      }
      if (xhr.status === 201 && body.id) location.hash = `#/scan/${body.id}`;
      else importError = body.detail ?? `the import failed (HTTP ${xhr.status})`;
    };
    xhr.onerror = () => {
      sent = null;
      importError = "the server cannot be reached";
    };
    importError = null;
    sent = 0;
    xhr.send(form);
  }
  // two ticked scans open the comparison
  let picked = $state<number[]>([]);
  function pick(id: number): void {
    picked = picked.includes(id) ? picked.filter((x) => x !== id) : [...picked, id].slice(-2);
  }
  const STATUSES = ["queued", "running", "pausing", "paused", "completed", "failed", "cancelled", "imported", "damaged"];
</script>

<h1>Archive</h1>
<section class="card" aria-label="filters">
  <div class="row">
    <label>Search <input data-testid="search" value={f.q} oninput={(e) => filter("q", e.currentTarget.value)} placeholder="in material, notes, tags" /></label>
    <label>Material <input data-testid="filter-material" value={f.material} oninput={(e) => filter("material", e.currentTarget.value)} placeholder="part of the name" /></label>
    <label>Tag <input value={f.tag} oninput={(e) => filter("tag", e.currentTarget.value)} /></label>
    <label>Rig <input value={f.rig} size="8" oninput={(e) => filter("rig", e.currentTarget.value)} placeholder="part of it" data-testid="filter-rig" /></label>
    <label>Status
      <select value={f.status} onchange={(e) => filter("status", e.currentTarget.value)} data-testid="filter-status">
        <option value="">any</option>
        {#each STATUSES as s (s)}<option>{s}</option>{/each}
      </select>
    </label>
    <label>From <input type="date" value={f.since} oninput={(e) => filter("since", e.currentTarget.value)} data-testid="filter-since" /></label>
    <label>To <input type="date" value={f.until} oninput={(e) => filter("until", e.currentTarget.value)} data-testid="filter-until" aria-invalid={backwards} />
      {#if backwards}<small class="field-error" data-testid="dates-backwards">To is before From: nothing can match</small>{/if}</label>
    {#if filtered}<button onclick={() => (f = { ...f, q: "", material: "", tag: "", rig: "", status: "", since: "", until: "", offset: "0" })}>Clear filters</button>{/if}
  </div>
  <p class="muted">Filters apply as you type; the address holds them, so a filtered list can be shared as a link.</p>
</section>
{#if error}<p class="error">{error}</p>{/if}
{#if page}
  <p class="muted" data-testid="total" aria-live="polite">{loading ? "Searching…" : `${page.total} scan(s)`}</p>
  {#if page.total === 0}
    <p data-testid="empty">{filtered ? "No scan matches these filters." : "The archive is empty: submit a scan (New scan) or import one below."}</p>
  {:else}
    <div class="table-wrap">
      <table data-testid="scans">
        <thead>
          <tr>
            <th scope="col"><span class="visually-hidden">compare</span></th>
            {#each [["id", "Scan"], ["material", "Material"], ["status", "Status"], ["n", "Samples"], ["strategy", "Strategy"], ["rig", "Rig"]] as [column, label] (column)}
              <th scope="col" aria-sort={sorted(column)}><button class="sort" onclick={() => sortBy(column)} data-testid={`sort-${column}`}>{label}{arrow(column)}</button></th>
            {/each}
            <th scope="col">Tags</th>
            <th scope="col" aria-sort={sorted("created_at")}><button class="sort" onclick={() => sortBy("created_at")}>Made{arrow("created_at")}</button></th>
          </tr>
        </thead>
        <tbody>
          {#each page.items as s (s.id)}
            <tr class="clickable" onclick={(e) => { if (!(e.target as HTMLElement).closest("a, input")) location.hash = `#/scan/${s.id}`; }}>
              <td><input type="checkbox" aria-label={`compare scan ${s.id}`} data-testid={`pick-${s.id}`} checked={picked.includes(s.id)}
                onclick={(e) => { e.stopPropagation(); pick(s.id); }} /></td>
              <td><a href={`#/scan/${s.id}`}>{s.id}</a>{s.job_id ? ` (job ${s.job_id})` : ""}</td>
              <td>{s.material}</td>
              <td class={`state ${s.status}`}>{s.status}</td>
              <td>{s.samples} / {s.n}</td>
              <td>{s.strategy}</td>
              <td>{s.rig ?? "–"}</td>
              <td>{s.tags.join(", ")}</td>
              <td class="nowrap">{new Date(s.created_at).toLocaleString()}</td>
            </tr>
          {/each}
        </tbody>
      </table>
    </div>
    {#if picked.length}
      <p data-testid="picked-scans">{picked.length === 2
          ? "" : "Tick one more to compare: "}{#if picked.length === 2}<a href={`#/compare?a=${picked[0]}&b=${picked[1]}`} data-testid="compare-link">Compare scans {picked[0]} and {picked[1]}</a>{/if}</p>
    {/if}
    <div class="row">
      <button disabled={offset === 0} onclick={() => filter("offset", String(Math.max(0, offset - LIMIT)))}>Previous</button>
      <span>{offset + 1}–{Math.min(offset + LIMIT, page.total)} of {page.total}</span>
      <button disabled={offset + LIMIT >= page.total} onclick={() => filter("offset", String(offset + LIMIT))}>Next</button>
    </div>
  {/if}
{/if}
<section class="card" aria-label="import">
  <h2>Import a scan</h2>
  <p class="muted">A dataset folder zipped (as the export gives it), or a Bonn BTF database zip (UBO2003, ATRIUM).</p>
  <div class="row">
    <label>Zip file <input type="file" accept=".zip,application/zip" data-testid="import-file" onchange={(e) => (file = e.currentTarget.files?.[0] ?? null)} /></label>
    <button class="primary" data-testid="import" disabled={!file || sent !== null || !!denied("submit")} onclick={upload}>
      {sent !== null ? "Importing…" : "Import"}</button>
    {#if sent !== null}<button onclick={() => request?.abort()} data-testid="import-abandon">Abandon</button>{/if}
  </div>
  {#if denied("submit")}<p class="muted">{denied("submit")}</p>{/if}
  {#if sent !== null}
    <progress max="1" value={sent} data-testid="import-progress" aria-label="upload"></progress>
    <p class="muted">{sent < 1 ? `uploading: ${Math.round(sent * 100)} %` : "uploaded; the server checks and stores it…"}</p>
  {/if}
  {#if importError}<p class="error" data-testid="import-error">{importError}</p>{/if}
</section>
