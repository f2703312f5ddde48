<script lang="ts">
  import { api, type ApiKeyRow, type NewKey } from "../lib/api";
  import { apiKey } from "../lib/key";
  import { clockTime, watch } from "../lib/connection.svelte";
  import { denied, session, useKey } from "../lib/session.svelte";

  let key = $state(apiKey());
  let rows = $state<ApiKeyRow[]>([]);
  let error = $state<string | null>(null);
  let name = $state("");
  let role = $state<ApiKeyRow["role"]>("viewer");
  let made = $state<NewKey | null>(null);
  let busy = $state(false);

  async function save(): Promise<void> {
    await useKey(key);
    watch(); // the live events again, with this key
  }

  const admin = $derived(!denied("admin"));
  async function list(): Promise<void> {
    try {
      rows = await api.keys();
      error = null;
    } catch (e) {
      error = (e as Error).message;
    }
  }
  $effect(() => {
    if (admin) list();
  });

  async function create(): Promise<void> {
    busy = true;
    try {
      made = await api.createKey(name.trim(), role);
      name = "";
      await list();
    } catch (e) {
      error = (e as Error).message;
    } finally {
      busy = false;
    }
  }

  async function revoke(row: ApiKeyRow): Promise<void> {
    const own = row.name === session.me?.key_name;
    if (!confirm(`Revoke the key ${row.name} (${row.role})?${own ? " It is the key this browser uses: you lose admin here." : ""} Anyone using it is refused from now on.`)) return;
    try {
      await api.revokeKey(row.id);
      await list();
    } catch (e) {
      error = (e as Error).message;
    }
  }
</script>

<!-- a time as date and clock, each whole, wrapping between them on a narrow screen (the table fits 360 px) -->
{#snippet at(iso: string)}<span class="nowrap">{new Date(iso).toLocaleDateString()}</span> <span class="nowrap">{clockTime(new Date(iso).getTime())}</span>{/snippet}

<h1>Keys</h1>
<section class="card">
  <h2>This browser's API key</h2>
  <p class="muted">
    Paste a key made with <code>btfscan keys create --role viewer|operator|admin</code> (the local admin key of
    <code>make run</code> is in <code>.btfscan/admin-key</code>). It is kept in this browser only.
  </p>
  <div class="row">
    <label>Key <input data-testid="key" type="password" class="wide" bind:value={key} autocomplete="off" /></label>
    <button class="primary" data-testid="save-key" onclick={save}>Use this key</button>
    <button onclick={() => { key = ""; save(); }}>Forget it</button>
  </div>
  {#if session.me}
    <p data-testid="role">
      {#if session.me.role}Signed in as <b>{session.me.key_name}</b>, role <b>{session.me.role}</b>.{:else}No key:
        {session.me.anonymous_read ? "reading is open to anyone here." : "this server needs a key even to read."}{/if}
    </p>
    <ul>
      <li>read the archive and watch: {session.me.can.read ? "yes" : "no"}</li>
      <li>submit scans: {session.me.can.submit ? "yes" : "no (needs operator)"}</li>
      <li>pause, cancel, reorder, stop a rig: {session.me.can.control ? "yes" : "no (needs operator)"}</li>
      <li>manage keys: {session.me.can.admin ? "yes" : "no (needs admin)"}</li>
    </ul>
  {/if}
</section>

{#if admin}
  <section class="card" data-testid="key-admin">
    <h2>Keys of this server</h2>
    {#if error}<p class="error">{error}</p>{/if}
    <form class="row" onsubmit={(e) => { e.preventDefault(); create(); }}>
      <label>Name <input data-testid="new-key-name" bind:value={name} placeholder="e.g. rig-pc-2 or a person" maxlength="100" /></label>
      <label>Role
        <select data-testid="new-key-role" bind:value={role}>
          <option value="viewer">viewer (reads)</option><option value="operator">operator (submits, controls)</option>
          <option value="admin">admin (and keys)</option>
        </select></label>
      <button class="primary" type="submit" data-testid="create-key" disabled={busy || !name.trim()}>{busy ? "Creating…" : "Create"}</button>
    </form>
    {#if made}
      <div class="banner ok" data-testid="made-key" role="status">
        <p>Key <b>{made.name}</b> ({made.role}): copy it now, it is shown this once (the server keeps only a digest).</p>
        <p><code data-testid="made-key-value" class="secret">{made.key}</code>
          <button class="small" onclick={() => navigator.clipboard?.writeText(made!.key)}>copy</button>
          <button class="small" onclick={() => (made = null)}>done</button></p>
      </div>
    {/if}
    <div class="table-wrap">
      <table data-testid="key-list">
        <thead><tr><th scope="col">Name</th><th scope="col">Role</th><th scope="col">Made (revoked)</th><th scope="col"><span class="visually-hidden">actions</span></th></tr></thead>
        <tbody>
          {#each rows as r (r.id)}
            <tr class:muted={!!r.revoked_at}>
              <td class="name">{r.name}</td><td>{r.role}</td>
              <td>{@render at(r.created_at)}{#if r.revoked_at}<br />revoked {@render at(r.revoked_at)}{/if}</td>
              <td>{#if !r.revoked_at}<button class="small" onclick={() => revoke(r)} aria-label={`revoke ${r.name}`}>Revoke</button>{/if}</td>
            </tr>
          {/each}
        </tbody>
      </table>
    </div>
  </section>
{/if}
