// Plots as plain SVG: horizontal bars, one mark (rect.mark) per item, labelled, scaled to `max`.

import { s } from "./dom.js";

const ROW = 24;
const LABEL_W = 190;
const BAR_W = 320;
const VALUE_W = 90;

/**
 * An SVG bar chart. items: [{label, value, text}] (value null: no bar, text says why); max: the full-scale
 * value (default: the largest value).
 */
export function barChart(id, title, items, { max, unit = "" } = {}) {
  const values = items.map((i) => i.value).filter((v) => v !== null && v !== undefined);
  const full = max ?? Math.max(1e-9, ...values);
  const height = 28 + ROW * Math.max(1, items.length);
  const svg = s("svg", {
    id, class: "plot", width: LABEL_W + BAR_W + VALUE_W, height, role: "img", "aria-label": title,
    viewBox: `0 0 ${LABEL_W + BAR_W + VALUE_W} ${height}`,
  });
  svg.append(s("text", { x: 0, y: 14, class: "plot-title", text: title }));
  svg.append(s("line", { x1: LABEL_W, y1: 20, x2: LABEL_W, y2: height, class: "axis" }));
  items.forEach((item, i) => {
    const y = 24 + i * ROW;
    svg.append(s("text", { x: LABEL_W - 6, y: y + 15, class: "plot-label", "text-anchor": "end", text: item.label }));
    const v = item.value ?? 0;
    const width = item.value === null || item.value === undefined ? 0 : Math.max(1, (BAR_W * Math.min(v, full)) / full);
    svg.append(s("rect", {
      x: LABEL_W, y: y + 3, width: width.toFixed(1), height: ROW - 8, class: "mark",
      "data-label": item.label, "data-value": item.value ?? "",
    }));
    const text = item.text ?? `${v.toFixed(1)}${unit}`;
    svg.append(s("text", { x: LABEL_W + width + 6, y: y + 15, class: "plot-value", text }));
  });
  return svg;
}
