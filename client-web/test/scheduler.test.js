// Unit tests of the frame scheduler: `node --test client-web/test/` (run by scripts/test). `render` is a fake whose
// answers the test resolves by hand, so every interleaving of moves and answers is checked without timing.
import { test } from "node:test";
import assert from "node:assert/strict";

import { FULL, FrameScheduler, PREVIEW } from "../scheduler.js";

/** A scheduler over a fake server: `calls` holds every request with the view it was built from. */
function harness() {
  const view = { at: 0 }; // stands for the camera / transfer function: bumped by each move
  const calls = [];
  const shown = [];
  const errors = [];
  const discarded = [];
  const s = new FrameScheduler({
    render(quality, signal, seq) {
      let resolve, reject;
      const promise = new Promise((res, rej) => {
        resolve = res;
        reject = rej;
      });
      // Like fetch: an abort rejects with an AbortError.
      signal.addEventListener("abort", () => reject(Object.assign(new Error("aborted"), { name: "AbortError" })));
      const call = { quality, signal, seq, view: view.at, resolve: () => resolve({ seq, view: call.view }), reject };
      calls.push(call);
      return promise;
    },
    show: (frame, quality) => shown.push({ ...frame, quality }),
    fail: (e) => errors.push(e),
    discard: (frame) => discarded.push(frame),
  });
  const move = () => {
    view.at += 1;
    s.motion();
  };
  return { s, calls, shown, errors, discarded, move, view };
}

/** Lets the scheduler's awaits run. */
const flush = () => new Promise((r) => setImmediate(r));

test("nothing is asked for before start; start asks for a full frame", async () => {
  const h = harness();
  h.move();
  h.s.restart();
  assert.equal(h.calls.length, 0);
  h.s.start();
  assert.deepEqual(
    h.calls.map((c) => c.quality),
    [FULL],
  );
  h.calls[0].resolve();
  await flush();
  assert.equal(h.shown.length, 1);
  assert.equal(h.s.inFlight, false);
  assert.equal(h.s.shownSeq, h.s.seq);
});

test("a move while a full frame is in flight aborts it and asks for a preview", async () => {
  const h = harness();
  h.s.start();
  const full = h.calls[0];
  h.move();
  assert.equal(full.signal.aborted, true, "the superseded full frame was not aborted");
  assert.equal(h.calls.length, 2);
  assert.equal(h.calls[1].quality, PREVIEW);
  await flush();
  assert.deepEqual(h.errors, [], "an abort is not an error");
  assert.equal(h.shown.length, 0);
});

test("moves during a preview are coalesced into one follow-up built from the newest view", async () => {
  const h = harness();
  h.s.start();
  h.move(); // aborts the first frame, preview of view 1
  h.move();
  h.move();
  h.move(); // views 2..4 wait
  assert.equal(h.calls.length, 2, "a preview in flight must not be aborted by moves");
  assert.equal(h.calls[1].signal.aborted, false);
  h.calls[1].resolve();
  await flush();
  assert.equal(h.calls.length, 3);
  assert.equal(h.calls[2].quality, PREVIEW);
  assert.equal(h.calls[2].view, 4, "the follow-up has an old view");
  assert.deepEqual(
    h.shown.map((f) => f.view),
    [1],
  );
});

test("the final frame is full quality and follows the motion to where it stopped", async () => {
  const h = harness();
  h.s.start();
  h.calls[0].resolve();
  await flush();
  h.move();
  h.move();
  h.s.settle(); // released while the preview of view 1 is in flight
  h.calls[1].resolve();
  await flush();
  const last = h.calls[h.calls.length - 1];
  assert.equal(last.quality, FULL);
  assert.equal(last.view, 2);
  last.resolve();
  await flush();
  assert.equal(h.shown[h.shown.length - 1].quality, FULL);
  assert.equal(h.shown[h.shown.length - 1].view, 2);
  assert.equal(h.s.inFlight, false);
});

test("a full frame waiting behind a preview is not downgraded by a later move", async () => {
  const h = harness();
  h.s.start();
  h.move(); // preview in flight
  h.s.request(FULL); // e.g. the window was resized
  h.move();
  h.calls[1].resolve();
  await flush();
  assert.equal(h.calls.length, 3);
  assert.equal(h.calls[2].quality, FULL);
});

test("a preview shown after motion stopped is followed by the full frame by itself", async () => {
  const h = harness();
  h.s.start();
  h.move(); // preview in flight
  h.s.interacting = false; // e.g. the pointer was released and its full request coalesced away
  h.calls[1].resolve();
  await flush();
  assert.equal(h.calls.length, 3);
  assert.equal(h.calls[2].quality, FULL);
});

test("no full frame follows while the motion goes on", async () => {
  const h = harness();
  h.s.start();
  h.move();
  h.calls[1].resolve();
  await flush();
  assert.equal(h.calls.length, 2, "a full frame was asked for during the motion");
  assert.equal(h.s.inFlight, false);
});

test("a settings change aborts even a preview in flight and asks for the full frame", async () => {
  const h = harness();
  h.s.start();
  h.move();
  const preview = h.calls[1];
  h.s.restart();
  assert.equal(preview.signal.aborted, true);
  assert.equal(h.calls[2].quality, FULL);
  assert.equal(h.s.interacting, false);
});

test("an answer that arrives superseded is discarded, never shown", async () => {
  const h = harness();
  h.s.start();
  const first = h.calls[0];
  h.s.restart(); // aborts the first
  // The first answer still arrives (e.g. decoded before the abort landed).
  first.resolve();
  await flush();
  assert.equal(h.shown.length, 0);
  h.calls[1].resolve();
  await flush();
  assert.deepEqual(
    h.shown.map((f) => f.seq),
    [2],
  );
  // Frames shown only ever move forward.
  assert.equal(h.s.shownSeq, 2);
});

test("a superseded answer resolved after the abort is handed to discard", async () => {
  // A render that ignores the abort: its frame resolves anyway and must be freed, not shown.
  const discarded = [];
  const shown = [];
  const resolvers = [];
  const s = new FrameScheduler({
    render: (quality, signal, seq) => new Promise((res) => resolvers.push(() => res({ seq }))),
    show: (f) => shown.push(f),
    fail: () => {},
    discard: (f) => discarded.push(f),
  });
  s.start();
  s.restart();
  resolvers[0]();
  await flush();
  assert.deepEqual(discarded, [{ seq: 1 }]);
  assert.deepEqual(shown, []);
});

test("an error is reported once, not retried by itself, and cleared by the next frame", async () => {
  const h = harness();
  h.s.start();
  h.move();
  h.s.interacting = false;
  h.calls[1].reject(new Error("422 bands"));
  await flush();
  assert.equal(h.errors.length, 1);
  assert.equal(h.calls.length, 2, "an error must not trigger another request");
  assert.ok(h.s.error);
  h.s.restart();
  h.calls[2].resolve();
  await flush();
  assert.equal(h.s.error, null);
  assert.equal(h.shown.length, 1);
});

test("a render that throws while building its request is an error, and the scheduler is free again", async () => {
  const errors = [];
  const s = new FrameScheduler({
    render: () => {
      throw new Error("no dataset");
    },
    show: () => {},
    fail: (e) => errors.push(e.message),
  });
  s.start();
  await flush();
  assert.deepEqual(errors, ["no dataset"]);
  assert.equal(s.inFlight, false);
});
