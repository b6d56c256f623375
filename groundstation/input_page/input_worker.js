// The input page's worker: owns the websocket to the station and sends the heartbeat from a
// thread of its own, so that a busy page (the 3D view renders on the page's main thread and can
// stall it for a second or two on a loaded machine) does not stop the robot by itself; a frozen
// browser or a lost network still does. The page posts what is held at least every 50 ms; what it
// held counts only while those posts are fresh, and every beat says how long ago the last one
// came (main_age_ms), so the station also stops everything when the page itself stops running.
"use strict";

const HELD_FRESH_MS = 1000; // held keys are reported only while the page reported them this recently
const bind = new URLSearchParams(self.location.search).get("bind") || "";
let timing = { beat_ms: 100, active_beat_ms: 50 };
let ws = null;
let seq = 0;
let lastSent = 0;
let lastText = "";
let lastMainAt = performance.now();
let input = { keys: [], fine: false, pad: null, visible: true };

function send(obj) {
  if (ws && ws.readyState === WebSocket.OPEN) {
    ws.send(JSON.stringify(obj));
    return true;
  }
  return false;
}

function beat(force) {
  const now = performance.now();
  const mainAge = Math.max(0, Math.round(now - lastMainAt));
  const fresh = mainAge < HELD_FRESH_MS;
  const keys = fresh ? input.keys : [];
  const pad = fresh ? input.pad : null;
  const active = keys.length > 0 || (pad !== null && pad.deadman);
  const body = { keys: keys, fine: input.fine, pad: pad, visible: input.visible };
  const text = JSON.stringify(body);
  if (force || text !== lastText || now - lastSent >= (active ? timing.active_beat_ms : timing.beat_ms)) {
    if (send({ type: "beat", seq: seq, main_age_ms: mainAge, ...body })) {
      seq += 1;
      lastSent = now;
      lastText = text;
    }
  }
}

self.onmessage = (event) => {
  const msg = event.data;
  lastMainAt = performance.now();
  if (msg.type === "input") {
    input = { keys: msg.keys, fine: msg.fine, pad: msg.pad, visible: msg.visible };
    beat(false);
  } else if (msg.type === "stop") {
    send({ type: "stop", source: msg.source });
  }
};

function connect() {
  const scheme = self.location.protocol === "https:" ? "wss://" : "ws://";
  ws = new WebSocket(scheme + self.location.host + "/mirrax/input/ws?bind=" + encodeURIComponent(bind));
  ws.onmessage = (event) => {
    let msg;
    try {
      msg = JSON.parse(event.data);
    } catch (e) {
      return;
    }
    if (msg.type === "state") {
      timing = { beat_ms: msg.beat_ms, active_beat_ms: msg.active_beat_ms };
      beat(true);
    }
    self.postMessage(msg);
  };
  ws.onclose = () => {
    ws = null;
    self.postMessage({ type: "down" });
    setTimeout(connect, 1000);
  };
}

setInterval(() => beat(false), 25);
connect();
