// SpaceTools demo page: no framework, no build step. Every text from the server goes in through
// textContent (never innerHTML), so a model's output cannot inject markup into the page.
"use strict";

const $ = (selector) => document.querySelector(selector);
const state = { config: null, scene: null, upload: null, source: "scene", events: null, traces: { offset: 0, limit: 40 } };

function el(tag, attributes = {}, ...children) {
  const node = document.createElement(tag);
  for (const [key, value] of Object.entries(attributes)) {
    if (value === undefined || value === null || value === false) continue;
    if (key === "class") node.className = value;
    else if (key === "text") node.textContent = value;
    else if (key.startsWith("on")) node.addEventListener(key.slice(2), value);
    else node.setAttribute(key, value === true ? "" : value);
  }
  for (const child of children.flat()) {
    if (child === null || child === undefined || child === false) continue;
    node.append(child instanceof Node ? child : document.createTextNode(String(child)));
  }
  return node;
}

function showError(message) {
  $("#error-text").textContent = message;
  $("#error-banner").classList.remove("hidden");
}
$("#error-close").addEventListener("click", () => $("#error-banner").classList.add("hidden"));
window.addEventListener("error", (event) => showError(`page error: ${event.message}`));
window.addEventListener("unhandledrejection", (event) => showError(String(event.reason && event.reason.message || event.reason)));

async function fetchJSON(url, options = {}) {
  let response;
  try {
    response = await fetch(url, options);
  } catch (error) {
    throw new Error(`the demo server did not answer (${error.message})`);
  }
  let body = null;
  try { body = await response.json(); } catch (_) { /* not JSON */ }
  if (!response.ok) throw new Error((body && body.error) || `${response.status} ${response.statusText}`);
  return body;
}

const fmt = (value, digits = 3) => (value === null || value === undefined || Number.isNaN(value)) ? "–" : Number(value).toFixed(digits);
function fillSelect(select, values, { keepFirst = false, labels = null } = {}) {
  const first = keepFirst ? select.options[0] : null;
  select.replaceChildren(...(first ? [first] : []));
  for (const value of values) select.append(el("option", { value, text: labels ? labels(value) : value }));
}
function images(urls, alt) {
  const list = (urls || []).filter(Boolean);
  if (!list.length) return null;
  return el("div", { class: "images" }, list.map((url) => el("a", { href: url, target: "_blank" }, el("img", { src: url, alt, class: alt === "tool output" ? "overlay" : "input" }))));
}

// ------------------------------------------------------------------------------------------ rendering
function rewardBadge(reward) {
  if (reward === null || reward === undefined) return el("span", { class: "badge", text: "unscored" });
  return el("span", { class: `badge reward ${reward >= 0.5 ? "ok" : "bad"}`, text: `reward ${fmt(reward)}` });
}

function renderQuestion(data) {
  return el("div", { class: "card question-card" },
    el("h3", { text: "Question" }),
    el("div", { class: "question-text", text: data.question }),
    images(data.image_urls, "input"),
    el("div", { class: "meta", text: [data.task_type && `task ${data.task_type}`, data.policy && `policy ${data.policy}`, data.mode && `mode ${data.mode}`].filter(Boolean).join(" · ") }));
}

function renderCall(call) {
  const status = call.error ? el("span", { class: "badge bad", text: call.error_kind || "error" }) : el("span", { class: "badge ok", text: "ok" });
  return el("div", { class: `call${call.error ? " error" : ""}` },
    status,
    el("span", { class: "name", text: call.name || "(unparsed call)" }),
    el("span", { class: "meta", text: `  ${fmt(call.latency_s, 2)} s` }),
    el("pre", { class: "args", text: JSON.stringify(call.arguments || {}, null, 1) }),
    el("pre", { class: "output", text: call.output_text || "" }),
    images(call.image_urls, "tool output"));
}

function renderTurn(turn) {
  const thinks = (turn.think || []).map((text) => el("div", { class: "think", text }));
  return el("div", { class: "card turn", "data-index": turn.index },
    el("h3", {}, `Turn ${turn.index + 1} `, el("span", { class: "meta", text: `generation ${fmt(turn.generation_s, 2)} s · tools ${fmt(turn.tool_wait_s, 2)} s${turn.num_tokens ? ` · ${turn.num_tokens} tokens` : ""}` })),
    thinks,
    (turn.calls || []).map(renderCall),
    turn.answer !== null && turn.answer !== undefined ? el("div", { class: "answer-inline" }, "answer: ", el("code", { text: turn.answer })) : null,
    turn.feedback ? el("div", { class: "call error" }, el("pre", { text: turn.feedback })) : null,
    el("details", {}, el("summary", { text: "raw response" }), el("pre", { text: turn.text || "" })));
}

function renderFinal(data) {
  const answer = data.answer ?? data.final_answer;
  return el("div", { id: "final", class: "card final-card" },
    el("h3", {}, "Final answer ", rewardBadge(data.reward)),
    el("div", { class: "answer", text: answer === null || answer === undefined ? "(no answer)" : answer }),
    data.expected ? el("div", { class: "meta expected", text: `expected: ${data.expected}` }) : null,
    el("div", { class: "meta", text: [`stopped: ${data.stop_reason}`, data.reward_reason && `reward: ${data.reward_reason}`,
      data.num_tool_calls !== undefined && `${data.num_tool_calls} tool calls (${data.num_tool_errors} errors)`,
      data.timing && data.timing.wall_s !== undefined && `wall ${fmt(data.timing.wall_s, 2)} s`].filter(Boolean).join(" · ") }));
}

function renderError(message) {
  return el("div", { class: "card error-card" }, el("h3", { text: "Error" }), el("pre", { class: "error-message", text: message }));
}

// ------------------------------------------------------------------------------------------ run view
function setSource(source) {
  state.source = source;
  $("#scene-source").classList.toggle("hidden", source !== "scene");
  $("#upload-source").classList.toggle("hidden", source !== "upload");
  showPreview(source === "scene" ? (state.scene && state.scene.image_urls[0]) : (state.upload && state.upload.url));
  $("#expected").textContent = source === "scene" && state.scene ? `expected answer: ${state.scene.answer}` : "";
}
document.querySelectorAll("input[name=source]").forEach((radio) => radio.addEventListener("change", () => setSource(radio.value)));

function showPreview(url) {
  const preview = $("#preview");
  if (url) { preview.src = url; preview.classList.remove("hidden"); } else preview.classList.add("hidden");
}

let sceneItems = [];
async function loadScenes() {
  const split = $("#split").value;
  if (!split) { $("#scene-count").textContent = "no splits found: run `make table` or pass --data"; return; }
  const params = new URLSearchParams({ split, task: $("#task-filter").value, text: $("#scene-search").value, limit: 200 });
  try {
    const page = await fetchJSON(`/api/scenes?${params}`);
    const chosen = $("#task-filter").value;
    fillSelect($("#task-filter"), page.tasks, { keepFirst: true });
    $("#task-filter").value = chosen;
    sceneItems = page.items;
    $("#scene-list").replaceChildren(...page.items.map((item, index) =>
      el("option", { value: index, text: `[${item.task_type}] ${item.question.slice(0, 110)}` })));
    $("#scene-count").textContent = `${page.total} records${page.total > page.items.length ? ` (first ${page.items.length} shown)` : ""}`;
    if (page.items.length) { $("#scene-list").selectedIndex = 0; chooseScene(); }
  } catch (error) { showError(`could not load the split: ${error.message}`); }
}

function chooseScene() {
  const item = sceneItems[Number($("#scene-list").value)];
  if (!item) return;
  state.scene = item;
  $("#question").value = item.question;
  setSource("scene");
}
$("#split").addEventListener("change", loadScenes);
$("#task-filter").addEventListener("change", loadScenes);
let searchTimer = null;
$("#scene-search").addEventListener("input", () => { clearTimeout(searchTimer); searchTimer = setTimeout(loadScenes, 300); });
$("#scene-list").addEventListener("change", chooseScene);

$("#upload-input").addEventListener("change", async () => {
  const file = $("#upload-input").files[0];
  if (!file) return;
  $("#upload-info").textContent = `uploading ${file.name} (${(file.size / 1024).toFixed(0)} KiB)…`;
  try {
    const stored = await fetchJSON("/api/upload", { method: "POST", body: file, headers: { "Content-Type": file.type || "application/octet-stream" } });
    state.upload = stored;
    const source = stored.source && stored.source.size ? `${stored.source.format || "image"} ${stored.source.size.join("×")} ${stored.source.mode} → ` : "";
    $("#upload-info").textContent = `${file.name}: ${source}${stored.width}×${stored.height} RGB`;
    setSource("upload");
  } catch (error) {
    state.upload = null;
    $("#upload-info").textContent = "";
    showError(`upload failed: ${error.message}`);
  }
});

function describePolicies() {
  const option = $("#policy").selectedOptions[0];
  $("#policy-note").textContent = option && option.dataset.reason ? `unavailable: ${option.dataset.reason}` : "";
}
$("#policy").addEventListener("change", describePolicies);

async function startRun() {
  const body = { question: $("#question").value, policy: $("#policy").value, mode: $("#mode").value,
    max_turns: Number($("#max-turns").value) || 6, prompt_style: $("#prompt-style").value || null };
  if (state.source === "upload") {
    if (!state.upload) { showError("upload an image first"); return; }
    body.upload_id = state.upload.id;
  } else {
    if (!state.scene) { showError("pick a scene first"); return; }
    body.split = $("#split").value; body.record_id = state.scene.id;
  }
  const stream = $("#stream");
  stream.replaceChildren(el("div", { id: "run-status-line", class: "status-line", text: "starting…" }));
  $("#run-button").disabled = true;
  let run;
  try {
    run = await fetchJSON("/api/runs", { method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify(body) });
  } catch (error) {
    stream.append(renderError(error.message));
    $("#run-button").disabled = false;
    return;
  }
  $("#run-status").textContent = `run ${run.run_id}`;
  followRun(run.run_id);
}
$("#run-button").addEventListener("click", startRun);

function followRun(runId) {
  if (state.events) state.events.close();
  const stream = $("#stream");
  const status = $("#run-status-line");
  const source = new EventSource(`/api/runs/${encodeURIComponent(runId)}/events`);
  state.events = source;
  source.onmessage = (message) => {
    const event = JSON.parse(message.data);
    if (event.type === "status") status.textContent = event.message;
    else if (event.type === "start") stream.insertBefore(renderQuestion(event), status.nextSibling);
    else if (event.type === "turn") stream.append(renderTurn(event.turn));
    else if (event.type === "error") stream.append(renderError(event.message));
    else if (event.type === "final") { stream.append(renderFinal(event)); status.textContent = "finished"; }
    else if (event.type === "done") {
      source.close();
      $("#run-button").disabled = false;
      if (status.textContent !== "finished") status.textContent = "stopped";
      refreshStatus();
    }
  };
  source.onerror = () => {
    if (source.readyState === EventSource.CLOSED) {
      $("#run-button").disabled = false;
      showError("lost the connection to the run's event stream");
    }
    // otherwise the browser reconnects by itself and resumes after the last event id
  };
}

// ------------------------------------------------------------------------------------------ Toolshed panel
async function refreshStatus() {
  let status;
  try { status = await fetchJSON("/api/status"); } catch (error) { status = { state: "unreachable", error: error.message }; }
  const stateNode = $("#toolshed-state");
  stateNode.className = `state ${status.state}`;
  stateNode.textContent = status.state + (status.name ? ` · ${status.name}` : "");
  const parts = [];
  if (status.error) parts.push(status.error);
  if (status.uptime_s !== undefined) parts.push(`up ${fmt(status.uptime_s, 0)} s`);
  if (status.sessions !== undefined) parts.push(`${status.sessions} sessions`);
  if (status.cache && status.cache.hit_rate !== null && status.cache.hit_rate !== undefined) parts.push(`cache hits ${(100 * status.cache.hit_rate).toFixed(0)}%`);
  $("#toolshed-summary").textContent = parts.join(" · ");
  const rows = Object.entries(status.tools || {}).map(([name, tool]) => el("tr", { "data-tool": name, title: (tool.methods || []).join(", ") },
    el("td", { text: name }), el("td", { class: "num", text: `${tool.busy}/${tool.actors}${tool.starting ? `+${tool.starting}` : ""}` }),
    el("td", { class: "num", text: tool.queued }), el("td", { class: "num", text: tool.calls }),
    el("td", { class: "num", text: tool.errors }), el("td", { class: "num", text: fmt(tool.p50_ms, 0) }),
    el("td", { class: "num", text: fmt(tool.p95_ms, 0) })));
  $("#toolshed-tools tbody").replaceChildren(...rows);
}

// ------------------------------------------------------------------------------------------ traces view
function traceParams() {
  return new URLSearchParams({ task: $("#f-task").value, model: $("#f-model").value, correct: $("#f-correct").value,
    tool: $("#f-tool").value, source: $("#f-source").value, text: $("#f-text").value,
    offset: state.traces.offset, limit: state.traces.limit });
}

async function loadTraces() {
  let page;
  try { page = await fetchJSON(`/api/traces?${traceParams()}`); } catch (error) { showError(`could not list traces: ${error.message}`); return; }
  for (const [facet, id] of [["task", "#f-task"], ["model", "#f-model"], ["tool", "#f-tool"], ["source", "#f-source"]]) {
    const select = $(id);
    const chosen = select.value;
    fillSelect(select, page.facets[facet], { keepFirst: true });
    select.value = chosen;
  }
  $("#trace-summary").textContent = `${page.total} trajectories · mean reward ${fmt(page.mean_reward)}`;
  const rows = page.items.map((item) => el("tr", { "data-key": item.key, title: item.question, onclick: (event) => openTrace(item.key, event.currentTarget) },
    el("td", { text: item.id }), el("td", { text: item.task_type }), el("td", { text: item.model }),
    el("td", { class: "num", text: fmt(item.reward, 2) }), el("td", { text: item.tools.join(" ") || "–" })));
  $("#trace-list tbody").replaceChildren(...rows);
  const last = Math.min(page.offset + state.traces.limit, page.total);
  $("#f-page").textContent = page.total ? `${page.offset + 1}–${last} of ${page.total}` : "none";
  $("#f-prev").disabled = page.offset === 0;
  $("#f-next").disabled = last >= page.total;
}

async function openTrace(key, row) {
  document.querySelectorAll("#trace-list tr.selected").forEach((node) => node.classList.remove("selected"));
  if (row) row.classList.add("selected");
  const detail = $("#trace-detail");
  try {
    const data = await fetchJSON(`/api/traces/item?${new URLSearchParams({ key })}`);
    const calls = (data.turns || []).flatMap((turn) => turn.calls || []);
    detail.replaceChildren(el("div", {},
      el("div", { class: "meta", text: `${data.id} · ${key}` }),
      renderQuestion({ ...data, mode: null }),
      (data.turns || []).map(renderTurn),
      data.metadata && data.metadata.error ? renderError(data.metadata.error) : null,
      renderFinal({ ...data, answer: data.final_answer, expected: data.metadata && data.metadata.answer,
        num_tool_calls: calls.length, num_tool_errors: calls.filter((call) => call.error).length })));
  } catch (error) { detail.replaceChildren(renderError(`could not open the trajectory: ${error.message}`)); }
}

for (const id of ["#f-task", "#f-model", "#f-correct", "#f-tool", "#f-source"]) $(id).addEventListener("change", () => { state.traces.offset = 0; loadTraces(); });
let traceTimer = null;
$("#f-text").addEventListener("input", () => { clearTimeout(traceTimer); traceTimer = setTimeout(() => { state.traces.offset = 0; loadTraces(); }, 300); });
$("#f-refresh").addEventListener("click", loadTraces);
$("#f-prev").addEventListener("click", () => { state.traces.offset = Math.max(0, state.traces.offset - state.traces.limit); loadTraces(); });
$("#f-next").addEventListener("click", () => { state.traces.offset += state.traces.limit; loadTraces(); });

document.querySelectorAll("nav .tab").forEach((tab) => tab.addEventListener("click", () => {
  document.querySelectorAll("nav .tab").forEach((other) => other.classList.toggle("active", other === tab));
  document.querySelectorAll(".view").forEach((view) => view.classList.toggle("hidden", view.id !== tab.dataset.view));
  if (tab.dataset.view === "traces-view") loadTraces();
}));

// ------------------------------------------------------------------------------------------ start-up
async function init() {
  try {
    state.config = await fetchJSON("/api/config");
  } catch (error) { showError(`could not load the demo's configuration: ${error.message}`); return; }
  const config = state.config;
  $("#policy").replaceChildren(...config.policies.map((policy) => el("option", { value: policy.spec, disabled: !policy.available,
    "data-reason": policy.reason || null, text: policy.available ? policy.label : `${policy.label} (unavailable)` })));
  $("#policy").value = config.default_policy;
  describePolicies();
  fillSelect($("#mode"), config.tools ? config.modes : config.modes.filter((mode) => mode !== "tools"));
  fillSelect($("#prompt-style"), config.prompt_styles);
  $("#max-turns").value = config.max_turns;
  $("#max-turns").max = config.max_turns_limit;
  fillSelect($("#split"), config.splits);
  const preferred = config.splits.find((name) => /(^|\/)test$/.test(name)) || config.splits[0];
  if (preferred) $("#split").value = preferred;
  await loadScenes();
  document.body.dataset.ready = "true";
}

init();
refreshStatus();
setInterval(refreshStatus, 2000);
