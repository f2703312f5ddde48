import { describe, expect, it } from "vitest";
import { flushSync, mount, unmount } from "svelte";
import Leaving from "./Leaving.test.svelte";

describe("stopOnLeave", () => {
  it("takes the image's source away when the image leaves the page, not before", () => {
    const target = document.createElement("div");
    const app = mount(Leaving, { target, props: { src: "/api/scans/1/sphere.png?n=3" } });
    flushSync();
    const img = target.querySelector("img")!;
    expect(img.getAttribute("src")).toBe("/api/scans/1/sphere.png?n=3");
    unmount(app);
    expect(img.hasAttribute("src")).toBe(false);
  });
});
