// Exports and training runs (and evaluations) with their state and progress; refreshed every few seconds.

import { api } from "./api.js";
import { badge, h, table, when } from "./dom.js";

const REFRESH_MS = 5000;

function progress(value) {
  return h("span", { class: "progress" }, h("progress", { max: 1, value }), ` ${(100 * value).toFixed(0)} %`);
}

function summary(metrics) {
  const entries = Object.entries(metrics || {}).slice(0, 4);
  return entries.length ? entries.map(([k, v]) => `${k}=${typeof v === "number" ? +v.toFixed(4) : v}`).join(", ") : "–";
}

async function draw(view) {
  const [exports, runs, evaluations] = await Promise.all([
    api("/api/v1/exports?limit=100"),
    api("/api/v1/training-runs?limit=100"),
    api("/api/v1/evaluations?limit=100"),
  ]);
  view.replaceChildren(
    h("h1", {}, "Exports and training"),
    h("h2", {}, "Exports"),
    table("exports", [
      ["Export", (x) => x.id],
      ["Dataset", (x) => x.dataset_id],
      ["Formats", (x) => x.formats.join(", ")],
      ["State", (x) => badge(x.state)],
      ["Progress", (x) => progress(x.progress)],
      ["Files", (x) => String(x.files.length)],
      ["Error", (x) => x.error || ""],
      ["Updated", (x) => when(x.updated_at)],
    ], exports.items, "No export yet."),
    h("h2", {}, "Training runs"),
    table("training-runs", [
      ["Run", (x) => x.name],
      ["Export", (x) => x.export_id || "–"],
      ["State", (x) => badge(x.state)],
      ["Metrics", (x) => summary(x.metrics)],
      ["Error", (x) => x.error || ""],
      ["Updated", (x) => when(x.updated_at)],
    ], runs.items, "No training run yet."),
    h("h2", {}, "Evaluations"),
    table("evaluations", [
      ["Evaluation", (x) => x.id],
      ["Run", (x) => x.training_run_id || "–"],
      ["State", (x) => badge(x.state)],
      ["Metrics", (x) => summary(x.metrics)],
      ["Updated", (x) => when(x.updated_at)],
    ], evaluations.items, "No evaluation yet."),
  );
}

export async function jobs(view) {
  await draw(view);
  const timer = setInterval(() => draw(view).catch(() => {}), REFRESH_MS);
  return () => clearInterval(timer);
}
