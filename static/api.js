// Talking to the service. Reads are open; writes (submit, cancel) carry the service's token once
// one is needed: asked for on the first 401 and kept for this tab (sessionStorage).
import { $ } from "./fmt.js";

export const TOKEN_KEY = "pdimpact-token";

// a problem+json answer (or a network failure) as an exception the views can show
export class Problem extends Error {
  constructor(body, status) {
    super((body && (body.detail || body.title)) || `HTTP ${status}`);
    this.body = body || { status, title: `HTTP ${status}` };
    this.status = status;
  }
}

export async function getJSON(url) {
  let r;
  try { r = await fetch(url, { headers: { Accept: "application/json" } }); }
  catch (e) { throw new Problem({ status: 0, title: "The service does not answer", detail: String(e) }, 0); }
  const body = await r.json().catch(() => null);
  if (!r.ok) throw new Problem(body, r.status);
  return body;
}

export async function write(url, options = {}) {
  const send = () => {
    // cancel and delete need it (docs/service.md): a cross-site page cannot send it
    const headers = { "X-Requested-With": "pdimpact-lab", ...(options.headers || {}) };
    const token = sessionStorage.getItem(TOKEN_KEY);
    if (token) headers["Authorization"] = `Bearer ${token}`;
    return fetch(url, { ...options, headers });
  };
  let r = await send();
  for (let tries = 0; r.status === 401 && tries < 2; tries++) {
    const token = window.prompt(sessionStorage.getItem(TOKEN_KEY)
      ? "That token was refused. Token of this pdimpact service (PDIMPACT_TOKEN):"
      : "This pdimpact service needs its token to submit or cancel jobs (PDIMPACT_TOKEN):");
    if (!token) break;
    sessionStorage.setItem(TOKEN_KEY, token.trim());
    r = await send();
  }
  showTokenState();
  return r;
}

export function showTokenState() { $("token-state").hidden = !sessionStorage.getItem(TOKEN_KEY); }

export function forgetToken() { sessionStorage.removeItem(TOKEN_KEY); showTokenState(); }

export function problemText(p) {
  if (!p) return "";
  return `${p.title || "Error"} (${p.status}): ${p.detail || ""}`;
}
