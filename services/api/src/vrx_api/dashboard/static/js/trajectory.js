// One trajectory: its record and metrics, QA state (automatic verdict and problems, the label and its history)
// with accept / reject actions, and the 3D replay of the recording.

import { api, ApiError, download } from "./api.js";
import { badge, fmt, h, table, when } from "./dom.js";

const FIELDS = [
  ["Campaign", (t) => t.campaign_id || "–"],
  ["Operator", (t) => t.operator_id || "–"],
  ["Robot", (t) => t.robot],
  ["Task", (t) => t.task],
  ["Control mode", (t) => t.control_mode],
  ["Seed", (t) => String(t.seed)],
  ["Outcome", (t) => `${t.status}: ${t.reason}`],
  ["Ticks", (t) => String(t.ticks)],
  ["Duration", (t) => `${fmt(t.duration_s, 2)} s`],
  ["Grasped", (t) => (t.grasped ? "yes" : "no")],
  ["Size", (t) => `${fmt(t.size_bytes / 1e6, 1)} MB`],
  ["Replay check", (t) => t.replay_state],
  ["Registered", (t) => when(t.registered_at)],
];

function details(t) {
  return h("dl", { id: "trajectory-fields", class: "fields" },
    FIELDS.map(([k, f]) => [h("dt", {}, k), h("dd", { "data-field": k }, f(t))]));
}

function metrics(t) {
  const entries = Object.entries(t.metrics || {});
  if (!entries.length) return h("p", { id: "trajectory-metrics", class: "muted" }, "No replay metrics yet.");
  return h("dl", { id: "trajectory-metrics", class: "fields" },
    entries.map(([k, v]) => [h("dt", {}, k), h("dd", { "data-metric": k }, typeof v === "number" ? fmt(v, 3) : String(v))]));
}

function qaState(t) {
  return h(
    "div",
    { id: "qa-state" },
    h("p", {}, "Automatic QA: ", badge(t.qa_auto)),
    t.qa_problems.length
      ? h("ul", { id: "qa-problems" }, t.qa_problems.map((p) => h("li", {}, `${p.code}: ${p.message} (${p.source || "record"})`)))
      : null,
    h("p", {}, "Label: ", h("span", { id: "qa-label" }, t.qa_label ? badge(t.qa_label) : "not labelled"),
      t.qa_reason ? h("span", { id: "qa-reason" }, ` — ${t.qa_reason}`) : null),
  );
}

function history(items) {
  return table("qa-history", [
    ["When", (x) => when(x.created_at)],
    ["Label", (x) => badge(x.label)],
    ["Reason", (x) => x.reason || ""],
    ["By", (x) => x.labeled_by],
  ], items, "No label yet.");
}

export async function trajectory(view, id) {
  const path = `/api/v1/trajectories/${encodeURIComponent(id)}`;
  let t = await api(path);
  const stateBox = h("div", {}, qaState(t));
  const historyBox = h("div", {}, history(await api(`${path}/qa`)));
  const reason = h("input", { id: "qa-reason-input", maxlength: 4000, size: 40, placeholder: "reason" });
  const message = h("p", { id: "qa-message", class: "muted" });

  async function labelWith(label) {
    message.textContent = "Saving…";
    try {
      await api(`${path}/qa`, { method: "POST", body: { label, reason: reason.value } });
      t = await api(path);
      stateBox.replaceChildren(qaState(t));
      historyBox.replaceChildren(history(await api(`${path}/qa`)));
      message.textContent = `Saved: ${label}.`;
      reason.value = "";
    } catch (exc) {
      message.textContent = exc instanceof ApiError ? exc.detail : String(exc);
    }
  }
  const accept = h("button", { id: "qa-accept", type: "button" }, "Accept");
  const reject = h("button", { id: "qa-reject", type: "button", class: "danger" }, "Reject");
  accept.addEventListener("click", () => labelWith("accept"));
  reject.addEventListener("click", () => labelWith("reject"));

  const fetchFile = h("button", { id: "download", type: "button" }, "Download MCAP");
  const fileMessage = h("span", { id: "download-message", class: "muted" });
  fetchFile.addEventListener("click", async () => {
    fileMessage.textContent = "Downloading…";
    try {
      await download(`${path}/download`, `${t.id}.mcap`);
      fileMessage.textContent = "";
    } catch (exc) {
      fileMessage.textContent = exc instanceof ApiError ? exc.detail : String(exc);
    }
  });

  const replayBox = h("div", { id: "replay", class: "replay" }, h("p", { class: "muted" }, "Loading the replay…"));
  view.replaceChildren(
    h("p", {}, h("a", { href: "#/trajectories" }, "← Trajectories")),
    h("h1", { id: "trajectory-id" }, t.id),
    h("div", { class: "columns" },
      h("div", { class: "card" }, h("h2", {}, "Record"), details(t), h("p", {}, fetchFile, " ", fileMessage),
        h("h2", {}, "Metrics"), metrics(t)),
      h("div", { class: "card" }, h("h2", {}, "QA"), stateBox, h("div", { class: "qa-actions" }, reason, accept, reject),
        message, h("h3", {}, "History"), historyBox)),
    h("h2", {}, "Replay"),
    replayBox,
  );

  let replay = null;
  let stopped = false;
  (async () => {
    try {
      const [scene, { createReplay }] = await Promise.all([api(`${path}/scene`), import("./replay.js")]);
      if (stopped) return;
      replay = createReplay(replayBox, scene);
    } catch (exc) {
      replayBox.replaceChildren(h("p", { id: "replay-error", class: "error" },
        exc instanceof ApiError ? exc.detail : String(exc)));
    }
  })();
  return () => {
    stopped = true;
    if (replay) replay.dispose();
  };
}
