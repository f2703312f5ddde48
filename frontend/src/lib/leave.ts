// An image's load stops when the image leaves the page. A browser finishes loading an <img> that was removed
// (measured in Chromium: the request runs to its end), so a preview the server renders for it (a sphere of a
// long scan: tens of seconds) would go on for no one after a click elsewhere, and hold one of the few renders
// the server makes at once: the next page's preview is then refused. Taking the source away closes the request,
// and the server stops the render at its next check.
export function stopOnLeave(img: HTMLImageElement): () => void {
  return () => img.removeAttribute("src");
}
