// The bearer token and JSON calls to the Stereotax services (same origin as the page).

const KEY = "stereotax-token";

/** The token from the page's #token=… (then removed from the address bar) or this tab's storage; null if none. */
export function takeToken() {
  const params = new URLSearchParams(location.hash.slice(1));
  const given = params.get("token");
  if (given) {
    sessionStorage.setItem(KEY, given);
    params.delete("token");
    const rest = params.toString();
    history.replaceState(null, "", location.pathname + location.search + (rest ? `#${rest}` : ""));
  }
  return sessionStorage.getItem(KEY);
}

export function saveToken(token) {
  sessionStorage.setItem(KEY, token);
}

export function forgetToken() {
  sessionStorage.removeItem(KEY);
}

/** An error from a service: the HTTP status and the service's own code and message. */
export class ApiError extends Error {
  constructor(status, code, message) {
    super(message);
    this.status = status;
    this.code = code;
  }
}

export class Api {
  constructor(token) {
    this.token = token;
  }

  async call(method, path, body = undefined, headers = {}) {
    let r;
    try {
      r = await fetch(path, {
        method,
        headers: { Authorization: `Bearer ${this.token}`, ...(body ? { "Content-Type": "application/json" } : {}), ...headers },
        body: body ? JSON.stringify(body) : undefined,
        keepalive: method === "DELETE",
      });
    } catch (exc) {
      throw new ApiError(0, "unreachable", `the service could not be reached (${exc.message})`);
    }
    if (r.status === 204) return null;
    const text = await r.text();
    let data = null;
    try {
      data = text ? JSON.parse(text) : null;
    } catch {
      data = null;
    }
    if (!r.ok) {
      const detail = data?.detail ?? {};
      throw new ApiError(r.status, detail.code ?? "http_error", detail.message ?? `${method} ${path}: HTTP ${r.status}`);
    }
    return data;
  }

  get(path) {
    return this.call("GET", path);
  }
}

/** Show the page's sign-in form (#login with #login-form, #token, #login-error); `retry` runs with the new token. */
export function askToken(message, retry) {
  const $ = (id) => document.getElementById(id);
  $("login").hidden = false;
  $("login-error").textContent = message;
  $("token").focus();
  $("login-form").onsubmit = (e) => {
    e.preventDefault();
    saveToken($("token").value.trim());
    $("login").hidden = true;
    retry();
  };
}

/**
 * The signed-in API and the case list, or null: without a token (or with a refused one) the sign-in form is shown
 * and `retry` runs once a token is given; any other failure goes to `fail` with a sentence for the user.
 */
export async function openCatalogue(retry, fail) {
  const token = takeToken();
  if (!token) {
    askToken("", retry);
    return null;
  }
  const api = new Api(token);
  try {
    return { api, cases: await api.get("/api/v1/cases") };
  } catch (exc) {
    if (exc instanceof ApiError && exc.status === 401) {
      forgetToken();
      askToken("That token was not accepted.", retry);
    } else {
      fail(`The case list could not be read: ${exc.message}`);
    }
    return null;
  }
}
