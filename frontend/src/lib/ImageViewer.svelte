<script lang="ts">
  // The scan's images in angle order: a slider (arrow keys move it), previous / next, the angles, the mean
  // luminance and the exposure shown. Used on the scan page and in the lightbox.
  import { fileUrl, type Sample } from "./api";
  import { registrationText } from "./calibration";
  import { exposureQuery, type Exposure } from "./exposure";
  import { stopOnLeave } from "./leave";

  let {
    scanId,
    samples,
    index = $bindable(0),
    exposure,
    inPlane,
    testid = "viewer",
    size = 512,
  }: { scanId: number; samples: Sample[]; index?: number; exposure: Exposure; inPlane: boolean; testid?: string; size?: number } = $props();

  const current = $derived(samples.length ? samples[Math.min(index, samples.length - 1)] : null);
  const angles = (s: Sample) =>
    inPlane && s.t !== null && s.t !== undefined
      ? `t = ${s.t}° (light ${s.theta_l.toFixed(1)}°/${s.phi_l.toFixed(0)}°, view ${s.theta_v.toFixed(1)}°/${s.phi_v.toFixed(0)}°)`
      : `light ${s.theta_l.toFixed(1)}°/${s.phi_l.toFixed(0)}°, view ${s.theta_v.toFixed(1)}°/${s.phi_v.toFixed(0)}°`;
  const step = (by: number) => (index = Math.max(0, Math.min(samples.length - 1, index + by)));

  function caption(s: Sample): string {
    const placed = registrationText(s.registration);
    return `sample ${s.order + 1}: ${angles(s)}, mean luminance ${s.mean_luminance.toPrecision(3)}${placed ? `, ${placed}` : ""}`;
  }
</script>

{#if current}
  <div class="viewer" data-testid={testid}>
    <img {@attach stopOnLeave} class="preview" src={fileUrl(`/api/scans/${scanId}/samples/${current.order}/thumbnail.png`, { size, ...exposureQuery(exposure, samples.length) })}
      alt={caption(current)} />
    <p data-testid={`${testid}-caption`}>{caption(current)}</p>
    <div class="row">
      <button onclick={() => step(-1)} disabled={index === 0} aria-label="previous image by angle">←</button>
      <input type="range" min="0" max={samples.length - 1} step="1" bind:value={index} data-testid={`${testid}-slider`}
        aria-label={`image ${index + 1} of ${samples.length} in angle order`} style="flex: 1" />
      <button onclick={() => step(1)} disabled={index === samples.length - 1} aria-label="next image by angle">→</button>
      <span class="muted nowrap">{index + 1} / {samples.length}</span>
    </div>
  </div>
{/if}
