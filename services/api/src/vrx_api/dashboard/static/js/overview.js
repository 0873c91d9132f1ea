// Overview: totals, live sessions and workers, campaign progress toward targets, and success rate and
// completion time per task x control mode and per operator. Refreshed every few seconds.

import { api, query } from "./api.js";
import { badge, fmt, h, pct, table, when } from "./dom.js";
import { barChart } from "./plots.js";

const REFRESH_MS = 5000;

/** Sums the per (task, mode, operator) groups of /stats by `key` (success rate, mean completion). */
export function aggregate(groups, key) {
  const out = new Map();
  for (const g of groups) {
    const k = key(g);
    const a = out.get(k) || { label: k, trajectories: 0, successes: 0, completionSum: 0 };
    a.trajectories += g.trajectories;
    a.successes += g.successes;
    if (g.mean_completion_s !== null) a.completionSum += g.mean_completion_s * g.successes;
    out.set(k, a);
  }
  return [...out.values()]
    .sort((x, y) => x.label.localeCompare(y.label))
    .map((a) => ({
      ...a,
      rate: a.trajectories ? a.successes / a.trajectories : null,
      completion: a.successes ? a.completionSum / a.successes : null,
    }));
}

function number(id, label, value) {
  return h("div", { class: "stat card" }, h("div", { id, class: "stat-value" }, String(value)), h("div", {}, label));
}

function progressChart(campaigns) {
  return barChart(
    "plot-campaigns",
    "Campaign progress (successes / target)",
    campaigns.map((c) => ({
      label: c.name,
      value: c.fraction,
      text: `${c.successes} / ${c.target} (${c.state})`,
    })),
    { max: 1 },
  );
}

function rateChart(id, title, rows) {
  return barChart(id, title, rows.map((r) => ({
    label: r.label, value: r.rate, text: `${pct(r.rate)} of ${r.trajectories}`,
  })), { max: 1 });
}

function timeChart(id, title, rows) {
  return barChart(id, title, rows.map((r) => ({
    label: r.label, value: r.completion, text: r.completion === null ? "no success" : `${fmt(r.completion)} s`,
  })));
}

function campaignPicker(campaigns, selected) {
  const picker = h("select", { id: "overview-campaign" },
    h("option", { value: "" }, "all campaigns"),
    campaigns.map((c) => h("option", { value: c.id, selected: c.id === selected }, c.name)));
  picker.addEventListener("change", () => {
    location.hash = `#/overview${query({ campaign_id: picker.value })}`;
  });
  return h("label", { class: "picker" }, "Statistics of ", picker);
}

async function draw(view, campaignId) {
  const [stats, sessions, workers, operators, campaigns] = await Promise.all([
    api(`/api/v1/stats${query({ campaign_id: campaignId })}`),
    api("/api/v1/sessions?state=live&limit=100"),
    api("/api/v1/workers"),
    api("/api/v1/operators?limit=500"),
    api("/api/v1/campaigns?limit=500"),
  ]);
  const names = new Map(operators.items.map((o) => [o.id, o.name]));
  const operatorName = (id) => (id ? names.get(id) || id : "(none)");
  const byMode = aggregate(stats.groups, (g) => `${g.task} · ${g.control_mode}`);
  // Grouped by id (two operators may share a name), labelled by name.
  const byOperator = aggregate(stats.groups, (g) => g.operator_id).map((r) => ({ ...r, label: operatorName(r.label) }));
  view.replaceChildren(
    h("h1", {}, "Overview"),
    campaignPicker(campaigns.items, campaignId),
    h(
      "div",
      { class: "stats" },
      number("stat-trajectories", "trajectories", stats.trajectories),
      number("stat-successes", "successes", stats.successes),
      number("stat-live-sessions", "live sessions", stats.live_sessions),
      number("stat-live-workers", "live workers", stats.live_workers),
    ),
    h("h2", {}, "Campaigns"),
    stats.campaigns.length ? progressChart(stats.campaigns) : h("p", { class: "muted" }, "No campaign yet."),
    h("h2", {}, "Per task and control mode"),
    h(
      "div",
      { class: "plots" },
      rateChart("plot-success-mode", "Task success rate", byMode),
      timeChart("plot-time-mode", "Mean completion time (successes)", byMode),
    ),
    h("h2", {}, "Per operator"),
    h(
      "div",
      { class: "plots" },
      rateChart("plot-success-operator", "Task success rate", byOperator),
      timeChart("plot-time-operator", "Mean completion time (successes)", byOperator),
    ),
    h("h2", {}, "Live sessions"),
    table("live-sessions", [
      ["Session", (x) => x.id],
      ["Operator", (x) => operatorName(x.operator_id)],
      ["Campaign", (x) => x.campaign_id || "–"],
      ["Worker", (x) => x.worker_id],
      ["State", (x) => badge(x.state)],
      ["Started", (x) => when(x.started_at)],
    ], sessions.items, "No live session."),
    h("h2", {}, "Workers"),
    table("workers", [
      ["Worker", (x) => x.id],
      ["State", (x) => badge(x.live ? "live" : "gone")],
      ["Sessions", (x) => `${x.sessions} / ${x.capacity}`],
      ["Scenes", (x) => x.scenes.join(", ")],
      ["Last seen", (x) => when(x.last_seen_at)],
    ], workers, "No worker has reported."),
    h("p", { class: "muted", id: "refreshed" }, `Updated ${new Date().toLocaleTimeString()}`),
  );
}

export async function overview(view, params) {
  const campaignId = params.get("campaign_id") || "";
  await draw(view, campaignId);
  const timer = setInterval(() => draw(view, campaignId).catch(() => {}), REFRESH_MS);
  return () => clearInterval(timer);
}
