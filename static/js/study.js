// The study page: enrol, plan visits, withdraw, robot baselines. Every action calls the API.
"use strict";

(() => {
  const slug = document.currentScript.dataset.slug;
  const base = `/api/studies/${slug}`;
  const { api, showError } = hcbench;

  async function act(promise, then) {
    try {
      const result = await promise;
      if (then) then(result); else location.reload();
    } catch (error) {
      showError(error);
    }
  }

  const form = document.getElementById("enrol-form");
  if (form) {
    form.addEventListener("submit", (event) => {
      event.preventDefault();
      const data = new FormData(form);
      const body = { consent_given: data.get("consent_given") === "on" };
      for (const key of ["age", "robot_experience"]) if (data.get(key)) body[key] = Number(data.get(key));
      for (const key of ["gender", "gender_self_description"]) if (data.get(key)) body[key] = data.get(key);
      act(api("POST", `${base}/participants`, body));
    });
  }

  // Starting a run while its robot is offline needs a yes: the start command will not reach it.
  // (With the bus switched off, HCBENCH_ZENOH_ENABLED=false, no robot ever connects: no question.)
  async function startRun(trialId, robotId) {
    if (robotId) {
      let online = true;  // status unknown (a request failed): start as asked
      try {
        const health = await (await fetch("/healthz", { headers: { Accept: "application/json" } })).json();
        if ((health.bus || {}).state !== "disabled") {
          const robot = (await api("GET", `/api/robots?robot=${encodeURIComponent(robotId)}`))
            .find((r) => r.robot_id === robotId);
          online = Boolean(robot && robot.online);
        }
      } catch (_error) { /* keep online = true */ }
      if (!online && !confirm(`${robotId} is offline. If you start now, the run is marked running `
          + `from now, but the start command cannot reach ${robotId}: it picks the run up from `
          + "its assignment when it connects. Start anyway?")) return;
    }
    act(api("POST", `${base}/trials/${trialId}/start`));
  }

  document.addEventListener("click", (event) => {
    const target = event.target.closest("button");
    if (!target) return;
    const d = target.dataset;
    if (d.plan) {
      act(api("POST", `${base}/participants/${d.plan}/sessions`), (state) => {
        location.href = `/studies/${slug}/sessions/${state.id}`;
      });
    } else if (d.withdraw) {
      const reason = prompt(`Why does ${d.withdraw} withdraw? (kept in the record)`);
      if (reason) act(api("POST", `${base}/participants/${d.withdraw}/withdraw`, { reason }));
    } else if (d.baseline) {
      const [condition, scenario] = d.baseline.split("|");
      act(api("POST", `${base}/robot-baselines`, { condition, scenario }));
    } else if (d.trialStart) {
      startRun(d.trialStart, d.robot);
    } else if (d.trialStop) {
      act(api("POST", `${base}/trials/${d.trialStop}/stop`));
    } else if (d.invalidate) {
      const reason = prompt("Why is this run invalid?");
      if (reason) act(api("PATCH", `${base}/trials/${d.invalidate}`, { valid: false, invalid_reason: reason }));
    }
  });

  // Live: enrolments, visits, trials and robot summaries made anywhere (another laptop, another
  // app instance) refresh the counts, the balance, the participants and the robots in place.
  const refresh = hcbenchLive.debounced(() => hcbenchLive.refreshRegions().catch(() => {}), 400);
  hcbenchLive.listen(`${base}/events`, (type) => { if (type !== "snapshot") refresh(); });
  // A robot goes offline by falling silent, which sends no event: look again now and then.
  setInterval(() => { if (document.visibilityState === "visible") refresh(); }, 15000);
})();
