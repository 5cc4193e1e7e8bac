// Decisions on a run page: A approves, B blocks the proposal on screen, and only one a person has
// seen. The live stream swaps each new frame in with its buttons disabled; they wake once the
// frame's image has loaded, been painted, and stayed on screen for the dwell (`data-dwell-ms` on
// #live, the server's OVERSEER_DECISION_DWELL_MS). A key decides on a fresh press only: its
// repeats while held never do, so a held key decides one proposal, not the ones after it.
(() => {
  "use strict";

  // A form that asks first (`data-confirm`): no inline handler, which the CSP would refuse.
  document.addEventListener("submit", (event) => {
    const question = event.target.dataset && event.target.dataset.confirm;
    if (question && !window.confirm(question)) event.preventDefault();
  });

  const KEYS = { a: "approve", b: "block" };
  const held = new Set(); // keys down now (a key pressed before a frame woke is still held)

  function typingInField(event) {
    const t = event.target;
    return t && (t.isContentEditable || ["INPUT", "SELECT", "TEXTAREA"].includes(t.tagName));
  }

  document.addEventListener("keydown", (event) => {
    if (event.ctrlKey || event.metaKey || event.altKey || typingInField(event)) return;
    const key = event.key.toLowerCase();
    const id = KEYS[key];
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
      await loaded(frame.img);
      await frame.img.decode();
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

  if (live) {
    // The stream replaces the panel, or changes the frame's src in place: either is a new frame.
    new MutationObserver(arm).observe(live, {
      childList: true,
      subtree: true,
      attributes: true,
      attributeFilter: ["src", "data-proposal-id"],
    });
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

  // Show that the stream is connected, and that it reconnects by itself after a restart.
  document.addEventListener("htmx:sse:after:connection", () => {
    document.body.dataset.stream = "open";
  });
  document.addEventListener("htmx:sse:error", () => {
    document.body.dataset.stream = "reconnecting";
  });
})();
