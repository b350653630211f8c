// The experimenter's session console: one obvious next action, the plan, markers and notes.
// State comes from GET /api/studies/{slug}/sessions/{id}; every button calls the REST API.
"use strict";

(() => {
  const root = document.getElementById("console");
  const slug = root.dataset.slug;
  const sessionId = root.dataset.session;
  const readonly = root.dataset.readonly === "true";
  const conditionStyles = JSON.parse(root.dataset.conditionStyles || "{}");
  const room = JSON.parse(root.dataset.room || "{}");
  const robotId = root.dataset.robotId;
  const map = RoomMap.create(document.getElementById("room-map"), room);
  const base = `/api/studies/${slug}`;
  const { api, showError, el, formatDuration } = hcbench;
  const $ = (id) => document.getElementById(id);

  let state = null;
  let clockOffsetMs = 0;
  let busy = false;

  const STATUS_LABEL = {
    planned: "planned", running: "running", completed: "done", aborted: "aborted",
    awaiting_questionnaire: "questionnaire due", in_progress: "in progress",
  };

  function trialLabel(trial) {
    const what = trial.kind === "human_baseline" ? "Human alone" : trial.condition.code;
    return `${what} · ${trial.scenario}${trial.repeat_of_id ? " (repeat)" : ""}`;
  }

  function allTrials() {
    return [...state.baselines, ...state.blocks.flatMap((b) => b.trials)];
  }

  function findTrial(id) {
    return allTrials().find((t) => t.id === id);
  }

  function renderPlan() {
    const plan = $("plan");
    const currentId = state.next_action.trial_id;
    const rows = [];
    const trialRow = (trial) => el("li", {
      class: `trial status-${trial.status}${trial.id === currentId ? " current" : ""}`,
      "data-trial": trial.id,
    },
      el("span", { class: "trial-name", text: trialLabel(trial) }),
      el("span", { class: `badge status-${trial.status}`, text: STATUS_LABEL[trial.status] || trial.status }),
      trial.human_time_s !== null ? el("span", { class: "muted", "data-time": trial.id,
        text: `${trial.human_time_s.toFixed(1)} s${trial.human_time_corrected ? " (entered by hand)" : ""}` }) : null,
      // The participant's time of a finished trial can be typed in (a stopwatch), audited.
      !readonly && trial.status === "completed" && trial.kind !== "robot_baseline"
        ? el("button", { type: "button", class: "small", "data-correct-time": trial.id,
                         text: trial.human_time_s === null ? "Enter time" : "Correct time" }) : null,
      trial.abort_reason ? el("span", { class: "muted small", text: `aborted: ${trial.abort_reason}` }) : null,
      // A recorded run (rosbag2) of a robot trial that has started becomes its summary.
      !readonly && trial.robot_id && trial.status !== "planned"
        ? el("label", { class: "button small upload-bag",
                        title: "A zip of the bag directory ros2 bag record wrote, or its .mcap file" },
            "Upload ROS bag",
            el("input", { type: "file", accept: ".zip,.mcap", "data-rosbag": trial.id, hidden: true })) : null,
      trial.markers.length ? el("span", { class: "muted small", text: `${trial.markers.length} marker(s)` }) : null,
    );
    rows.push(el("li", { class: "group" }, el("strong", { text: "Human-alone baselines" })));
    state.baselines.forEach((t) => rows.push(trialRow(t)));
    for (const block of state.blocks) {
      const q = { due: "questionnaire due", submitted: "questionnaire submitted",
                  overridden: `overridden: ${block.override_reason}`, not_due: "questionnaire after the trials",
                  none: "" }[block.questionnaire];
      rows.push(el("li", { class: `group block status-${block.status}`, "data-block": block.id },
        el("strong", { text: `Block ${block.block_index + 1}: ` }),
        el("span", { class: "chip small", text: block.condition.code, title: block.condition.label,
                     style: conditionStyles[block.condition.code] }),
        el("span", { class: "muted small", text: ` ${q}` })));
      block.trials.forEach((t) => rows.push(trialRow(t)));
    }
    plan.replaceChildren(...rows);
  }

  function renderNext() {
    const next = state.next_action;
    $("next-label").textContent = next.label;
    $("session-status").textContent = STATUS_LABEL[state.status] || state.status;
    $("session-status").className = `badge status-${state.status}`;
    $("sequence").textContent = `Condition order: ${state.sequence.join(" → ")}`;
    $("protocol-hash").textContent = state.protocol_sha256 ? state.protocol_sha256.slice(0, 16) + "…" : "not frozen yet";
    const primary = $("primary-action");
    const abort = $("abort-action");
    primary.hidden = readonly || !["start_session", "start_trial", "stop_trial"].includes(next.kind);
    primary.textContent = { start_session: "Start visit", start_trial: "Start trial", stop_trial: "Stop trial" }[next.kind] || "";
    primary.dataset.kind = next.kind;
    abort.hidden = readonly || next.kind !== "stop_trial";
    if (next.kind !== "stop_trial") $("abort-form").hidden = true;
    const running = next.kind === "stop_trial" ? findTrial(next.trial_id) : null;
    $("timer").hidden = !running;
    $("markers").hidden = readonly || !running;
    if (running) {
      $("marker-list").replaceChildren(...running.markers.map((m) =>
        el("li", { text: `${m.kind}${m.note ? ": " + m.note : ""} (${new Date(m.at).toLocaleTimeString()})` })));
    }
    const waiting = next.kind === "await_questionnaire" ? state.blocks.find((b) => b.id === next.block_id) : null;
    $("questionnaire").hidden = !waiting;
    $("override-form").hidden = readonly;
    $("paper-entry").hidden = readonly || !waiting;
    if (waiting) $("paper-entry").href = `/studies/${slug}/sessions/${sessionId}/paper?block=${waiting.id}`;
    if (waiting) $("questionnaire-text").textContent =
      `The participant answers the questionnaire for block ${waiting.block_index + 1} on the tablet. The next block starts once it is submitted.`;
    const notes = $("session-notes");  // the editor; a viewer's page has the text only
    if (notes && document.activeElement !== notes) notes.value = state.notes;
    if ($("session-notes-text")) $("session-notes-text").textContent = state.notes || "No notes yet.";
    $("abort-session").hidden = readonly || ["completed", "aborted"].includes(state.status);
  }

  function renderTablet() {
    const tablet = state.tablet;
    if (!tablet) return;
    // The server says what the tablet shows (it knows the visit, the draft and the devices).
    let text = tablet.summary || (tablet.paired ? "Paired" : "No tablet paired.");
    if (tablet.paired) {
      const seen = tablet.last_seen_at ? new Date(tablet.last_seen_at).toLocaleTimeString() : "never";
      text += ` · ${tablet.devices} tablet(s), last seen ${seen}`;
    }
    $("tablet-status").textContent = text;
    const held = tablet.held || [];
    $("tablet-held").replaceChildren(...held.map((h) =>
      el("li", { text: `${h.text} (reported ${new Date(h.reported_at).toLocaleTimeString()})` })));
    $("tablet-held").hidden = !held.length;
    $("unpair-tablet").hidden = readonly || !tablet.paired;
    $("pair-tablet").hidden = readonly || ["completed", "aborted"].includes(state.status);
    if (tablet.paired && !tablet.pending_code) $("pairing").hidden = true;
  }

  function currentScenario() {
    const trials = allTrials();
    const running = trials.find((t) => t.status === "running");
    const upcoming = trials.find((t) => t.status === "planned");
    const last = [...trials].reverse().find((t) => t.status === "completed");
    return (running || upcoming || last || {}).scenario || Object.keys(room.scenarios)[0];
  }

  async function renderRobot() {
    try {
      const robots = await api("GET", `/api/robots?robot=${encodeURIComponent(robotId)}`);
      const robot = robots.find((r) => r.robot_id === robotId);
      let text = `${robotId}: never heard from`;
      if (robot) {
        text = `${robotId}: ${robot.online ? "online" : "offline"}`;
        if (robot.current_trial) text += ` · running trial ${robot.current_trial.trial_id} (start sent)`;
        else if (robot.online && robot.last_channel === "alive") text += " · connected, idle";
        else if (robot.last_seen_at) text += ` · last seen ${new Date(robot.last_seen_at).toLocaleTimeString()}`;
        if (!robot.online && robot.last_channel === "disconnected") text += " (disconnected)";
      }
      const status = $("robot-status");
      status.textContent = text;
      status.classList.toggle("online", Boolean(robot && robot.online));
    } catch (error) {
      $("robot-status").textContent = `${robotId}: status unavailable`;
    }
    renderRosTopics();
  }

  // A ROS 2 robot (a ros block in the protocol): which of its topics the bus offers, per the
  // liveliness tokens. The page says whether the protocol has one, so a JSON robot is never
  // asked (its 404 would be a console error); a 404 later (protocol changed) stops the asking.
  let rosRobot = root.dataset.rosRobot === "true";
  async function renderRosTopics() {
    if (!rosRobot) return;
    try {
      const report = await api("GET", `/api/robots/${encodeURIComponent(robotId)}/ros`);
      $("ros-topics").replaceChildren(...report.topics.map((topic) =>
        el("li", { class: `ros-topic ${topic.state}`, "data-state": topic.state, text: topic.text })));
      $("ros-topics").hidden = false;
    } catch (error) {
      if (error.status === 404) rosRobot = false;
      $("ros-topics").hidden = true;
    }
  }

  const METRIC_NAMES = {
    R_extra_r: "R extra (robot)", R_extra_h: "R extra (human)", R_dist: "R dist",
    R_succ: "R succ", R_haza: "R haza", R_dec: "R dec",
  };
  let lastRunShown = null;
  async function renderLastRun() {
    const robotTrials = allTrials().filter((t) => t.robot_id && ["completed", "running"].includes(t.status));
    const latest = robotTrials[robotTrials.length - 1];
    if (!latest) return;
    try {
      const result = await api("GET", `${base}/trials/${latest.id}/metrics`);
      if (!result.summary_id) return;  // no summary yet: keep showing the previous run
      // The metrics, not just the summary, make the key: Stop fills in R_extra_h (T^h_r) later.
      const key = `${latest.id}:${result.summary_id}:${JSON.stringify(result.metrics)}`;
      if (key === lastRunShown) return;
      lastRunShown = key;
      $("last-run-trial").textContent = `trial ${latest.id} · ${trialLabel(latest)}`;
      $("last-run-metrics").replaceChildren(...Object.entries(METRIC_NAMES).flatMap(([name, label]) => {
        const metric = result.metrics[name] || {};
        const value = metric.value === null || metric.value === undefined ? "—" : metric.value.toFixed(2);
        return [el("dt", { text: label }), el("dd", { text: value, title: metric.reason || "" })];
      }));
      $("last-run").hidden = false;
    } catch (error) {
      /* metrics are optional on the console; the API reports problems elsewhere */
    }
  }

  // Telemetry proves the robot is there before the registry's next round says so: ask for its
  // state again (at most every 2 s) while the badge still says offline.
  let robotAskedAt = 0;
  window.addEventListener("hcbench:telemetry", (event) => {
    const telemetry = event.detail.data || event.detail;
    if (telemetry.robot_id !== robotId) return;
    map.update(telemetry);
    const now = Date.now();
    if (!$("robot-status").classList.contains("online") && now - robotAskedAt > 2000) {
      robotAskedAt = now;
      renderRobot();
    }
  });

  function tick() {
    if (!state || state.next_action.kind !== "stop_trial") return;
    const trial = findTrial(state.next_action.trial_id);
    if (!trial || !trial.started_at) return;
    const elapsed = (Date.now() + clockOffsetMs - Date.parse(trial.started_at)) / 1000;
    $("timer").textContent = formatDuration(elapsed);
  }

  async function refresh() {
    try {
      state = await api("GET", `${base}/sessions/${sessionId}`);
      clockOffsetMs = Date.parse(state.server_time) - Date.now();
      renderNext();
      renderPlan();
      renderTablet();
      map.drawScenario(currentScenario());
      renderRobot();
      renderLastRun();
      tick();
    } catch (error) {
      showError(error);
    }
  }

  async function act(method, url, body) {
    if (busy) return;  // a double click must not send two commands
    busy = true;
    try {
      await api(method, url, body);
    } catch (error) {
      showError(error);
    } finally {
      busy = false;
      await refresh();
    }
  }

  // A robot trial started while its robot is offline needs a yes: the start command cannot
  // reach the robot, which picks the trial up from its assignment when it connects. (With the
  // bus switched off, HCBENCH_ZENOH_ENABLED=false, no robot ever connects: nothing to ask.)
  async function robotIsAwaited(id) {
    try {
      const bus = ((await (await fetch("/healthz", { headers: { Accept: "application/json" } })).json()).bus) || {};
      if (bus.state === "disabled") return false;
      const robot = (await api("GET", `/api/robots?robot=${encodeURIComponent(id)}`))
        .find((r) => r.robot_id === id);
      return !(robot && robot.online);
    } catch (_error) {
      return false;  // status unknown: start as asked; the API still checks the rules
    }
  }
  async function startTrial(trialId) {
    if (busy) return;
    const trial = findTrial(trialId);
    if (trial && trial.robot_id && await robotIsAwaited(trial.robot_id)) {
      const question = `${trial.robot_id} is offline. If you start now, the trial's clock starts now, `
        + `but the start command cannot reach ${trial.robot_id}: it picks the trial up from its `
        + "assignment when it connects. Start anyway?";
      if (!confirm(question)) return;
    }
    act("POST", `${base}/trials/${trialId}/start`);
  }

  $("primary-action").addEventListener("click", () => {
    const next = state.next_action;
    if (next.kind === "start_session") act("POST", `${base}/sessions/${sessionId}/start`);
    else if (next.kind === "start_trial") startTrial(next.trial_id);
    else if (next.kind === "stop_trial") act("POST", `${base}/trials/${next.trial_id}/stop`);
  });
  $("abort-action").addEventListener("click", () => { $("abort-form").hidden = false; $("abort-reason").focus(); });
  $("abort-form").addEventListener("submit", (event) => {
    event.preventDefault();
    const reason = $("abort-reason").value.trim();
    $("abort-form").hidden = true;
    $("abort-reason").value = "";
    act("POST", `${base}/trials/${state.next_action.trial_id}/abort`, { reason });
  });
  $("abort-form").querySelector("[data-cancel]").addEventListener("click", () => { $("abort-form").hidden = true; });
  $("markers").addEventListener("click", (event) => {
    const button = event.target.closest("button[data-marker]");
    if (!button) return;
    const note = $("marker-note").value.trim();
    $("marker-note").value = "";
    act("POST", `${base}/trials/${state.next_action.trial_id}/markers`, { kind: button.dataset.marker, note });
  });
  // Task time by hand: seconds ("41.3") or minutes:seconds ("0:41.3"), with a reason.
  function parseSeconds(text) {
    const parts = text.trim().replace(",", ".").split(":");
    if (parts.length > 2 || parts.some((p) => !/^\d+(\.\d*)?$|^\.\d+$/.test(p))) return null;
    const seconds = parts.length === 2 ? Number(parts[0]) * 60 + Number(parts[1]) : Number(parts[0]);
    return seconds > 0 ? seconds : null;
  }
  $("plan").addEventListener("click", (event) => {
    const button = event.target.closest("button[data-correct-time]");
    if (!button) return;
    const trial = findTrial(Number(button.dataset.correctTime));
    const form = $("time-form");
    form.dataset.trial = trial.id;
    $("time-trial").textContent = `${trialLabel(trial)}: now ${trial.human_time_s === null ? "no time" : `${trial.human_time_s.toFixed(2)} s`}`;
    $("time-value").value = "";
    $("time-reason").value = "";
    form.hidden = false;
    $("time-value").focus();
  });
  // ROS bag upload: POST /api/trials/{id}/rosbag; the refusal is shown as the server says it.
  const csrfToken = document.querySelector('meta[name="csrf-token"]')?.content || "";
  async function uploadBag(trialId, file) {
    const box = $("rosbag-result");
    const message = $("rosbag-message");
    // Busy until the plan is drawn again below: that redraw replaces every bag chooser, so a
    // file chosen before it ends would land on a chooser no longer on the page.
    box.dataset.busy = "true";
    box.hidden = false;
    box.classList.remove("error");
    message.textContent = `Reading ${file.name} for trial ${trialId}…`;
    $("rosbag-metrics").replaceChildren();
    const form = new FormData();
    form.append("bag", file, file.name);
    try {
      const response = await fetch(`/api/trials/${trialId}/rosbag`, {
        method: "POST", body: form, credentials: "same-origin",
        headers: { Accept: "application/json", "X-CSRF-Token": csrfToken },
      });
      const data = await response.json().catch(() => null);
      if (!response.ok) throw new Error((data && data.detail) || `${response.status} ${response.statusText}`);
      const what = data.outcome === "duplicate" ? "already imported as" : "stored as";
      const where = data.status === "assigned" ? `on trial ${data.trial_id}` : `${data.status}: ${data.status_reason}`;
      message.textContent = `${file.name}: ${what} summary #${data.summary_id} ${where}; `
        + `${data.duration_s.toFixed(1)} s, ${data.path_length_m.toFixed(2)} m`
        + (data.window_note ? ` (${data.window_note})` : "") + ".";
      $("rosbag-metrics").replaceChildren(...Object.entries(METRIC_NAMES).flatMap(([name, label]) => {
        const metric = data.metrics[name] || {};
        const value = metric.value === null || metric.value === undefined ? "—" : metric.value.toFixed(2);
        return [el("dt", { text: label }), el("dd", { text: value, title: metric.reason || "" })];
      }));
    } catch (error) {
      box.classList.add("error");
      message.textContent = `ROS bag refused: ${error.message}`;
    }
    await refresh();
    delete box.dataset.busy;
  }
  $("plan").addEventListener("change", (event) => {
    const input = event.target.closest("input[data-rosbag]");
    if (!input || !input.files.length) return;
    uploadBag(Number(input.dataset.rosbag), input.files[0]);
  });
  $("time-form").addEventListener("submit", (event) => {
    event.preventDefault();
    const seconds = parseSeconds($("time-value").value);
    if (seconds === null) {
      showError(new Error("Enter the task time in seconds (41.3) or minutes:seconds (0:41.3)."));
      return;
    }
    $("time-form").hidden = true;
    act("POST", `${base}/trials/${$("time-form").dataset.trial}/human-time`,
      { human_time_s: seconds, reason: $("time-reason").value.trim() });
  });
  $("time-form").querySelector("[data-cancel]").addEventListener("click", () => { $("time-form").hidden = true; });
  $("override-form").addEventListener("submit", (event) => {
    event.preventDefault();
    const reason = $("override-reason").value.trim();
    $("override-reason").value = "";
    act("POST", `${base}/blocks/${state.next_action.block_id}/override`, { reason });
  });
  $("pair-tablet").addEventListener("click", async () => {
    try {
      const pairing = await api("POST", `${base}/sessions/${sessionId}/tablet/pairing`);
      $("pairing-code").textContent = pairing.code;
      $("pairing-url").textContent = pairing.url;
      $("pairing-qr").innerHTML = pairing.qr_svg;  // SVG made by this server
      $("pairing-warning").textContent = pairing.address_warning || "";
      $("pairing-warning").hidden = !pairing.address_warning;
      $("pairing").hidden = false;
    } catch (error) {
      showError(error);
    }
  });
  $("unpair-tablet").addEventListener("click", () => act("DELETE", `${base}/sessions/${sessionId}/tablet`));
  $("save-notes")?.addEventListener("click", () =>
    act("PUT", `${base}/sessions/${sessionId}/notes`, { notes: $("session-notes").value }));
  $("abort-session").addEventListener("click", () => {
    const reason = prompt("Why abort the whole visit? (kept in the record)");
    if (reason) act("POST", `${base}/sessions/${sessionId}/abort`, { reason });
  });

  // Live: every event of this visit (a tablet answer, a robot summary, another console's
  // action) refreshes the state; while the stream is down, poll every 2 s instead.
  let stream = null;
  function listen() {
    stream = new EventSource(`${base}/sessions/${sessionId}/events`);
    const onEvent = (event) => {
      if (event.type === "robot.telemetry") {
        window.dispatchEvent(new CustomEvent("hcbench:telemetry", { detail: JSON.parse(event.data) }));
        return;
      }
      if (!busy) refresh();
    };
    for (const type of LIVE_EVENT_TYPES) stream.addEventListener(type, onEvent);
  }
  const LIVE_EVENT_TYPES = [
    "snapshot", "session.started", "session.aborted", "session.block_overridden",
    "session.tablet_paired", "session.tablet_unpaired", "session.tablet_progress",
    "session.questionnaire_submitted", "trial.running", "trial.completed", "trial.aborted",
    "robot.summary", "robot.status", "robot.telemetry",
  ];

  // Overload: /healthz says when the server sheds robot telemetry to keep up with storing.
  async function checkLoad() {
    try {
      const response = await fetch("/healthz", { headers: { Accept: "application/json" } });
      const notice = ((await response.json()).bus || {}).notice || "";
      $("load-notice").textContent = notice;
      $("load-notice").hidden = !notice;
    } catch (_error) {
      // Unreachable: the live stream's reconnecting shows that already.
    }
  }

  refresh();
  listen();
  checkLoad();
  setInterval(checkLoad, 5000);
  setInterval(tick, 250);
  setInterval(() => {
    const live = stream && stream.readyState === EventSource.OPEN;
    if (!live && !busy && document.visibilityState === "visible") refresh();
  }, 2000);
})();
