// Trajectory browser: filters (campaign, operator, task, outcome, QA) kept in the URL fragment, a keyset-
// paginated table (next / previous), each row linking to the trajectory's page.

import { api, query } from "./api.js";
import { badge, fmt, h, table, when } from "./dom.js";

const FILTERS = ["campaign_id", "operator_id", "task", "status", "qa_label", "limit"];

function select(name, label, options, value) {
  return h(
    "label",
    {},
    label,
    h("select", { name, id: `filter-${name}` }, options.map(([v, text]) => h("option", { value: v, selected: v === value }, text))),
  );
}

async function choices() {
  const [campaigns, operators] = await Promise.all([
    api("/api/v1/campaigns?limit=500"),
    api("/api/v1/operators?limit=500"),
  ]);
  return { campaigns: campaigns.items, operators: operators.items };
}

export async function trajectories(view, params) {
  const current = Object.fromEntries(FILTERS.map((k) => [k, params.get(k) || ""]));
  if (!current.limit) current.limit = "25";
  const { campaigns, operators } = await choices();
  const form = h(
    "form",
    { id: "filters", class: "filters card" },
    select("campaign_id", "Campaign", [["", "any"], ...campaigns.map((c) => [c.id, c.name])], current.campaign_id),
    select("operator_id", "Operator", [["", "any"], ...operators.map((o) => [o.id, `${o.name} (${o.id})`])],
      current.operator_id),
    h("label", {}, "Task", h("input", { name: "task", id: "filter-task", value: current.task, size: 10,
      pattern: "[A-Za-z0-9_.\\-]*" })),
    select("status", "Outcome", [["", "any"], ["succeeded", "succeeded"], ["failed", "failed"], ["ended", "ended"],
      ["interrupted", "interrupted"]], current.status),
    select("qa_label", "QA", [["", "any"], ["none", "not labelled"], ["accept", "accepted"], ["reject", "rejected"]],
      current.qa_label),
    select("limit", "Per page", [["5", "5"], ["25", "25"], ["50", "50"], ["100", "100"]], current.limit),
    h("button", { type: "submit" }, "Filter"),
  );
  form.addEventListener("submit", (event) => {
    event.preventDefault();
    const values = Object.fromEntries(new FormData(form).entries());
    location.hash = `#/trajectories${query(values)}`;
  });
  const holder = h("div", { id: "trajectory-page" });
  view.replaceChildren(h("h1", {}, "Trajectories"), form, holder);

  const cursors = [null]; // the cursor of each page seen so far: previous goes back one
  async function show(index) {
    const page = await api(`/api/v1/trajectories${query({ ...current, cursor: cursors[index] })}`);
    cursors[index + 1] = page.next_cursor;
    const prev = h("button", { id: "page-prev", type: "button", disabled: index === 0 }, "← Previous");
    const next = h("button", { id: "page-next", type: "button", disabled: !page.next_cursor }, "Next →");
    prev.addEventListener("click", () => show(index - 1));
    next.addEventListener("click", () => show(index + 1));
    holder.replaceChildren(
      table("trajectory-table", [
        ["Trajectory", (t) => h("a", { href: `#/trajectory/${encodeURIComponent(t.id)}`, class: "trajectory-link" }, t.id)],
        ["Campaign", (t) => t.campaign_id || "–"],
        ["Operator", (t) => t.operator_id || "–"],
        ["Task", (t) => t.task],
        ["Mode", (t) => t.control_mode],
        ["Outcome", (t) => badge(t.status)],
        ["Duration", (t) => `${fmt(t.duration_s)} s`],
        ["Auto QA", (t) => badge(t.qa_auto)],
        ["Label", (t) => (t.qa_label ? badge(t.qa_label) : "–")],
        ["Registered", (t) => when(t.registered_at)],
      ], page.items, "No trajectory matches."),
      h("div", { class: "pager" }, prev, h("span", { id: "page-number" }, `page ${index + 1}`), next),
    );
  }
  await show(0);
  return null;
}
