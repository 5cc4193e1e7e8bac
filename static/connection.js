// The connection to the server, in words. When the live stream drops or a decision cannot be
// sent, the page says "Connection lost, reconnecting" (a brown header alone said nothing). A
// decision sent while the server is away is kept and sent again every second until the server
// answers: then the page shows what it said, the decision taken or refused with its reason
// (for example, decided meanwhile by someone else); it is never dropped without a word. A
// stream whose session ended says "signed out".
(() => {
  "use strict";

  const RETRY_MS = 1000;
  // Reconnect the stream within 2 s of the server's return: the SSE extension's back-off
  // otherwise doubles up to a minute (a page took ~12 s to notice a restarted server).
  htmx.config.sse = { ...(htmx.config.sse || {}), reconnectMaxDelay: 2000 };

  const note = document.createElement("p");
  note.id = "connection";
  note.className = "connection";
  note.setAttribute("role", "status");
  note.setAttribute("aria-live", "assertive");
  note.hidden = true;

  function say(text, state) {
    note.textContent = text;
    note.hidden = !text;
    note.dataset.state = state;
  }

  let lost = false;
  let pending = null; // { url, body, what }: a decision the server has not answered yet

  function connectionLost() {
    if (lost) return;
    lost = true;
    document.body.dataset.connection = "lost";
    say(
      pending
        ? `Connection lost, reconnecting. Your ${pending.what} is kept and will be sent when the server is back.`
        : "Connection lost, reconnecting…",
      "lost",
    );
  }

  function connectionBack() {
    if (!lost) return;
    lost = false;
    document.body.dataset.connection = "open";
    if (!pending) say("Connection restored.", "open");
  }

  function flash(html) {
    const target = document.getElementById("flash");
    if (target) target.innerHTML = html;
    return target?.textContent.trim() ?? "";
  }

  async function deliver() {
    while (pending) {
      let response;
      try {
        response = await fetch(pending.url, {
          method: "POST",
          body: pending.body,
          headers: { "HX-Request": "true" },
          credentials: "same-origin",
        });
      } catch {
        connectionLost();
        await new Promise((r) => setTimeout(r, RETRY_MS));
        continue;
      }
      const what = pending.what;
      pending = null;
      connectionBack();
      const answer = flash(await response.text());
      if (response.ok) {
        say(`The server is back: your ${what} was delivered. ${answer}`, "delivered");
      } else {
        say(`The server is back and refused your ${what}: ${answer}`, "refused");
      }
    }
  }

  // A decision whose request failed without an answer (the server is away): keep it.
  document.addEventListener("htmx:error", (event) => {
    const form = event.target.closest?.(".decide form");
    if (!form || pending || event.detail?.ctx?.response) return;
    const body = new URLSearchParams(new FormData(form));
    // The run's own proposal number, as the frame and the flash name it (not the database id).
    const panel = document.querySelector(".frame-panel");
    const proposal = panel?.dataset.seq || panel?.dataset.proposalId;
    const what = `${body.get("decision")} of proposal ${proposal}`;
    pending = { url: form.getAttribute("hx-post") || form.action, body, what };
    lost = false; // say it again, now with the decision kept
    connectionLost();
    deliver();
  });

  // The session ended (signed out elsewhere, revoked, or expired): the stream closes for good.
  document.addEventListener("signed-out", () => {
    lost = false;
    document.body.dataset.connection = "signed-out";
    for (const b of document.querySelectorAll(".decide button")) b.disabled = true;
    say("Signed out: this session has ended (signed out, revoked or expired). ", "refused");
    const again = document.createElement("a");
    again.href = `/signin?next=${encodeURIComponent(location.pathname)}`;
    again.textContent = "Sign in again";
    note.append(again);
  });
  document.addEventListener("htmx:sse:error", connectionLost);
  document.addEventListener("htmx:sse:after:connection", connectionBack);
  document.querySelector("main")?.prepend(note); // deferred: the document is parsed
})();
