// Live updates for the study pages: one server-sent-events stream per study, and regions of a
// server-rendered page swapped in place when something happened. The console has its own,
// richer listener (console.js); this is the shared, small one.
"use strict";

const hcbenchLive = (() => {
  // Every typed event the study stream carries, except the 20 Hz telemetry the map draws.
  const STUDY_EVENT_TYPES = [
    "snapshot", "participant.enrolled", "participant.withdrawn", "participant.visit_planned",
    "session.started", "session.aborted", "session.block_overridden",
    "session.tablet_paired", "session.tablet_unpaired", "session.tablet_progress",
    "session.questionnaire_submitted", "trial.planned", "trial.running", "trial.completed",
    "trial.aborted", "trial.corrected", "robot.summary", "robot.status",
  ];

  // Calls onEvent(type, data) for each event; EventSource reconnects by itself and resumes
  // with Last-Event-ID, and `status(open)` tells the page whether it is live.
  function listen(url, onEvent, status = () => {}) {
    if (!window.EventSource) return null;
    const stream = new EventSource(url);
    stream.onopen = () => status(true);
    stream.onerror = () => status(stream.readyState === EventSource.OPEN);
    for (const type of STUDY_EVENT_TYPES) {
      stream.addEventListener(type, (event) => {
        let data = null;
        try { data = JSON.parse(event.data); } catch (_) { /* keep null */ }
        onEvent(type, data);
      });
    }
    return stream;
  }

  // Runs fn at most once per `wait` ms, trailing: a burst of events costs one refresh.
  function debounced(fn, wait) {
    let timer = null;
    return () => {
      clearTimeout(timer);
      timer = setTimeout(fn, wait);
    };
  }

  // Re-fetches this page and replaces every [data-live-region] with its fresh version, except
  // a region holding the element being typed in.
  async function refreshRegions() {
    const response = await fetch(location.href, { credentials: "same-origin", headers: { Accept: "text/html" } });
    if (!response.ok) return;
    const fresh = new DOMParser().parseFromString(await response.text(), "text/html");
    for (const region of document.querySelectorAll("[data-live-region]")) {
      if (region.contains(document.activeElement) && document.activeElement !== document.body) continue;
      const replacement = fresh.querySelector(`[data-live-region="${region.dataset.liveRegion}"]`);
      if (replacement && replacement.innerHTML !== region.innerHTML) region.innerHTML = replacement.innerHTML;
    }
    document.dispatchEvent(new CustomEvent("hcbench:regions-refreshed"));
  }

  return { STUDY_EVENT_TYPES, listen, debounced, refreshRegions };
})();
