// The participant's tablet. Never lose an answer:
// - every tap is kept in localStorage at once and saved as a server draft (debounced);
// - a submission is put in an outbox in localStorage before it is sent, and re-sent until the
//   server acknowledges it; its client_id makes a retry or a double tap store one response;
// - the questionnaire appears by itself (server-sent events, polling when they fail);
// - an unpaired tablet says so at once and keeps what it has not delivered: each kept answer
//   carries the visit it belongs to, and goes only to a tablet paired to that same visit
//   again (never to another visit). It tells the server what it keeps, for the console.
"use strict";

(() => {
  const { api, el } = hcbench;
  const $ = (id) => document.getElementById(id);
  const OUTBOX = "hcbench.tablet.outbox";     // [{session_id, ...submission}] not acknowledged
  const DRAFTS = "hcbench.tablet.drafts";     // {client_id: answers in progress, with session_id}
  const LEGACY_DRAFT = "hcbench.tablet.draft";
  const VISIT = "hcbench.tablet.visit";       // the visit this tablet was last paired to
  const REPORTED = "hcbench.tablet.reported"; // what the server was last told this tablet keeps
  const REFUSED = "hcbench.tablet.refused";

  const TEXT = {
    en: {
      pair_title: "Connect this tablet", pair_help: "Enter the code shown on the experimenter's screen.",
      pair_button: "Connect", waiting_title: "Thank you",
      waiting_help: "Please carry on with the task. The next questions will appear here by themselves.",
      thanks_title: "Thank you, your answers are saved.", finished_title: "All done. Thank you for taking part!",
      finished_help: "Please hand the tablet back to the experimenter.", submit: "Submit",
      progress: (n, total) => `${n} of ${total} answered`,
      missing: (n) => n === 1 ? "1 word left to answer" : `${n} words left to answer`,
      all_answered: "All answered. Thank you!",
      offline: "No connection. Your answers are safe on this tablet and will be sent automatically.",
      queued: "They will be sent as soon as the connection is back; nothing else to do.",
      sending: "Sending your answers…",
      problem: "Something needs the experimenter's attention: please call them.",
      not_saved_title: "Your answers were not saved.",
      unpaired_title: "This tablet was unpaired; ask the experimenter.",
      unpaired_help: "The experimenter can pair it again with a new code from the console.",
      kept: (what) => `Your answers are kept on this tablet (${what}). They will be sent when the experimenter pairs it to this visit again.`,
      kept_other: (what) => `This tablet also keeps answers of another visit (${what}). They will be sent only when it is paired to that visit again: please tell the experimenter.`,
      n_submitted: (n) => n === 1 ? "1 finished questionnaire" : `${n} finished questionnaires`,
      n_answers: (n) => n === 1 ? "1 answer in progress" : `${n} answers in progress`,
    },
    fr: {
      pair_title: "Connecter cette tablette", pair_help: "Saisissez le code affiché sur l'écran de l'expérimentateur.",
      pair_button: "Connecter", waiting_title: "Merci",
      waiting_help: "Poursuivez la tâche. Les prochaines questions apparaîtront ici d'elles-mêmes.",
      thanks_title: "Merci, vos réponses sont enregistrées.", finished_title: "C'est terminé. Merci de votre participation !",
      finished_help: "Veuillez rendre la tablette à l'expérimentateur.", submit: "Envoyer",
      progress: (n, total) => `${n} sur ${total} répondus`,
      missing: (n) => n === 1 ? "Encore 1 mot" : `Encore ${n} mots`,
      all_answered: "Tout est répondu. Merci !",
      offline: "Pas de connexion. Vos réponses sont conservées sur cette tablette et seront envoyées automatiquement.",
      queued: "Elles seront envoyées dès le retour de la connexion ; vous n'avez rien à faire.",
      sending: "Envoi de vos réponses…",
      problem: "Un problème demande l'aide de l'expérimentateur : appelez-le.",
      not_saved_title: "Vos réponses n'ont pas été enregistrées.",
      unpaired_title: "Cette tablette a été déconnectée ; adressez-vous à l'expérimentateur.",
      unpaired_help: "L'expérimentateur peut la reconnecter avec un nouveau code affiché sur son écran.",
      kept: (what) => `Vos réponses sont conservées sur cette tablette (${what}). Elles seront envoyées quand l'expérimentateur la reconnectera à cette visite.`,
      kept_other: (what) => `Cette tablette conserve aussi des réponses d'une autre visite (${what}). Elles ne seront envoyées qu'une fois la tablette reconnectée à cette visite : prévenez l'expérimentateur.`,
      n_submitted: (n) => n === 1 ? "1 questionnaire terminé" : `${n} questionnaires terminés`,
      n_answers: (n) => n === 1 ? "1 réponse en cours" : `${n} réponses en cours`,
    },
  };
  let language = "en";
  const t = (key, ...args) => {
    const value = (TEXT[language] || TEXT.en)[key] ?? TEXT.en[key];
    return typeof value === "function" ? value(...args) : value;
  };

  let current = null;      // the questionnaire on screen: {block_id, instrument, client_id, ...}
  let answers = {};
  let times = {};
  let lastTapAt = 0;
  let taps = 0;            // counts taps, so a draft save knows whether newer taps followed it
  let draftTimer = null;
  let events = null;
  let pollTimer = null;
  let flushing = false;
  let thanksUntil = 0;
  let refusal = null;      // why the server refused the last submission: shown until the next questionnaire
  let unpaired = false;    // the server said this tablet's token no longer opens its visit

  const load = (key, fallback) => {
    try { return JSON.parse(localStorage.getItem(key)) ?? fallback; } catch { return fallback; }
  };
  const store = (key, value) => localStorage.setItem(key, JSON.stringify(value));
  const visitId = () => load(VISIT, null);

  // A draft kept by an older version of this page: one slot, no visit. Keep it by client id.
  (() => {
    const legacy = load(LEGACY_DRAFT, null);
    if (legacy && legacy.client_id) {
      store(DRAFTS, { ...load(DRAFTS, {}), [legacy.client_id]: { ...legacy, session_id: null, dirty: true } });
    }
    localStorage.removeItem(LEGACY_DRAFT);
  })();

  function show(name) {
    for (const screen of document.querySelectorAll(".screen")) screen.hidden = screen.id !== `screen-${name}`;
  }

  function translatePage() {
    document.documentElement.lang = language;
    for (const node of document.querySelectorAll("[data-i18n]")) node.textContent = t(node.dataset.i18n);
  }

  function setOffline(offline) {
    const banner = $("offline");
    banner.hidden = !offline;
    banner.textContent = t("offline");
  }

  // --- what this tablet keeps -------------------------------------------------------------

  // A submission or a draft goes to the server only while paired to the visit it belongs to.
  // (An entry from an older page has no visit: the server refuses a block of another visit.)
  const ofThisVisit = (entry) => entry.session_id === null || entry.session_id === undefined || entry.session_id === visitId();

  // What is kept here and will not be sent now: everything once unpaired, else what belongs
  // to another visit. A visit of -1 is an old entry the server said is not this visit's.
  function heldItems() {
    const items = [];
    for (const entry of load(OUTBOX, [])) {
      if (!unpaired && ofThisVisit(entry)) continue;
      items.push({ kind: "submission", session_id: entry.session_id, block_id: entry.block_id,
                   instrument: entry.instrument, client_id: entry.client_id,
                   answered: entry.answers.length, total: entry.answers.length });
    }
    for (const draft of Object.values(load(DRAFTS, {}))) {
      const answered = Object.keys(draft.answers || {}).length;
      if (!draft.session_id || !draft.dirty || !answered || (!unpaired && ofThisVisit(draft))) continue;
      items.push({ kind: "draft", session_id: draft.session_id, block_id: draft.block_id,
                   instrument: draft.instrument, client_id: draft.client_id,
                   answered, total: draft.total || answered });
    }
    return items;
  }

  function describe(items) {
    const submitted = items.filter((i) => i.kind === "submission").length;
    const inProgress = items.filter((i) => i.kind === "draft").reduce((n, i) => n + i.answered, 0);
    return [submitted ? t("n_submitted", submitted) : null, inProgress ? t("n_answers", inProgress) : null]
      .filter(Boolean).join(", ");
  }

  // Tell the server what is kept here (only when that changed), so the console can show it.
  async function reportHeld() {
    const items = heldItems().filter((item) => item.session_id > 0);  // the server names visits
    const report = JSON.stringify(items);
    if (report === localStorage.getItem(REPORTED) || (!items.length && localStorage.getItem(REPORTED) === null)) return;
    try {
      await api("PUT", "/api/tablet/held", { items });
      localStorage.setItem(REPORTED, report);
    } catch (_error) {
      // Not paired at all, or no network: the next change or pairing says it again.
    }
  }

  // On every screen but the pairing one: answers of another visit, kept and not sent here.
  function showHeldNote() {
    const others = unpaired ? [] : heldItems();
    const note = $("held-note");
    note.hidden = !others.length;
    note.textContent = others.length ? t("kept_other", describe(others)) : "";
  }

  // --- the questionnaire -----------------------------------------------------------------

  function key(q) { return `${q.block_id}:${q.instrument.id}/${q.instrument.version}`; }

  function renderQuestionnaire(q) {
    const instrument = q.instrument;
    language = instrument.language;
    translatePage();
    $("q-prompt").textContent = instrument.prompt;
    const { min, max, anchors } = instrument.scale;
    const n = max - min + 1;
    const anchorText = Object.fromEntries(anchors.map((a) => [a.value, a.label]));
    const list = instrument.items.map((item) => {
      const choices = [];
      for (let value = min; value <= max; value++) {
        choices.push(el("button", {
          type: "button", class: "choice", role: "radio", "aria-checked": "false",
          "aria-label": `${item.text || item.left + " – " + item.right}: ${value}`,
          "data-item": item.id, "data-value": value, text: String(value),
        }));
      }
      const group = el("div", { class: "choices", role: "radiogroup", style: `--n: ${n}` }, choices);
      let body;
      if (instrument.kind === "semantic_differential") {
        body = el("div", { class: "differential" },
          el("span", { class: "pole left", text: item.left }), group,
          el("span", { class: "pole right", text: item.right }));
      } else {
        const labels = [];
        for (let value = min; value <= max; value++) labels.push(el("span", { text: anchorText[value] || "" }));
        body = el("div", {}, group, el("div", { class: "anchors", style: `--n: ${n}` }, labels));
      }
      return el("li", { class: "item", "data-item": item.id },
        item.prompt ? el("p", { class: "item-prompt", text: item.prompt }) : null,
        item.text ? el("p", { class: "word", text: item.text }) : null,
        body);
    });
    $("q-items").replaceChildren(...list);
    show("questionnaire");
    window.scrollTo(0, 0);
    refreshAnswers();
  }

  function refreshAnswers() {
    for (const button of document.querySelectorAll(".choice")) {
      const chosen = answers[button.dataset.item] === Number(button.dataset.value);
      button.setAttribute("aria-checked", chosen ? "true" : "false");
    }
    for (const item of document.querySelectorAll(".item")) {
      item.classList.toggle("answered", item.dataset.item in answers);
    }
    const total = current.instrument.items.length;
    const done = current.instrument.items.filter((i) => i.id in answers).length;
    $("q-progress-fill").style.width = `${(100 * done) / total}%`;
    $("q-progress-bar").setAttribute("aria-valuemax", total);
    $("q-progress-bar").setAttribute("aria-valuenow", done);
    $("q-progress-text").textContent = t("progress", done, total);
    $("q-missing").textContent = done === total ? t("all_answered") : t("missing", total - done);
    $("q-submit").disabled = done !== total;
  }

  function startQuestionnaire(q) {
    refusal = null;  // the experimenter was called; the participant goes on with the next one
    // The client id is the questionnaire's own: a kept draft with it is this very one.
    const saved = load(DRAFTS, {})[q.client_id];
    current = q;
    answers = { ...q.draft.answers };
    times = { ...q.draft.item_times_ms };
    let startedAt = Date.now();
    let newer = false;
    if (saved) {
      newer = saved.dirty || Object.entries(saved.answers || {}).some(([item, value]) => answers[item] !== value);
      Object.assign(answers, saved.answers);  // this tablet's taps are the newest
      Object.assign(times, saved.times);
      startedAt = saved.startedAt || startedAt;
    }
    current.startedAt = startedAt;
    lastTapAt = Date.now();
    renderQuestionnaire(q);
    keepDraftLocally(newer);
    if (newer) saveDraft();  // answers kept while unpaired or offline: the server gets them now
  }

  function keepDraftLocally(dirty = true) {
    const drafts = load(DRAFTS, {});
    drafts[current.client_id] = {
      session_id: visitId(), key: key(current), client_id: current.client_id,
      block_id: current.block_id, instrument: current.instrument.id, version: current.instrument.version,
      total: current.instrument.items.length, answers, times, startedAt: current.startedAt, dirty,
    };
    store(DRAFTS, drafts);
  }

  function markDraftSaved(clientId) {
    const drafts = load(DRAFTS, {});
    if (drafts[clientId]) { drafts[clientId].dirty = false; store(DRAFTS, drafts); }
  }

  function forgetDraft(clientId) {
    const drafts = load(DRAFTS, {});
    delete drafts[clientId];
    store(DRAFTS, drafts);
  }

  function tap(item, value) {
    const now = Date.now();
    answers[item] = value;
    times[item] = now - lastTapAt;  // time since the previous answer (or since the page showed)
    lastTapAt = now;
    taps += 1;
    keepDraftLocally();
    refreshAnswers();
    clearTimeout(draftTimer);
    draftTimer = setTimeout(saveDraft, 300);
  }

  async function saveDraft() {
    if (!current || unpaired) return;
    const q = current;
    const tapsSent = taps;
    try {
      await api("PUT", `/api/tablet/drafts/${q.block_id}/${q.instrument.id}`,
        { client_id: q.client_id, answers, item_times_ms: times });
      setOffline(false);
      if (tapsSent === taps) markDraftSaved(q.client_id);
    } catch (error) {
      if (error.status === undefined) setOffline(true);  // network: the local copy is kept
      else if (error.status === 401) showUnpaired();
    }
  }

  $("q-items").addEventListener("click", (event) => {
    const button = event.target.closest(".choice");
    if (button) tap(button.dataset.item, Number(button.dataset.value));
  });

  $("q-submit").addEventListener("click", () => {
    if (!current || $("q-submit").disabled) return;
    $("q-submit").disabled = true;  // a double tap sends one submission (and client_id dedups)
    clearTimeout(draftTimer);
    const q = current;
    const submission = {
      session_id: visitId(),  // kept beside the submission, never sent: it is not the server's
      client_id: q.client_id,
      block_id: q.block_id,
      instrument: q.instrument.id,
      version: q.instrument.version,
      language: q.instrument.language,
      item_order_seed: q.item_order_seed,
      answers: q.instrument.items.map((i) => ({ item: i.id, value: answers[i.id], time_ms: times[i.id] ?? null })),
      total_time_s: (Date.now() - q.startedAt) / 1000,
    };
    const outbox = load(OUTBOX, []).filter((s) => s.client_id !== submission.client_id);
    outbox.push(submission);
    store(OUTBOX, outbox);   // safe on the tablet before anything goes on the network
    forgetDraft(q.client_id);
    current = null;
    thanksUntil = Date.now() + 4000;
    refusal = null;
    showThanks(t("sending"));
    flushOutbox();
  });

  // The thanks screen after Submit, or (refusal) the same screen saying nothing was saved.
  function showThanks(detail) {
    translatePage();
    document.querySelector("#screen-thanks .check").hidden = false;
    $("thanks-detail").removeAttribute("role");
    $("thanks-detail").textContent = detail;
    show("thanks");
  }

  function showRefusal(message) {
    refusal = message;
    translatePage();
    const screen = $("screen-thanks");
    screen.querySelector("h1").textContent = t("not_saved_title");
    screen.querySelector(".check").hidden = true;
    $("thanks-detail").textContent = `${t("problem")} ${message}`;
    $("thanks-detail").setAttribute("role", "alert");
    show("thanks");
  }

  // --- sending, with retries ------------------------------------------------------------

  let retryDelay = 1000;
  let retryTimer = null;
  async function flushOutbox() {
    if (flushing || unpaired) return;
    flushing = true;
    clearTimeout(retryTimer);
    try {
      let pending = load(OUTBOX, []).filter(ofThisVisit);
      while (pending.length) {
        const { session_id: _visit, ...submission } = pending[0];
        try {
          await api("POST", "/api/tablet/responses", submission);
        } catch (error) {
          if (error.status === 401) {
            showUnpaired();  // kept: it goes when this tablet is paired to its visit again
            return;
          }
          if (error.status === undefined || error.status >= 500) {
            setOffline(error.status === undefined);
            $("thanks-detail").textContent = t("queued");
            retryTimer = setTimeout(flushOutbox, retryDelay);
            retryDelay = Math.min(retryDelay * 2, 15000);
            return;
          }
          if (error.status === 403) {
            // A block of another visit (an entry from an older page): keep it for its visit.
            const outbox = load(OUTBOX, []);
            const entry = outbox.find((s) => s.client_id === submission.client_id);
            if (entry) entry.session_id = -1;  // not this visit's; shown as kept, never sent here
            store(OUTBOX, outbox);
            pending = load(OUTBOX, []).filter(ofThisVisit);
            continue;
          }
          // Refused (409: this questionnaire was stored with other answers, or is not due;
          // 422: invalid): these answers are NOT stored, and sending them again would be
          // refused the same way. Keep them for the experimenter, say so, never "saved".
          store(REFUSED, [...load(REFUSED, []), { submission, status: error.status, error: error.message }]);
          store(OUTBOX, load(OUTBOX, []).filter((s) => s.client_id !== submission.client_id));
          pending = load(OUTBOX, []).filter(ofThisVisit);
          retryDelay = 1000;
          setOffline(false);
          showRefusal(error.message);
          continue;
        }
        store(OUTBOX, load(OUTBOX, []).filter((s) => s.client_id !== submission.client_id));
        pending = load(OUTBOX, []).filter(ofThisVisit);
        retryDelay = 1000;
        setOffline(false);
        if (refusal === null) $("thanks-detail").textContent = "";
      }
    } finally {
      flushing = false;
    }
    reportHeld();
    refresh();
  }

  // --- state from the server ------------------------------------------------------------

  // Same visit: drafts of questionnaires it no longer asks for are done with (answered
  // elsewhere, or overridden). Drafts of other visits stay, for their visit.
  function forgetClosedDrafts(state) {
    const open = state.state === "questionnaire" ? state.questionnaire.client_id : null;
    const drafts = load(DRAFTS, {});
    for (const [clientId, draft] of Object.entries(drafts)) {
      if (clientId === open) continue;
      if (draft.session_id === state.session_id || draft.session_id === null) delete drafts[clientId];
    }
    store(DRAFTS, drafts);
  }

  function apply(state) {
    if (state.state === "unpaired") { showUnpaired(); return; }
    unpaired = false;
    store(VISIT, state.session_id);
    forgetClosedDrafts(state);
    showHeldNote();
    reportHeld();
    const outbox = load(OUTBOX, []).filter(ofThisVisit);
    if (outbox.length) flushOutbox();
    if (state.state === "questionnaire") {
      const q = state.questionnaire;
      const queued = outbox.some((s) => s.block_id === q.block_id && s.instrument === q.instrument.id);
      if (queued) return;  // already answered here, on its way to the server
      if (!current || key(current) !== key(q)) startQuestionnaire(q);
      return;
    }
    current = null;
    if (refusal !== null) { showRefusal(refusal); return; }  // stays until the next questionnaire
    if (state.state === "finished" && !outbox.length) {
      translatePage();
      show("finished");
      return;
    }
    const wait = thanksUntil - Date.now();
    if (wait > 0) {
      setTimeout(refresh, wait + 50);
      return;
    }
    translatePage();
    show("waiting");
  }

  async function refresh() {
    try {
      const state = await api("GET", "/api/tablet/state");
      setOffline(false);
      apply(state);
      return true;
    } catch (error) {
      if (error.status === 401) {
        if (visitId() !== null) showUnpaired();  // it was paired: its token was revoked
        else showPairing(error.message);
        return false;
      }
      if (error.status === undefined) setOffline(true);
      return false;
    }
  }

  function listen() {
    if (events) events.close();
    events = new EventSource("/api/tablet/events");
    events.addEventListener("state", (event) => {
      setOffline(false);
      apply(JSON.parse(event.data));
    });
    events.onerror = () => {
      // EventSource reconnects by itself; poll meanwhile so nothing waits on it.
      if (!pollTimer) pollTimer = setInterval(() => {
        if (unpaired || (events && events.readyState === EventSource.OPEN)) { clearInterval(pollTimer); pollTimer = null; return; }
        refresh();
        if (load(OUTBOX, []).length) flushOutbox();
      }, 2000);
    };
  }

  // --- pairing ----------------------------------------------------------------------------

  function showPairing(message) {
    if (events) { events.close(); events = null; }
    translatePage();
    $("pair-title").textContent = t(unpaired ? "unpaired_title" : "pair_title");
    $("pair-help").textContent = t(unpaired ? "unpaired_help" : "pair_help");
    const kept = unpaired ? heldItems() : [];
    $("pair-kept").hidden = !kept.length;
    $("pair-kept").textContent = kept.length ? t("kept", describe(kept)) : "";
    $("held-note").hidden = true;
    show("pair");
    const error = $("pair-error");
    error.hidden = !message;
    error.textContent = message || "";
  }

  // The token no longer opens the visit: say so plainly, keep everything, wait for a new code.
  function showUnpaired() {
    unpaired = true;
    clearTimeout(draftTimer);
    clearTimeout(retryTimer);
    current = null;
    $("pair-code").value = "";  // the old code is spent: the experimenter shows a new one
    showPairing("");
    reportHeld();
  }

  async function pair(code) {
    try {
      await api("POST", "/api/tablet/pair", { code });
      history.replaceState(null, "", "/tablet");
      unpaired = false;
      localStorage.removeItem(REPORTED);  // a new device token: say again what is kept
      await start();
    } catch (error) {
      showPairing(error.status === undefined ? t("offline") : error.message);
    }
  }

  $("pair-form").addEventListener("submit", (event) => {
    event.preventDefault();
    pair($("pair-code").value.trim());
  });

  async function start() {
    if (await refresh()) listen();
  }

  // On load the page already says whether this tablet is paired: an unpaired one shows the
  // pairing form without a request that can only answer 401.
  function startFromPage() {
    if (document.body.dataset.paired !== "false") { start(); return; }
    if (visitId() !== null) showUnpaired();  // it was paired: its token was revoked
    else showPairing();
  }

  window.addEventListener("online", () => { setOffline(false); flushOutbox(); refresh(); });
  window.addEventListener("offline", () => setOffline(true));
  // A request now and then keeps the console's "last seen" true while the stream is quiet.
  setInterval(() => { if (!unpaired && events && events.readyState === EventSource.OPEN) refresh(); }, 20000);

  const code = document.body.dataset.code;
  if (code) { $("pair-code").value = code; pair(code); } else { startFromPage(); }
})();
