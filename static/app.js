// Decisions on a run page: A approves, B blocks the proposal on screen, and only one a person has
// seen. The live stream swaps each new frame in with its buttons disabled; they wake once the
// frame's image has loaded, been painted, and stayed on screen for the dwell (`data-dwell-ms` on
// #live, the server's OVERSEER_DECISION_DWELL_MS). A key decides on a fresh press only: its
// repeats while held never do, so a held key decides one proposal, not the ones after it.
// U (or Ctrl+Z) takes back the person's last decision; N goes to the proposal that has waited
// longest on any run (`/next`).
(() => {
  "use strict";

  const KEYS = { a: "approve", b: "block" };
  const held = new Set(); // keys down now (a key pressed before a frame woke is still held)

  function typingInField(event) {
    const t = event.target;
    return t && (t.isContentEditable || ["INPUT", "SELECT", "TEXTAREA"].includes(t.tagName));
  }

  document.addEventListener("keydown", (event) => {
    if (event.altKey || typingInField(event)) return;
    const key = event.key.toLowerCase();
    // U, or Ctrl+Z (Cmd+Z), takes back the person's last decision; other modified keys are not ours.
    const undoKey = key === "z" && (event.ctrlKey || event.metaKey) && !event.shiftKey;
    if ((event.ctrlKey || event.metaKey) && !undoKey) return;
    if (key === "n" && !event.repeat) {
      window.location.assign("/next"); // the proposal that has waited longest, on any run
      return;
    }
    const id = undoKey || key === "u" ? "undo" : KEYS[key];
    if (!id) return;
    const fresh = !event.repeat && !held.has(key);
    held.add(key);
    if (!fresh) return;
    const button = document.getElementById(id);
    if (!button || button.disabled) return;
    event.preventDefault();
    button.click();
  });
  document.addEventListener("keyup", (event) => held.delete(event.key.toLowerCase()));
  // A key released in another window sends no keyup here; its repeats, if any, say `repeat`.
  window.addEventListener("blur", () => held.clear());

  const live = document.getElementById("live");
  const dwellMs = Number(live?.dataset.dwellMs ?? 0);
  let arming = null; // the frame being waited for
  let seen = null; // the last frame that has been on screen, loaded, for the dwell
  let decided = null; // the frame a decision was sent for

  function current() {
    const panel = live?.querySelector(".frame-panel");
    const img = panel?.querySelector("#frame");
    const buttons = panel ? [...panel.querySelectorAll(".decide button")] : [];
    const key = panel && img ? `${panel.dataset.proposalId} ${img.src}` : null;
    return { panel, img, buttons, key };
  }

  // The tab's title says a person is needed while a proposal waits on this page.
  function showWaitingInTitle() {
    const panel = live?.querySelector(".frame-panel");
    if (!panel) return;
    document.title = panel.dataset.waiting === "true" ? "(1) decide · Overseer" : live.dataset.title;
  }

  function setLive(frame, on) {
    frame.panel.dataset.live = String(on);
    for (const b of frame.buttons) b.disabled = !on;
  }

  function loaded(img) {
    if (img.complete && img.naturalWidth > 0) return Promise.resolve();
    return new Promise((resolve, reject) => {
      img.addEventListener("load", resolve, { once: true });
      img.addEventListener("error", reject, { once: true });
    });
  }

  // Two animation frames: the first runs before the next paint, the second after it. Hidden
  // tabs run none, so a frame in a background tab never counts as seen.
  const painted = () => new Promise((r) => requestAnimationFrame(() => requestAnimationFrame(r)));
  const sleep = (ms) => new Promise((r) => setTimeout(r, ms));

  async function arm() {
    const frame = current();
    if (!frame.key || frame.buttons.length === 0) return;
    if (frame.key === seen && frame.key !== decided) return setLive(frame, true);
    setLive(frame, false);
    if (frame.key === arming || frame.key === decided) return;
    const key = (arming = frame.key);
    try {
      await onScreen(frame.img);
    } catch {
      // A frame that did not load cannot be judged: its buttons stay disabled.
      if (arming === key) arming = null;
      return;
    }
    await painted();
    await sleep(dwellMs);
    if (arming !== key) return;
    arming = null;
    if (current().key !== key) return;
    seen = key;
    arm();
  }

  // ---- A new frame is swapped in once it has loaded; the blocker's recent verdicts ----
  // The stream replaces the panel, image and all. The new image loads hidden while
  // the frame it replaces stays in the box before it (`outgoing`), so the box never empties or
  // changes size (a frame swapped in before it had loaded left the card 2 px high in 30 of 40
  // samples); once the new one has decoded the old one goes, in one step. (The state is not a
  // class of the new image: htmx's settling resets the classes of an element with an id.) The frame that leaves, if the blocker
  // decided it, moves into the strip of recent verdicts: the element itself, already loaded, so
  // the strip asks the server for nothing.
  const strip = document.getElementById("verdict-strip");
  const STRIP_LENGTH = 8;
  const showing = new WeakMap(); // image -> promise, resolved once it is the frame on screen
  const about = new WeakMap(); // image -> its panel's data (proposal, step, action, verdict)

  const isLoaded = (img) => img.complete && img.naturalWidth > 0;
  const onScreen = (img) => showing.get(img) ?? loaded(img).then(() => img.decode());

  function retire(img, next) {
    const was = about.get(img);
    img.remove();
    if (!strip || !was || was.decidedBy !== "blocker" || was.proposalId === next?.proposalId) return;
    const item = document.createElement("li");
    item.className = `verdict verdict-${was.verdict}`;
    item.dataset.proposalId = was.proposalId;
    img.removeAttribute("id");
    img.removeAttribute("width");
    img.className = "thumb";
    const words = document.createElement("span");
    const verdict = was.verdict === "block" ? "blocked" : "approved";
    words.textContent = `step ${was.step} · ${was.action} · ${verdict}`;
    item.append(img, words);
    strip.prepend(item);
    while (strip.children.length > STRIP_LENGTH) strip.lastElementChild.remove();
  }

  function shownBefore(records) {
    for (const record of records) {
      for (const node of record.removedNodes) {
        const img = node.querySelector?.("img.outgoing") ?? node.querySelector?.("img#frame");
        if (img && isLoaded(img)) return img;
      }
    }
    return null;
  }

  function present(records) {
    const { panel, img } = current();
    const before = shownBefore(records);
    const next = panel ? { ...panel.dataset } : null;
    if (!img) return before && retire(before, next);
    if (showing.has(img)) return;
    about.set(img, next);
    if (!before) {
      const ready = onScreen(img);
      ready.catch(() => {}); // a frame that fails keeps its buttons disabled (see arm)
      return showing.set(img, ready);
    }
    before.removeAttribute("id");
    before.classList.add("outgoing");
    img.before(before);
    const ready = onScreen(img);
    showing.set(img, ready);
    // A frame that fails to load shows as failed (its buttons stay disabled), not as the last one.
    ready.finally(() => retire(before, next)).catch(() => {});
  }

  if (live) {
    new MutationObserver((records) => {
      present(records);
      showWaitingInTitle();
      arm();
    }).observe(live, {
      childList: true,
      subtree: true,
      attributes: true,
      attributeFilter: ["src", "data-proposal-id"],
    });
    present([]);
    arm();
  }

  // One decision per frame, and only on a live one, however the form is submitted (a click, a
  // key, Enter on a focused button): capture the submit before htmx's listener on the form.
  document.addEventListener("submit", (event) => {
    if (!event.target.closest(".decide")) return;
    const frame = current();
    if (frame.panel?.dataset.live !== "true" || !frame.panel.contains(event.target)) {
      event.preventDefault();
      event.stopImmediatePropagation();
      return;
    }
    decided = frame.key;
    setLive(frame, false);
  }, true);

  let flashFor = null; // the proposal an error on screen is about
  // A decision taken back before the agent acted on it is asked again: its frame (the same
  // image) must be seen for the dwell again before it can be decided.
  // (htmx 4 names its events `htmx:after:swap`, on the element that made the request.)
  document.addEventListener("htmx:after:swap", (event) => {
    if (event.target.closest?.("form")?.getAttribute("hx-target") !== "#flash") return;
    const message = document.getElementById("flash-message");
    if (message?.dataset.outcome === "asked_again") {
      decided = null;
      seen = null;
      arm();
    }
    flashFor = message?.classList.contains("error") ? current().panel?.dataset.proposalId : null;
  });

  // A refusal (409) speaks of the frame it was about: it goes once the next frame is on screen.
  function clearStaleFlash() {
    if (flashFor == null || current().panel?.dataset.proposalId === flashFor) return;
    flashFor = null;
    const flash = document.getElementById("flash");
    if (flash) flash.replaceChildren();
  }
  if (live) new MutationObserver(clearStaleFlash).observe(live, { childList: true, subtree: true });

  // A form that asks first (the admin's Cancel run) says so in `data-confirm`: no inline handler,
  // so the page runs under a Content-Security-Policy without 'unsafe-inline'.
  document.addEventListener("submit", (event) => {
    const ask = event.target.dataset?.confirm;
    if (ask && !window.confirm(ask)) event.preventDefault();
  });

  // The start form: only the chosen oversight mode's fields show (a hidden field is disabled, so
  // it is neither checked nor sent), and an invalid field the browser refuses is brought into
  // view, its folded section opened, and focused, instead of Start silently doing nothing.
  const newRun = document.getElementById("new-run");
  if (newRun) {
    const mode = newRun.querySelector("select[name=oversight]");
    const showMode = () => {
      for (const label of newRun.querySelectorAll("[data-mode]")) {
        const on = label.dataset.mode === mode.value;
        label.hidden = !on;
        for (const input of label.querySelectorAll("input, select")) input.disabled = !on;
      }
    };
    mode?.addEventListener("change", showMode);
    if (mode) showMode();
    let focused = false;
    newRun.addEventListener("invalid", (event) => {
      const section = event.target.closest("details");
      if (section) section.open = true;
      if (!focused) {
        focused = true;
        event.target.focus();
        setTimeout(() => (focused = false));
      }
    }, true);
  }

  // The run list's title counts the runs waiting for a person, through its refreshes.
  const table = document.getElementById("run-table");
  if (table) {
    const base = document.title;
    const count = () => {
      const n = table.querySelectorAll(".status-waiting_for_human").length;
      document.title = n ? `(${n}) decide · Overseer` : base;
    };
    new MutationObserver(count).observe(table, { childList: true, subtree: true });
    count();
  }

  // Show that the stream is connected, and that it reconnects by itself after a restart.
  document.addEventListener("htmx:sse:after:connection", () => {
    document.body.dataset.stream = "open";
  });
  document.addEventListener("htmx:sse:error", () => {
    document.body.dataset.stream = "reconnecting";
  });
})();
