// Who the dashboard is (the key in this browser's storage) and what that role may do.
import { api, type Me } from "./api";

export const session = $state<{ me: Me | null; error: string | null }>({ me: null, error: null });

export async function refreshSession(): Promise<void> {
  try {
    session.me = await api.me();
    session.error = null;
  } catch (e) {
    session.me = null;
    session.error = (e as Error).message;
  }
}

/** Why an action is not allowed (null when it is): shown as the disabled button's tooltip. */
export function denied(action: "submit" | "control" | "admin" | "read"): string | null {
  const me = session.me;
  if (me?.can[action]) return null;
  const needs = action === "admin" ? "an admin" : action === "read" ? "a viewer" : "an operator";
  return me?.role ? `your ${me.role} key cannot do this: it needs ${needs} key` : `this needs ${needs} key (see Keys)`;
}
