// The colour scheme the browser asks for, followed live (a plot redraws when it switches).
const query = globalThis.matchMedia?.("(prefers-color-scheme: dark)");

export const theme = $state({ dark: query?.matches ?? false });

query?.addEventListener?.("change", (e) => (theme.dark = e.matches));
