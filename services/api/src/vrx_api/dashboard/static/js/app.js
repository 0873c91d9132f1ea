// The dashboard's shell: login with the admin token, navigation by URL fragment, one view at a time.

import { api, ApiError, token } from "./api.js";
import { h } from "./dom.js";
import { overview } from "./overview.js";
import { trajectories } from "./trajectories.js";
import { trajectory } from "./trajectory.js";
import { jobs } from "./jobs.js";

const main = document.getElementById("main");
const nav = document.getElementById("nav");
const who = document.getElementById("who");
const logoutButton = document.getElementById("logout");
let cleanup = null;

function parseHash() {
  const raw = location.hash.replace(/^#\/?/, "");
  const [path, search = ""] = raw.split("?");
  const parts = path.split("/").filter(Boolean).map(decodeURIComponent);
  return { parts, params: new URLSearchParams(search) };
}

function showLogin(message) {
  stopView();
  nav.hidden = true;
  logoutButton.hidden = true;
  who.textContent = "";
  const input = h("input", { id: "token", type: "password", autocomplete: "off", required: true, size: 48 });
  const error = h("p", { id: "login-error", class: "error" }, message || "");
  const form = h(
    "form",
    { id: "login", class: "card" },
    h("h1", {}, "Sign in"),
    h("label", { for: "token" }, "Admin token"),
    input,
    h("button", { type: "submit" }, "Sign in"),
    error,
  );
  form.addEventListener("submit", async (event) => {
    event.preventDefault();
    token.set(input.value.trim());
    try {
      await start();
    } catch (exc) {
      token.clear();
      error.textContent = exc instanceof ApiError ? exc.detail : String(exc);
    }
  });
  main.replaceChildren(form);
  input.focus();
}

function stopView() {
  if (cleanup) cleanup();
  cleanup = null;
}

async function render() {
  stopView();
  const { parts, params } = parseHash();
  const route = parts[0] || "overview";
  for (const link of nav.querySelectorAll("a")) link.classList.toggle("active", link.dataset.route === route);
  const view = h("section", { id: `view-${route}`, class: "view" });
  main.replaceChildren(view);
  try {
    if (route === "trajectories") cleanup = await trajectories(view, params);
    else if (route === "trajectory" && parts[1]) cleanup = await trajectory(view, parts[1]);
    else if (route === "jobs") cleanup = await jobs(view);
    else cleanup = await overview(view, params);
  } catch (exc) {
    if (exc instanceof ApiError && exc.status === 401) return;
    view.append(h("p", { class: "error" }, exc instanceof ApiError ? exc.detail : String(exc)));
  }
}

async function start() {
  const me = await api("/api/v1/me");
  if (me.role !== "admin") {
    throw new ApiError(403, `the dashboard needs an admin token; this one is an ${me.role}'s`);
  }
  who.textContent = me.name;
  nav.hidden = false;
  logoutButton.hidden = false;
  await render();
}

window.addEventListener("hashchange", () => {
  if (token.get()) render();
});
window.addEventListener("vrx:logout", (event) => showLogin(`Signed out: ${event.detail}`));
logoutButton.addEventListener("click", () => {
  token.clear();
  showLogin("Signed out.");
});

if (token.get()) {
  start().catch((exc) => showLogin(exc instanceof ApiError ? exc.detail : String(exc)));
} else {
  showLogin();
}
