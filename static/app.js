// Keyboard decisions on a run page: A approves, B blocks the proposal on screen.
// The buttons are swapped in by the live stream, so look them up at key-press time.
(() => {
  "use strict";

  function typingInField(event) {
    const t = event.target;
    return t && (t.isContentEditable || ["INPUT", "SELECT", "TEXTAREA"].includes(t.tagName));
  }

  document.addEventListener("keydown", (event) => {
    if (event.ctrlKey || event.metaKey || event.altKey || typingInField(event)) return;
    const id = { a: "approve", b: "block" }[event.key.toLowerCase()];
    if (!id) return;
    const button = document.getElementById(id);
    if (!button || button.disabled) return;
    event.preventDefault();
    button.click();
  });

  // One decision per proposal: disable both buttons as soon as one is pressed.
  document.addEventListener("submit", (event) => {
    if (!event.target.closest(".decide")) return;
    for (const b of document.querySelectorAll(".decide button")) b.disabled = true;
  }, true);

  // Show that the stream is connected, and that it reconnects by itself after a restart.
  document.addEventListener("htmx:sse:after:connection", () => {
    document.body.dataset.stream = "open";
  });
  document.addEventListener("htmx:sse:error", () => {
    document.body.dataset.stream = "reconnecting";
  });
})();
