// Calls of the API with the admin's bearer token, kept in sessionStorage (never in a URL).

const KEY = "vrx.dashboard.token";

export const token = {
  get: () => sessionStorage.getItem(KEY),
  set: (value) => sessionStorage.setItem(KEY, value),
  clear: () => sessionStorage.removeItem(KEY),
};

export class ApiError extends Error {
  constructor(status, detail) {
    super(`${status}: ${detail}`);
    this.status = status;
    this.detail = detail;
  }
}

/** The JSON answer of `path`; ApiError with the API's detail otherwise (a 401 also logs out). */
export async function api(path, { method = "GET", body } = {}) {
  const headers = { Authorization: `Bearer ${token.get() || ""}` };
  if (body !== undefined) headers["Content-Type"] = "application/json";
  const reply = await fetch(path, { method, headers, body: body === undefined ? undefined : JSON.stringify(body) });
  if (!reply.ok) {
    let detail = reply.statusText;
    try {
      const parsed = await reply.json();
      detail = typeof parsed.detail === "string" ? parsed.detail : JSON.stringify(parsed.detail);
    } catch {
      // not JSON: keep the status text
    }
    if (reply.status === 401) {
      token.clear();
      window.dispatchEvent(new CustomEvent("vrx:logout", { detail }));
    }
    throw new ApiError(reply.status, detail);
  }
  return reply.status === 204 ? null : reply.json();
}

/** A query string of the defined, non-empty values. */
export function query(params) {
  const q = new URLSearchParams();
  for (const [k, v] of Object.entries(params)) if (v !== undefined && v !== null && v !== "") q.set(k, String(v));
  const text = q.toString();
  return text ? `?${text}` : "";
}

/** Saves the file at `path` (fetched with the token, so no secret goes into a link) as `filename`. */
export async function download(path, filename) {
  const reply = await fetch(path, { headers: { Authorization: `Bearer ${token.get() || ""}` } });
  if (!reply.ok) {
    let detail = reply.statusText;
    try {
      detail = (await reply.json()).detail;
    } catch {
      // not JSON: keep the status text
    }
    throw new ApiError(reply.status, detail);
  }
  const url = URL.createObjectURL(await reply.blob());
  const link = document.createElement("a");
  link.href = url;
  link.download = filename;
  document.body.append(link);
  link.click();
  link.remove();
  setTimeout(() => URL.revokeObjectURL(url), 60000);
}
