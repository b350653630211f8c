// The results page: the study's statistics, re-fetched and redrawn in place whenever a
// questionnaire is submitted or a robot summary arrives, on this instance or another.
"use strict";

(() => {
  const root = document.getElementById("results");
  const slug = root.dataset.slug;
  const base = `/api/studies/${slug}`;
  const form = document.getElementById("results-filters");
  const { api, showError } = hcbench;
  const PLOT_CONFIG = { displaylogo: false, responsive: true, modeBarButtonsToRemove: ["lasso2d", "select2d"] };
  // Events after which the numbers can differ.
  const CHANGES = new Set([
    "session.questionnaire_submitted", "trial.completed", "trial.aborted", "trial.corrected",
    "robot.summary", "response.corrected", "quality_flag.reviewed",
    "participant.withdrawn", "session.aborted",
  ]);

  function filters() {
    const data = new FormData(form);
    const params = new URLSearchParams();
    if (data.get("scenario")) params.set("scenario", data.get("scenario"));
    if (data.get("include_aborted")) params.set("include_aborted", "true");
    if (data.get("exclude_flagged")) params.set("exclude_flagged", "true");
    return params;
  }

  function updateDownloads(params) {
    for (const link of form.querySelectorAll("[data-download]")) {
      const query = new URLSearchParams(params);
      if (link.dataset.download !== "json") query.set("format", link.dataset.download);
      const text = query.toString();
      link.href = `${base}/statistics${text ? `?${text}` : ""}`;
    }
  }

  function summary(view) {
    const n = view.n;
    const parts = [
      `${n.participants} participants`,
      `${n.responses} questionnaires`,
      `${n.trials_completed} completed trials (${n.trials_robot_completed} with a robot)`,
    ];
    const flagged = Object.values(view.quality_counts || {}).reduce((a, b) => a + b, 0);
    if (flagged) parts.push(`${flagged} data-quality flag${flagged === 1 ? "" : "s"}`);
    // Numbers from too small a sample are said here too, not only beside the number.
    const caveats = (view.caveats || []).length;
    if (caveats) parts.push(`${caveats} small-sample caveat${caveats === 1 ? "" : "s"}`);
    const when = new Date(view.generated_at).toLocaleTimeString();
    if (!view.stale) return `${parts.join(" · ")} · updated ${when}`;
    // After a change the counts, Table II and the means are new at once; the tests, models
    // and reliability are those of the previous data until recomputed (greyed out).
    const fresh = (view.updating || []).length && view.inference_generated_at;
    const state = fresh
      ? `descriptives updated ${when}; tests as of ${new Date(view.inference_generated_at).toLocaleTimeString()}, updating…`
      : `as of ${when}, updating…`;
    return `${parts.join(" · ")} · ${state}`;
  }

  function drawFigure(node, figure) {
    if (!figure) {
      if (window.Plotly) Plotly.purge(node);
      node.replaceChildren(hcbench.el("p", { class: "empty" }, "No data yet."));
      node.dataset.empty = "true";
      return;
    }
    if (node.dataset.empty) { node.replaceChildren(); delete node.dataset.empty; }
    // The card's heading names the chart; plotly's own title would say it twice.
    const layout = { ...figure.layout, autosize: true, title: { text: "" }, margin: { l: 56, r: 16, t: 36, b: 48 } };
    Plotly.react(node, figure.data, layout, PLOT_CONFIG);
  }

  // plotly.js is deferred: the first numbers are asked for at once, so that the server
  // computes them while the browser compiles plotly.js; drawing waits for both.
  const plotlyScript = document.getElementById("plotly-js");
  const plotlyReady = window.Plotly || !plotlyScript ? Promise.resolve() : new Promise((resolve) => {
    plotlyScript.addEventListener("load", resolve, { once: true });
    plotlyScript.addEventListener("error", resolve, { once: true });  // drawing then says why
  });

  let shown = null;  // the view on screen

  function render(view, asked) {
    // Numbers for other filters than the ones now chosen are as stale as those of older data.
    const stale = Boolean(view.stale) || asked !== filters().toString();
    shown = view;
    const updating = new Set(view.updating || []);
    const mark = (node, part) => {
      if (updating.has(part)) node.dataset.updating = "true"; else delete node.dataset.updating;
    };
    for (const node of root.querySelectorAll("[data-table]")) {
      const html = view.tables[node.dataset.table];
      if (html !== undefined && node.innerHTML !== html) node.innerHTML = html;
      mark(node, `tables.${node.dataset.table}`);
    }
    for (const node of root.querySelectorAll("[data-figure]")) {
      drawFigure(node, view.figures[node.dataset.figure]);
      mark(node, `figures.${node.dataset.figure}`);
    }
    document.getElementById("results-summary").textContent = summary({ ...view, stale });
    document.getElementById("synthetic-banner").hidden = !view.synthetic;
    root.dataset.updates = String(Number(root.dataset.updates) + 1);
    root.dataset.stale = String(stale);
    root.dataset.participants = String(view.n.participants);
    root.dataset.responses = String(view.n.responses);
    root.dataset.trialsCompleted = String(view.n.trials_completed);
  }

  // One request at a time; changes during a request cause exactly one more.
  let loading = false, again = false;
  async function load() {
    if (loading) { again = true; return; }
    loading = true;
    root.setAttribute("aria-busy", "true");
    const params = filters();
    const asked = params.toString();
    updateDownloads(params);
    params.set("allow_stale", "true");
    try {
      const view = await api("GET", `${base}/results?${params}`);
      await plotlyReady;
      render(view, asked);
      // The previous numbers (or, after a change, the new descriptives over the previous
      // tests), shown at once; the rest is being computed: ask again.
      if (view.stale) setTimeout(load, 1000);
    } catch (error) {
      showError(error);
    } finally {
      loading = false;
      root.removeAttribute("aria-busy");
      if (again) { again = false; load(); }
    }
  }

  const indicator = document.getElementById("live-indicator");
  function setLive(open) {
    indicator.classList.toggle("on", open);
    document.getElementById("live-text").textContent = open ? "live" : "reconnecting…";
  }

  // A filter change asks for numbers not computed yet (seconds for a large study): until they
  // arrive, the ones on screen are marked as updating at once, as after a data change.
  function markUpdating() {
    root.dataset.stale = "true";
    root.setAttribute("aria-busy", "true");
    if (shown) document.getElementById("results-summary").textContent = summary({ ...shown, stale: true });
  }

  form.addEventListener("change", () => { markUpdating(); load(); });
  form.addEventListener("submit", (event) => { event.preventDefault(); load(); });
  const soon = hcbenchLive.debounced(load, 250);
  const stream = hcbenchLive.listen(`${base}/events`, (type) => { if (CHANGES.has(type)) soon(); }, setLive);
  // Without a live stream (a proxy that buffers SSE), look again every 10 s.
  setInterval(() => {
    const live = stream && stream.readyState === EventSource.OPEN;
    if (!live && document.visibilityState === "visible") load();
  }, 10000);
  load();
})();
