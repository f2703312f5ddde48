<script lang="ts">
  import { apiKey } from "../lib/api";
  import { watch } from "../lib/connection.svelte";
  import { session, useKey } from "../lib/session.svelte";

  let key = $state(apiKey());

  async function save(): Promise<void> {
    await useKey(key);
    watch(); // the live events again, with this key
  }
</script>

<section class="card">
  <h2>API key</h2>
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
