<script lang="ts">
  let { what, back = "#/", backText = "the rigs and queue" }: { what: string; back?: string; backText?: string } = $props();
</script>

<section class="card" data-testid="not-found">
  <h1>Not found</h1>
  <p>There is no {what}.</p>
  <p><a href={back}>Back to {backText}</a> · <a href="#/archive">the archive</a></p>
</section>
