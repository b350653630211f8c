// The benchmark pages. The list: a create form whose refusals are said in place. One
// benchmark: its members (add, remove), the pooled comparison (leaderboard, forest plots,
// heterogeneity), the replication report and the scores predicted from robot metrics, all read
// from the benchmarks API and fetched again whenever a member study changes.
"use strict";

(() => {
  const { api, el, showError } = hcbench;

  function say(box, error) {
    // A 422's problems each name their field; the detail already lists them in words.
    box.textContent = error.message;
    box.hidden = false;
  }

  // ----------------------------------------------------------------------------------------
  // The list page: create a benchmark
  // ----------------------------------------------------------------------------------------
  const create = document.getElementById("new-benchmark");
  if (create) {
    const box = document.getElementById("new-benchmark-error");
    create.addEventListener("submit", async (event) => {
      event.preventDefault();
      box.hidden = true;
      const data = new FormData(create);
      const body = {
        slug: data.get("slug").trim(),
        name: data.get("name").trim(),
        description: data.get("description").trim(),
        conditions: data.get("conditions").split(",").map((c) => c.trim()).filter(Boolean),
      };
      try {
        const benchmark = await api("POST", "/api/benchmarks", body);
        location.href = `/benchmarks/${benchmark.slug}`;
      } catch (error) {
        say(box, error);
      }
    });
  }

  const root = document.getElementById("benchmark");
  if (!root) return;

  // ----------------------------------------------------------------------------------------
  // One benchmark
  // ----------------------------------------------------------------------------------------
  const slug = root.dataset.slug;
  const base = `/api/benchmarks/${slug}`;
  const canWrite = root.dataset.canWrite === "true";
  const studies = JSON.parse(document.getElementById("bench-studies").textContent);
  const studyBySlug = new Map(studies.map((s) => [s.slug, s]));
  let benchmark = JSON.parse(document.getElementById("bench-initial").textContent);
  const form = document.getElementById("bench-filters");
  const PLOT_CONFIG = { displaylogo: false, responsive: true, modeBarButtonsToRemove: ["lasso2d", "select2d"] };
  // The member events after which the pooled numbers can differ (as the results page's).
  const CHANGES = new Set([
    "session.questionnaire_submitted", "trial.completed", "trial.aborted", "trial.corrected",
    "robot.summary", "response.corrected", "quality_flag.reviewed",
    "participant.withdrawn", "session.aborted",
  ]);
  // A browser keeps at most 6 connections to one server over HTTP/1.1, and an event stream
  // holds one for good: past this many members, the others are looked at every minute.
  const MAX_STREAMS = 3;
  const POLL_MS = 60000;

  const withQuery = (url, query) => (query.toString() ? `${url}?${query}` : url);
  const fmt = (x, digits = 3) => (x === null || x === undefined || Number.isNaN(x) ? "—" : Number(x).toFixed(digits));
  const pvalue = (p) => (p === null || p === undefined ? "—" : p < 0.001 ? "< .001" : Number(p).toFixed(3));
  // "p < .001" or "p = 0.042", as a sentence reads it.
  const pIs = (p) => { const text = pvalue(p); return text.startsWith("<") || text === "—" ? text : `= ${text}`; };
  const ci = (low, high, digits = 3) => `[${fmt(low, digits)}, ${fmt(high, digits)}]`;
  function measureName(measure) {
    if (measure.endsWith("_norm")) {
      const factor = measure.slice(0, -5);
      return `${factor.charAt(0).toUpperCase()}${factor.slice(1)} (RoSAS, 0–1)`;
    }
    return measure;
  }
  function chip(label) {
    const index = benchmark.conditions.indexOf(label);
    return el("span", { class: `chip small${index >= 0 ? ` cond-${index % 5}` : ""}` }, label);
  }
  function table(headers, rows, attrs = {}) {
    return el("table", attrs,
      el("thead", {}, el("tr", {}, headers.map((h) => el("th", { scope: "col" }, h)))),
      el("tbody", {}, rows));
  }

  // --- members ----------------------------------------------------------------------------

  function renderMembers() {
    const node = document.getElementById("members");
    if (!benchmark.members.length) {
      node.replaceChildren(el("p", { class: "empty" }, "No member study yet." + (canWrite ? " Add one below." : "")));
    } else {
      const rows = benchmark.members.map((m) => el("tr", { "data-member": m.study },
        el("td", {}, el("a", { href: `/studies/${m.study}` }, m.study), el("span", { class: "detail muted small" }, ` ${m.name}`)),
        el("td", {}, el("code", { class: "hash", title: m.protocol_sha256 }, m.protocol_sha256.slice(0, 12))),
        el("td", {}, m.instruments.join(", ")),
        el("td", { class: "condition-map-cell" }, Object.entries(m.condition_map).map(([code, label]) =>
          el("span", { class: "map-pair" }, el("code", {}, code), " → ", label === null ? el("em", { class: "muted" }, "left out") : chip(label)))),
        el("td", {}, m.replication_of || "—"),
        canWrite ? el("td", {}, el("button", {
          type: "button", class: "small danger", "data-testid": `remove-${m.study}`,
          onclick: () => removeStudy(m.study),
        }, "Remove")) : null,
      ));
      const headers = ["Study", "Protocol hash", "Questionnaires", "Condition map", "Replication of"];
      if (canWrite) headers.push("");
      node.replaceChildren(table(headers, rows));
    }
    renderAddForm();
    renderStudyFilter();
  }

  async function removeStudy(study) {
    const box = document.getElementById("members-error");
    box.hidden = true;
    try {
      benchmark = await api("DELETE", `${base}/studies/${study}`);
      membersChanged();
    } catch (error) {
      say(box, error);
    }
  }

  // --- add a study ---------------------------------------------------------------------------

  const add = document.getElementById("add-study");
  const LEAVE_OUT = "__leave_out__";

  function renderAddForm() {
    if (!add) return;
    const members = new Set(benchmark.members.map((m) => m.study));
    const select = add.elements.study;
    const chosen = select.value;
    select.replaceChildren(el("option", { value: "" }, "choose a study…"),
      ...studies.filter((s) => !members.has(s.slug)).map((s) =>
        el("option", { value: s.slug, selected: s.slug === chosen }, `${s.name} (${s.slug})${s.archived ? ", archived" : ""}`)));
    const original = add.elements.replication_of;
    const was = original.value;
    original.replaceChildren(el("option", { value: "" }, "(not a replication)"),
      ...benchmark.members.map((m) => el("option", { value: m.study, selected: m.study === was }, m.study)));
    if (select.value !== chosen) renderMapRows();
  }

  function renderMapRows() {
    const study = studyBySlug.get(add.elements.study.value);
    const fieldset = add.querySelector(".condition-map");
    const rows = document.getElementById("map-rows");
    fieldset.hidden = !study;
    if (!study) { rows.replaceChildren(); return; }
    rows.replaceChildren(...study.conditions.map((c) => {
      // A code that is one of the benchmark's labels is that method unless said otherwise;
      // any other must be mapped (or left out) by hand: the server refuses it unmapped.
      const preset = benchmark.conditions.includes(c.code) ? c.code : "";
      const options = [
        el("option", { value: "", selected: preset === "" }, "— not mapped —"),
        ...benchmark.conditions.map((label) => el("option", { value: label, selected: label === preset }, label)),
        el("option", { value: LEAVE_OUT }, "leave out"),
      ];
      return el("tr", {},
        el("th", { scope: "row" }, el("code", {}, c.code), el("span", { class: "muted small" }, ` ${c.label} · ${c.kind}`)),
        el("td", {}, el("select", { "data-code": c.code, "aria-label": `benchmark condition of ${c.code}`, "data-testid": `map-${c.code}` }, options)));
    }));
  }

  if (add) {
    add.elements.study.addEventListener("change", () => { document.getElementById("add-error").hidden = true; renderMapRows(); });
    add.addEventListener("submit", async (event) => {
      event.preventDefault();
      const box = document.getElementById("add-error");
      box.hidden = true;
      const study = add.elements.study.value;
      if (!study) { say(box, new Error("Choose the study to add.")); return; }
      const conditionMap = {};
      for (const select of add.querySelectorAll("select[data-code]")) {
        if (select.value === LEAVE_OUT) conditionMap[select.dataset.code] = null;
        else if (select.value) conditionMap[select.dataset.code] = select.value;
      }
      const body = { study, condition_map: conditionMap };
      if (add.elements.replication_of.value) body.replication_of = add.elements.replication_of.value;
      try {
        benchmark = await api("POST", `${base}/studies`, body);
        add.elements.study.value = "";
        add.elements.replication_of.value = "";
        renderMapRows();
        membersChanged();
      } catch (error) {
        say(box, error);
      }
    });
  }

  // --- filters and downloads ---------------------------------------------------------------

  function renderStudyFilter() {
    const node = document.getElementById("filter-studies");
    const unticked = new Set([...node.querySelectorAll("input:not(:checked)")].map((i) => i.value));
    node.replaceChildren(...benchmark.members.map((m) => el("label", { class: "check" },
      el("input", { type: "checkbox", name: "studies", value: m.study, checked: !unticked.has(m.study), "data-testid": `filter-study-${m.study}` }),
      m.study)));
    if (!benchmark.members.length) node.replaceChildren(el("span", { class: "muted small" }, "no members"));
    // The scenarios any member has (a member without the chosen one is left out, and said so).
    const scenarios = [...new Set(benchmark.members.flatMap((m) => (studyBySlug.get(m.study) || { scenarios: [] }).scenarios))];
    const select = form.elements.scenario;
    const chosen = select.value;
    select.replaceChildren(el("option", { value: "" }, "every scenario"),
      ...scenarios.map((s) => el("option", { value: s, selected: s === chosen }, s)));
  }

  function filters() {
    const data = new FormData(form);
    const params = new URLSearchParams();
    if (data.get("scenario")) params.set("scenario", data.get("scenario"));
    const ticked = data.getAll("studies");
    if (ticked.length && ticked.length < benchmark.members.length) params.set("studies", ticked.join(","));
    if (data.get("method") && data.get("method") !== "REML") params.set("method", data.get("method"));
    return params;
  }

  function updateDownloads(params) {
    for (const link of form.querySelectorAll("[data-download]")) {
      const kind = link.dataset.download;
      if (kind === "replication") {
        const query = new URLSearchParams();
        if (params.get("scenario")) query.set("scenario", params.get("scenario"));
        link.href = withQuery(`${base}/replication`, query);
        continue;
      }
      const query = new URLSearchParams(params);
      if (kind !== "json") query.set("format", kind);
      if (kind === "csv") query.set("table", link.dataset.table);
      link.href = withQuery(`${base}/comparison`, query);
    }
  }

  // --- leaderboard -------------------------------------------------------------------------

  function renderLeaderboard(document_) {
    const node = document.getElementById("leaderboard");
    if (!document_.leaderboard.length) {
      node.replaceChildren(el("p", { class: "empty" }, "No pooled estimates (see the notes above)."));
      return;
    }
    const models = new Map(document_.models.map((m) => [m.measure, m]));
    node.replaceChildren(...document_.leaderboard.map((board) => {
      const model = models.get(board.measure);
      const test = model ? `LRT χ²(${model.lrt_df}) = ${fmt(model.lrt_chi2, 2)}, p ${pIs(model.lrt_p)}` : "";
      const rows = board.methods.map((m) => el("tr", {},
        el("td", {}, String(m.rank)),
        el("td", {}, chip(m.condition)),
        el("td", { class: "num" }, fmt(m.estimate)),
        el("td", { class: "num nowrap" }, ci(m.ci_low, m.ci_high)),
        el("td", { class: "num" }, String(m.studies)),
        el("td", { class: "num" }, String(m.participants))));
      return el("figure", { class: "board", "data-testid": `leaderboard-${board.measure}` },
        el("figcaption", {}, el("strong", {}, measureName(board.measure)), el("span", { class: "muted small" }, ` ${test}`)),
        el("div", { class: "fragment scroll compact" }, table(["#", "Method", "EMM", "95% CI", "k", "n"], rows)));
    }));
  }

  // --- forest plots and heterogeneity ------------------------------------------------------

  const chosen = new Set();  // "measure|a|b" of the contrasts drawn
  const key = (row) => `${row.measure}|${row.a}|${row.b}`;
  let comparison = null;

  function renderForestChoice() {
    const measures = [...new Set(comparison.meta.map((r) => r.measure))];
    const select = document.getElementById("forest-measure");
    const was = select.value;
    select.replaceChildren(...measures.map((m) => el("option", { value: m, selected: m === was }, measureName(m))));
    const measure = select.value;
    const contrasts = comparison.meta.filter((r) => r.measure === measure);
    if (contrasts.length && !contrasts.some((r) => chosen.has(key(r)))) chosen.add(key(contrasts[0]));
    document.getElementById("forest-contrasts").replaceChildren(...contrasts.map((r) => el("label", { class: "check" },
      el("input", { type: "checkbox", value: key(r), checked: chosen.has(key(r)), "data-testid": `contrast-${r.a}-${r.b}` }),
      `${r.a} − ${r.b}`)));
    if (!measures.length) {
      document.getElementById("forest-contrasts").replaceChildren(el("span", { class: "muted small" }, "no contrast could be pooled"));
    }
    return { measure, contrasts };
  }

  function forestFigure(row, effects) {
    // Top to bottom: the studies, the pooled diamond, the prediction interval.
    const n = effects.length;
    const ys = effects.map((_, i) => n + 1 - i);
    const pooledY = 1, piY = 0, half = 0.32;
    const studyTrace = {
      type: "scatter", mode: "markers", name: "studies", x: effects.map((e) => e.effect), y: ys,
      marker: { symbol: "square", color: "#1f5fbf", size: effects.map((e) => 7 + (e.weight || 0) / 6) },
      error_x: { type: "data", symmetric: false, color: "#1f5fbf",
        array: effects.map((e) => e.ci_high - e.effect), arrayminus: effects.map((e) => e.effect - e.ci_low) },
      text: effects.map((e) => `${e.study}: ${fmt(e.effect)} ${ci(e.ci_low, e.ci_high)}, n = ${e.n}, weight ${fmt(e.weight, 1)}%`),
      hoverinfo: "text",
    };
    const diamond = {
      type: "scatter", mode: "lines", name: "pooled (random effects)", fill: "toself", fillcolor: "#14263f",
      line: { color: "#14263f" },
      x: [row.ci_low, row.estimate, row.ci_high, row.estimate, row.ci_low],
      y: [pooledY, pooledY + half, pooledY, pooledY - half, pooledY],
      text: `pooled ${fmt(row.estimate)} ${ci(row.ci_low, row.ci_high)}`, hoverinfo: "text",
    };
    const interval = {
      type: "scatter", mode: "lines+markers", name: "95% prediction interval", x: [row.pi_low, row.pi_high], y: [piY, piY],
      line: { color: "#8a5a00", width: 3 }, marker: { symbol: "line-ns-open", size: 12, color: "#8a5a00" },
      text: `prediction interval ${ci(row.pi_low, row.pi_high)}`, hoverinfo: "text",
    };
    const labels = effects.map((e) => `${e.study} (n=${e.n}, ${fmt(e.weight, 1)}%)`);
    const layout = {
      autosize: true, height: 130 + 34 * (n + 2), showlegend: false,
      margin: { l: 190, r: 16, t: 8, b: 44 },
      xaxis: { title: { text: `${row.a} − ${row.b}`, standoff: 4 }, zeroline: false },
      yaxis: { tickvals: [...ys, pooledY, piY], ticktext: [...labels, "Pooled (RE)", "Prediction interval"], range: [-0.7, n + 1.7], fixedrange: true },
      shapes: [{ type: "line", xref: "x", yref: "paper", x0: 0, x1: 0, y0: 0, y1: 1, line: { color: "#9aa4ae", dash: "dot", width: 1 } }],
    };
    return { data: [studyTrace, diamond, interval], layout };
  }

  function heterogeneityText(row) {
    return `k = ${row.studies} · pooled ${fmt(row.estimate)} ${ci(row.ci_low, row.ci_high)}, p ${pIs(row.p)} · ` +
      `τ² = ${fmt(row.tau2, 4)} · I² = ${fmt(row.i2, 1)}% · Q(${row.q_df}) = ${fmt(row.q, 2)}, p ${pIs(row.q_p)} · ` +
      `PI ${ci(row.pi_low, row.pi_high)}` +
      (row.left_out_studies.length ? ` · left out (no spread): ${row.left_out_studies.join(", ")}` : "");
  }

  function renderForests() {
    const { measure, contrasts } = renderForestChoice();
    const node = document.getElementById("forests");
    const wanted = contrasts.filter((r) => chosen.has(key(r)));
    const keep = new Set(wanted.map(key));
    for (const figure of [...node.children]) {
      if (keep.has(figure.dataset.contrast)) continue;
      const chart = figure.querySelector(".chart");
      if (chart && window.Plotly) Plotly.purge(chart);
      figure.remove();
    }
    if (!wanted.length) {
      node.replaceChildren(el("p", { class: "empty" }, comparison.meta.length ? "Tick a contrast to draw its forest plot." : "No contrast has 2 studies with data to pool."));
    } else {
      node.querySelector(":scope > .empty")?.remove();
    }
    for (const row of wanted) {
      let figure = node.querySelector(`[data-contrast="${CSS.escape(key(row))}"]`);
      if (!figure) {
        figure = el("figure", { class: "forest", "data-contrast": key(row), "data-testid": `forest-${row.measure}-${row.a}-${row.b}` },
          el("figcaption", {}), el("div", { class: "chart forest-chart" }));
        node.append(figure);
      }
      figure.querySelector("figcaption").replaceChildren(
        el("strong", {}, `${measureName(row.measure)}: ${row.a} − ${row.b}`), el("br"),
        el("span", { class: "muted small" }, heterogeneityText(row)));
      const effects = comparison.study_effects.filter((e) => key(e) === key(row) && e.weight !== undefined);
      const { data, layout } = forestFigure(row, effects);
      const chart = figure.querySelector(".chart");
      chart.style.height = `${layout.height}px`;
      Plotly.react(chart, data, layout, PLOT_CONFIG).then(() => { figure.dataset.drawn = "true"; });
    }
    document.getElementById("heterogeneity-measure").textContent = measure ? `${measureName(measure)}, every contrast pooled` : "";
    const rows = contrasts.map((r) => el("tr", {},
      el("td", {}, `${r.a} − ${r.b}`), el("td", { class: "num" }, String(r.studies)), el("td", { class: "num" }, String(r.participants)),
      el("td", { class: "num" }, fmt(r.estimate)), el("td", { class: "num nowrap" }, ci(r.ci_low, r.ci_high)), el("td", { class: "num" }, pvalue(r.p)),
      el("td", { class: "num" }, fmt(r.tau2, 4)), el("td", { class: "num" }, `${fmt(r.i2, 1)}%`),
      el("td", { class: "num" }, `${fmt(r.q, 2)} (${r.q_df})`), el("td", { class: "num" }, pvalue(r.q_p)),
      el("td", { class: "num nowrap" }, ci(r.pi_low, r.pi_high)), el("td", {}, r.left_out_studies.join(", ") || "—")));
    document.getElementById("heterogeneity").replaceChildren(rows.length
      ? table(["Contrast", "k", "n", "Pooled", "95% CI", "p", "τ²", "I²", "Q (df)", "p (Q)", "95% PI", "Left out"], rows)
      : el("p", { class: "empty" }, "Nothing pooled."));
  }

  document.getElementById("forest-measure").addEventListener("change", () => { if (comparison) renderForests(); });
  document.getElementById("forest-contrasts").addEventListener("change", (event) => {
    if (event.target.checked) chosen.add(event.target.value); else chosen.delete(event.target.value);
    renderForests();
  });

  // --- replication report ------------------------------------------------------------------

  const mark = (ok) => el("span", { class: `badge ${ok ? "ok" : "warn"}` }, ok ? "yes" : "no");
  const VERDICT_CLASS = { replicated: "ok", inconclusive: "warn", inconsistent: "status-aborted" };

  function renderReplication(report) {
    const node = document.getElementById("replication");
    const criteria = el("details", { class: "criteria" }, el("summary", {}, "The criteria"),
      el("dl", {}, Object.entries(report.criteria).flatMap(([name, text]) => [el("dt", {}, name.replaceAll("_", " ")), el("dd", {}, text)])));
    if (!report.replications.length) {
      node.replaceChildren(el("p", { class: "empty" }, "No member is declared a replication of another (add a study with “Replication of”)."), criteria);
      return;
    }
    node.replaceChildren(criteria, ...report.replications.map((pair) => {
      const hashes = Object.values(pair.protocol_sha256);
      const same = hashes.length === 2 && hashes[0] === hashes[1];
      const rows = pair.effects.map((e) => el("tr", { "data-verdict": e.verdict },
        el("td", {}, measureName(e.measure)), el("td", { class: "nowrap" }, `${e.a} − ${e.b}`),
        el("td", { class: "num nowrap" }, `${fmt(e.original.estimate)} ${ci(e.original.ci_low, e.original.ci_high)}`, el("span", { class: "muted small" }, ` n=${e.original.n}`)),
        el("td", { class: "num nowrap" }, `${fmt(e.replication.estimate)} ${ci(e.replication.ci_low, e.replication.ci_high)}`, el("span", { class: "muted small" }, ` n=${e.replication.n}`)),
        el("td", { class: "num nowrap" }, ci(e.pi_low, e.pi_high)),
        el("td", {}, mark(e.same_sign)), el("td", {}, mark(e.ci_excludes_zero)), el("td", {}, mark(e.original_in_pi)),
        el("td", {}, el("span", { class: `badge ${VERDICT_CLASS[e.verdict] || ""}` }, e.verdict))));
      const summary = Object.entries(pair.summary).map(([verdict, n]) => el("span", { class: `badge ${VERDICT_CLASS[verdict] || ""}` }, `${n} ${verdict}`));
      return el("article", { class: "replication-pair", "data-testid": `replication-${pair.replication}` },
        el("h3", {}, `${pair.replication} replicates ${pair.original}`),
        el("p", { class: "small" }, summary, " ",
          el("span", { class: "muted" }, same ? "same protocol hash" : `protocol hashes differ: ${hashes.map((h) => h.slice(0, 12)).join(" vs ")}`)),
        el("div", { class: "fragment scroll capped compact" }, rows.length
          ? table(["Measure", "Contrast", "Original (95% CI)", "Replication (95% CI)", "PI for the original", "Same sign", "Replication CI excludes 0", "Original in PI", "Verdict"], rows)
          : el("p", { class: "empty" }, "No effect both studies can estimate.")));
    }));
  }

  // --- predicted scores (simulation studies) ------------------------------------------------

  function renderPredictions(predictions) {
    const label = document.getElementById("predicted-label");
    const node = document.getElementById("predictions");
    if (!predictions || !predictions.rows || !predictions.rows.length) {
      label.textContent = predictions && predictions.label ? predictions.label : "";
      node.replaceChildren(el("p", { class: "empty", "data-testid": "no-predictions" },
        "No simulation study or no dependence model in this benchmark: nothing is predicted."));
      return;
    }
    // Always under the model's label: these scores are predicted, never measured.
    label.textContent = predictions.label;
    const rows = predictions.rows.map((r) => el("tr", {},
      el("td", {}, measureName(r.measure)), el("td", {}, chip(r.condition)), el("td", {}, r.study),
      el("td", { class: "num" }, fmt(r.predicted)), el("td", { class: "num nowrap" }, ci(r.pi_low, r.pi_high)),
      el("td", { class: "num" }, String(r.runs))));
    node.replaceChildren(table(["Measure", "Method", "Simulation study", "Predicted", "95% prediction interval", "Runs"], rows,
      { "data-testid": "predictions-table" }), el("p", { class: "muted small" }, predictions.label));
  }

  async function loadPredictions() {
    try {
      return await api("GET", `${base}/predictions`);
    } catch (error) {
      if (error.status === 404) return null;
      throw error;
    }
  }

  // --- dependence models: skill, the metrics that matter, calibration ------------------------

  const SCHEME_NAMES = { leave_one_study_out: "leave-one-study-out", leave_one_participant_out: "leave-one-participant-out" };
  const artefacts = new Map(); // model id -> its artefact (a fitted model never changes)

  async function loadModels() {
    let rows;
    try {
      rows = await api("GET", `${base}/dependence-models`);
    } catch (error) {
      if (error.status === 404) return [];
      throw error;
    }
    // Newest first: the first row of each measure and name is its newest version.
    const newest = new Map();
    for (const row of rows) if (!newest.has(`${row.measure}/${row.name}`)) newest.set(`${row.measure}/${row.name}`, row);
    const chosen = [...newest.values()];
    await Promise.all(chosen.filter((m) => !artefacts.has(m.id)).map(async (m) => {
      artefacts.set(m.id, await api("GET", `/api/dependence-models/${m.id}`));
    }));
    return chosen.map((m) => ({ row: m, artefact: artefacts.get(m.id) }));
  }

  // The scheme a model's label quotes: leave-one-study-out when it was run.
  const mainScheme = (artefact) => ("leave_one_study_out" in artefact.skill.mixed ? "leave_one_study_out" : "leave_one_participant_out");

  function skillText(skill) {
    return Object.entries(skill).map(([scheme, s]) => `${SCHEME_NAMES[scheme] || scheme}: R² ${fmt(s.r2, 2)}, RMSE ${fmt(s.rmse)}`).join(" · ");
  }

  function renderModels(models) {
    const node = document.getElementById("models");
    const chart = document.getElementById("calibration-chart");
    const caption = document.getElementById("calibration-caption");
    if (!models.length) {
      node.replaceChildren(el("p", { class: "empty", "data-testid": "no-models" },
        "No dependence model fitted for this benchmark yet (POST " + `${base}/dependence-models` + ")."));
      if (window.Plotly) Plotly.purge(chart);
      chart.hidden = true;
      caption.textContent = "";
      return;
    }
    const rows = models.map(({ row, artefact }) => {
      const matters = artefact.coefficients.filter((c) => c.matters).sort((a, b) => a.rank - b.rank);
      return el("tr", { "data-model": row.measure },
        el("td", {}, measureName(row.measure)),
        el("td", {}, el("a", { href: `/api/dependence-models/${row.id}` }, `${row.name} v${row.version}`),
          el("span", { class: "detail muted small" }, ` ${artefact.training.rows} blocks of ${artefact.training.participants} participants in ${artefact.training.studies.join(", ")}`)),
        el("td", { class: "small" }, skillText(artefact.skill.mixed)),
        el("td", { class: "small" }, skillText(artefact.skill.ridge)),
        el("td", { class: "small" }, matters.length
          ? matters.map((c) => `${c.metric} ${fmt(c.estimate)} ${ci(c.ci_low, c.ci_high)}`).join("; ")
          : "none (every CI includes 0)"));
    });
    node.replaceChildren(table(["Factor", "Model", "Mixed model skill (out of sample)", "Ridge skill", "Metrics that matter (per sd, 95% CI)"], rows,
      { "data-testid": "models-table" }));
    // One calibration plot: per factor the mixed model's binned out-of-sample predictions.
    let low = Infinity, high = -Infinity;
    const traces = models.map(({ row, artefact }) => {
      const scheme = mainScheme(artefact);
      const bins = artefact.skill.mixed[scheme].calibration_bins;
      for (const b of bins) { low = Math.min(low, b.predicted, b.observed); high = Math.max(high, b.predicted, b.observed); }
      return {
        type: "scatter", mode: "lines+markers", name: measureName(row.measure),
        x: bins.map((b) => b.predicted), y: bins.map((b) => b.observed),
        text: bins.map((b) => `${measureName(row.measure)}: predicted ${fmt(b.predicted)}, measured ${fmt(b.observed)} (${b.n} blocks, ${SCHEME_NAMES[scheme]})`),
        hoverinfo: "text",
      };
    });
    const pad = 0.05 * (high - low || 1);
    const layout = {
      autosize: true, height: 340, margin: { l: 60, r: 16, t: 8, b: 48 }, legend: { orientation: "h", y: -0.25 },
      xaxis: { title: { text: "predicted (out of sample)", standoff: 4 }, range: [low - pad, high + pad] },
      yaxis: { title: { text: "measured", standoff: 4 }, range: [low - pad, high + pad] },
      shapes: [{ type: "line", x0: low - pad, y0: low - pad, x1: high + pad, y1: high + pad, line: { color: "#9aa4ae", dash: "dot", width: 1 } }],
    };
    chart.hidden = false;
    chart.style.height = `${layout.height}px`;
    caption.textContent = `Calibration of the mixed models (${[...new Set(models.map((m) => SCHEME_NAMES[mainScheme(m.artefact)]))].join(", ")}): ` +
      models.map(({ row, artefact }) => { const s = artefact.skill.mixed[mainScheme(artefact)]; return `${measureName(row.measure)} slope ${fmt(s.calibration_slope, 2)}`; }).join(" · ");
    const figure = chart.closest("figure");
    delete figure.dataset.drawn;
    Plotly.react(chart, traces, layout, PLOT_CONFIG).then(() => { figure.dataset.drawn = "true"; });
  }

  // --- loading -------------------------------------------------------------------------------

  function renderNotes(document_) {
    const notes = [...(document_.notes || []),
      ...(document_.left_out || []).map((l) => `Study ${l.study} is left out: ${l.reason}.`)];
    const node = document.getElementById("notes");
    node.replaceChildren(...notes.map((n) => el("p", {}, n)));
    node.hidden = !notes.length;
  }

  function summary(document_) {
    const participants = document_.members.reduce((sum, m) => sum + (m.participants || 0), 0);
    const parts = [`${document_.members.length} of ${benchmark.members.length} member stud${benchmark.members.length === 1 ? "y" : "ies"} pooled`,
      `${participants} participants`, `${document_.measures.length} measures`, `τ² by ${document_.method}`];
    return `${parts.join(" · ")} · updated ${new Date().toLocaleTimeString()}`;
  }

  const indicator = document.getElementById("live-indicator");
  const liveText = document.getElementById("live-text");
  let live = "connecting…";
  function setBusy(busy) {
    root.dataset.busy = String(busy);
    if (busy) root.setAttribute("aria-busy", "true"); else root.removeAttribute("aria-busy");
    for (const part of root.querySelectorAll("[data-part]")) {
      if (busy) part.dataset.updating = "true"; else delete part.dataset.updating;
    }
    liveText.textContent = busy ? "updating…" : live;
  }

  // One load at a time; changes during a load cause exactly one more.
  let loading = false, again = false;
  async function load() {
    if (loading) { again = true; return; }
    loading = true;
    setBusy(true);
    const params = filters();
    updateDownloads(params);
    const scenario = params.get("scenario");
    try {
      const ticked = new FormData(form).getAll("studies");
      if (benchmark.members.length && !ticked.length) throw new Error("Tick at least one member study to compare.");
      const [document_, report, predictions, models] = await Promise.all([
        api("GET", withQuery(`${base}/comparison`, params)),
        api("GET", `${base}/replication${scenario ? `?scenario=${encodeURIComponent(scenario)}` : ""}`),
        loadPredictions(),
        loadModels(),
      ]);
      comparison = document_;
      document.getElementById("synthetic-banner").hidden = !document_.synthetic;
      document.getElementById("bench-summary").textContent = summary(document_);
      renderNotes(document_);
      renderLeaderboard(document_);
      renderForests();
      renderReplication(report);
      renderPredictions(predictions);
      renderModels(models);
      root.dataset.updates = String(Number(root.dataset.updates) + 1);
    } catch (error) {
      showError(error);
    } finally {
      loading = false;
      setBusy(false);
      if (again) { again = false; load(); }
    }
  }

  // --- live: the member studies' event streams -----------------------------------------------

  let streams = [];
  let open = new Set();
  const soon = hcbenchLive.debounced(load, 400);
  function showLive() {
    const watched = streams.length, members = benchmark.members.length;
    indicator.classList.toggle("on", watched > 0 && open.size === watched);
    live = !members ? "no member study"
      : open.size < watched ? "reconnecting…"
      : watched < members ? `live for ${watched} of ${members} studies (the others every minute)`
      : "live";
    if (root.dataset.busy !== "true") liveText.textContent = live;
  }
  function listen() {
    for (const stream of streams) stream.close();
    open = new Set();
    streams = benchmark.members.slice(0, MAX_STREAMS).map((m) => {
      const stream = hcbenchLive.listen(`/api/studies/${m.study}/events`, (type) => { if (CHANGES.has(type)) soon(); },
        (isOpen) => { if (isOpen) open.add(m.study); else open.delete(m.study); showLive(); });
      return stream;
    }).filter(Boolean);
    showLive();
  }
  function membersChanged() {
    renderMembers();
    listen();
    load();
  }
  setInterval(() => {
    if (document.visibilityState !== "visible") return;
    const unwatched = benchmark.members.length > streams.length;
    const down = streams.some((s) => s.readyState !== EventSource.OPEN);
    if (unwatched || down) load();
  }, POLL_MS);

  form.addEventListener("change", (event) => { if (event.target.name) load(); });
  form.addEventListener("submit", (event) => { event.preventDefault(); load(); });
  renderMembers();
  listen();
  load();
})();
