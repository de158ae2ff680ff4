// Which frame to ask for and when, no DOM: cheap previews while the view or the transfer function moves, the
// full-quality frame once it stops, one request in flight. Unit-tested under Node's built-in test runner
// (client-web/test/scheduler.test.js) with a fake `render`.
//
// - Moves while a preview is in flight are coalesced into one follow-up request, built when it is sent (so it has the
//   newest view); a full frame is never downgraded to a preview by a later move.
// - A move while a full frame is in flight aborts it: nobody wants that frame any more, and aborting closes its
//   connection, which stops the frame on the server too, so the preview does not wait behind it.
// - A settings change (`restart`) aborts whatever is in flight.
// - Every request carries a sequence number and only the newest request's answer is shown; an answer that arrives
//   after a newer request was sent is handed to `discard`.
// - When motion has stopped and the last frame shown is a preview, the full frame follows by itself; after an error
//   it does not (the error would only repeat), the next change asks again.

/** Preview or full-quality frame. */
export const PREVIEW = "preview";
export const FULL = "full";

export class FrameScheduler {
  /**
   * @param {object} hooks
   * @param {(quality: string, signal: AbortSignal, seq: number) => Promise<any>} hooks.render builds the request for
   *   the current view when called (synchronously), and resolves to the decoded frame or rejects with the error.
   * @param {(frame: any, quality: string, seq: number) => void} hooks.show the newest request's frame.
   * @param {(error: any, quality: string, seq: number) => void} hooks.fail the newest request's error.
   * @param {(frame: any) => void} [hooks.discard] frees a frame that arrived superseded.
   * @param {() => void} [hooks.changed] after anything below changed (to update a status display).
   */
  constructor({ render, show, fail, discard = () => {}, changed = () => {} }) {
    this.hooks = { render, show, fail, discard, changed };
    /** Last request sent. */
    this.seq = 0;
    /** Last request whose frame was shown. */
    this.shownSeq = 0;
    this.inFlight = false;
    /** PREVIEW or FULL while a request is in flight, else null. */
    this.inFlightQuality = null;
    /** Quality of the request waiting for the one in flight, or null. */
    this.pending = null;
    /** True while the view moves (a drag, wheel or key repeat, a transfer-function point being dragged). */
    this.interacting = false;
    /** Quality of the last frame shown, null before the first. */
    this.shownQuality = null;
    /** The last request's error, null after a frame was shown. */
    this.error = null;
    /** Nothing is asked for before `start` (the page is still loading what requests need). */
    this.ready = false;
    this.controller = null;
  }

  /** Everything a request needs is known: ask for the first full frame. */
  start() {
    this.ready = true;
    this.request(FULL);
  }

  /** The view moved during an interaction: ask for a preview. */
  motion() {
    this.interacting = true;
    this.request(PREVIEW);
  }

  /** The interaction ended: ask for the full frame of where it stopped. */
  settle() {
    this.interacting = false;
    this.request(FULL);
  }

  /** A setting changed: what is in flight is useless, so abort it and ask for the full frame. */
  restart() {
    this.interacting = false;
    this.request(FULL, { abort: true });
  }

  /** Asks for a frame of `quality`; `abort` cancels the request in flight instead of queueing behind it. */
  request(quality, { abort = false } = {}) {
    if (!this.ready) return;
    if (this.inFlight && quality === PREVIEW && this.inFlightQuality === FULL) abort = true;
    if (this.inFlight && !abort) {
      this.pending = this.pending === FULL || quality === FULL ? FULL : PREVIEW;
      this.hooks.changed();
      return;
    }
    this.pending = null;
    if (this.controller) this.controller.abort();
    this.send(quality);
  }

  async send(quality) {
    const seq = ++this.seq;
    const controller = new AbortController();
    this.controller = controller;
    this.inFlight = true;
    this.inFlightQuality = quality;
    try {
      // Called before the first await: the request is built from the view as it is now.
      const pending = this.hooks.render(quality, controller.signal, seq);
      this.hooks.changed();
      const frame = await pending;
      if (seq !== this.seq) {
        this.hooks.discard(frame); // superseded while it was decoded
        return;
      }
      this.shownSeq = seq;
      this.shownQuality = quality;
      this.error = null;
      this.hooks.show(frame, quality, seq);
    } catch (e) {
      if (controller.signal.aborted || seq !== this.seq) return; // superseded: not an error
      this.error = e;
      this.hooks.fail(e, quality, seq);
    } finally {
      if (seq === this.seq) this.finished();
    }
  }

  /** The newest request is answered: send what waits, else the full frame a finished motion still lacks. */
  finished() {
    this.inFlight = false;
    this.inFlightQuality = null;
    this.controller = null;
    const next = this.pending;
    this.pending = null;
    if (next) this.send(next);
    else if (!this.interacting && this.shownQuality === PREVIEW && this.error === null) this.send(FULL);
    else this.hooks.changed();
  }
}
