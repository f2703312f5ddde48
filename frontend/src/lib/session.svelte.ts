// Who the dashboard is (the key in this browser's storage) and what that role may do. A key the server
// refuses is said so once and dropped from use: the dashboard then reads without a key where the server
// lets anyone read.
import { afterKeyCheck, api, ApiError, whenKeyRefused, type Me } from "./api";
import { onStreamRefused } from "./connection.svelte";
import { apiKey, setApiKey } from "./key";

export const session = $state<{ me: Me | null; error: string | null; refused: string | null }>({
  me: null,
  error: null,
  refused: null,
});

// With a key, the check starts the browser's session (POST /api/session): the server keeps the key in an
// HttpOnly cookie for the page's images and downloads, whose addresses carry no key. Without one (none given,
// or refused), the session ends and the page reads as anonymous where the server allows.
export function refreshSession(): Promise<void> {
  const check = (async () => {
    try {
      session.me = apiKey() ? await api.startSession() : await api.me();
      session.error = null;
    } catch (e) {
      if (e instanceof ApiError && e.status === 401 && apiKey()) {
        setApiKey(""); // every request with it would be refused too
        session.refused = `The server refused the key this browser had (${e.message}); it is no longer used.`;
        try {
          await api.endSession();
          session.me = await api.me();
          session.error = null;
        } catch (again) {
          session.me = null;
          session.error = (again as Error).message;
        }
      } else {
        session.me = null;
        session.error = (e as Error).message;
      }
    }
  })();
  afterKeyCheck(check);
  return check;
}

/** A new key was given (Keys view): forget the old refusal and check this one. */
export function useKey(key: string): Promise<void> {
  const had = apiKey();
  setApiKey(key);
  session.refused = null;
  if (had && !key) void api.endSession().catch(() => undefined); // forgotten here: the cookie goes too
  return refreshSession();
}

whenKeyRefused(() => void refreshSession());
// a key revoked while the page is open: the server closes its live stream at once, and the session finds out
// then (not at the next Submit): the forms turn off and the refusal is said once, in the banner
onStreamRefused(() => void refreshSession());

/** Why an action is not allowed (null when it is): shown as the disabled button's tooltip and in text. */
export function denied(action: "submit" | "control" | "admin" | "read"): string | null {
  const me = session.me;
  if (me?.can[action]) return null;
  const needs = action === "admin" ? "an admin" : action === "read" ? "a viewer" : "an operator";
  return me?.role ? `your ${me.role} key cannot do this: it needs ${needs} key` : `this needs ${needs} key (see Keys)`;
}
