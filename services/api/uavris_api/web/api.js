// The gateway's public REST API, as the dashboard uses it (docs/api.md).
// Mutations carry the token when one is saved; failures are thrown as ApiError with the
// gateway's own message, so the page can show exactly what went wrong.

const TOKEN_KEY = "uavris.api_token";

export class ApiError extends Error {
  constructor(method, path, status, detail) {
    super(`${method} ${path} → ${status}: ${detail}`);
    this.status = status;
    this.detail = detail;
  }
}

export function getToken() {
  return sessionStorage.getItem(TOKEN_KEY) || "";
}

export function setToken(token) {
  if (token) sessionStorage.setItem(TOKEN_KEY, token);
  else sessionStorage.removeItem(TOKEN_KEY);
}

function describe(body, fallback) {
  const detail = body && body.detail;
  if (Array.isArray(detail)) {
    // 422: one entry per field, loc is the path into the request
    return detail.map((d) => `${(d.loc || []).slice(1).join(".")}: ${d.msg}`).join("; ");
  }
  return typeof detail === "string" ? detail : fallback;
}

export async function api(method, path, body) {
  const headers = { Accept: "application/json" };
  const init = { method, headers };
  if (body !== undefined) {
    headers["Content-Type"] = "application/json";
    init.body = JSON.stringify(body);
  }
  const token = getToken();
  if (token && method !== "GET") headers.Authorization = `Bearer ${token}`;
  let response;
  try {
    response = await fetch(path, init);
  } catch (err) {
    throw new ApiError(method, path, "network error", String(err.message || err));
  }
  const text = await response.text();
  let data = null;
  if (text) {
    try { data = JSON.parse(text); } catch { data = null; }
  }
  if (!response.ok) {
    throw new ApiError(method, path, response.status, describe(data, response.statusText));
  }
  return data;
}

export const get = (path) => api("GET", path);
export const post = (path, body) => api("POST", path, body);
