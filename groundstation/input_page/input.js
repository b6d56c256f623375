// The pilot's input page: keys held in the station page (this frame shares its origin, so it
// hears the keys pressed in the 3D view) and the browser's gamepad. It posts what is held to its
// worker (input_worker.js) at once on a change and every 50 ms; the worker sends it to the station
// with the heartbeat over /mirrax/input/ws. The station turns it into velocities and stops the
// robot when the beats stop (a frozen or disconnected browser), so this page only reports.
"use strict";

(function () {
  const KEYS = { KeyW: "forward", KeyS: "back", KeyA: "left", KeyD: "right", KeyQ: "yaw_left", KeyE: "yaw_right" };
  const PAD_DEADMAN = 4; // L1 / LB in the standard mapping
  const PAD_STOP = 1; // Circle / B
  const bind = new URLSearchParams(location.search).get("bind") || "";
  const roleEl = document.getElementById("role");
  const heldEl = document.getElementById("held");
  const padEl = document.getElementById("pad");

  let gamepadAllowed = true;
  const worker = new Worker("input_worker.js?bind=" + encodeURIComponent(bind));
  const held = new Set();
  let fine = false;
  let pad = null;
  let padStopWas = false;

  function visible() {
    return document.visibilityState === "visible";
  }

  function editable(target) {
    if (!target || !target.closest) return false;
    return target.isContentEditable || target.closest("input, textarea, select, [contenteditable]") !== null;
  }

  function stop(source) {
    worker.postMessage({ type: "stop", source: source });
  }

  function beat() {
    // Also the page's sign of life: the worker reports held keys only while these keep coming.
    worker.postMessage({ type: "input", keys: Array.from(held), fine: fine, pad: pad, visible: visible() });
    heldEl.textContent = held.size ? "held: " + Array.from(held).join(" + ") + (fine ? " (fine)" : "") : "";
  }

  function onKeyDown(event) {
    if (event.code === "ShiftLeft" || event.code === "ShiftRight") {
      fine = true;
      beat();
      return;
    }
    if (editable(event.target) || event.ctrlKey || event.altKey || event.metaKey) return;
    if (event.code === "Space") {
      if (!event.repeat) stop("keyboard");
      return;
    }
    const action = KEYS[event.code];
    if (action === undefined) return;
    fine = event.shiftKey;
    if (!held.has(action)) {
      held.add(action);
      beat();
    }
  }

  function onKeyUp(event) {
    if (event.code === "ShiftLeft" || event.code === "ShiftRight") {
      fine = false;
      beat();
      return;
    }
    const action = KEYS[event.code];
    if (action !== undefined && held.delete(action)) beat();
  }

  function releaseAll() {
    // A window that loses focus never hears the key-up: nothing stays held.
    if (held.size || fine) {
      held.clear();
      fine = false;
      beat();
    }
  }

  function listen(win) {
    win.addEventListener("keydown", onKeyDown, true);
    win.addEventListener("keyup", onKeyUp, true);
    win.addEventListener("blur", releaseAll);
  }

  function axis(v) {
    return typeof v === "number" && isFinite(v) ? Math.max(-1, Math.min(1, v)) : 0;
  }

  function pollPad() {
    if (!gamepadAllowed || !navigator.getGamepads) {
      pad = null;
      return;
    }
    const found = Array.from(navigator.getGamepads() || []).find((p) => p && p.connected);
    if (!found) {
      if (pad !== null) padEl.textContent = "gamepad: none";
      pad = null;
      padStopWas = false;
      return;
    }
    const pressed = (i) => Boolean(found.buttons[i] && found.buttons[i].pressed);
    const stopNow = pressed(PAD_STOP);
    if (stopNow && !padStopWas) stop("gamepad");
    padStopWas = stopNow;
    const a = found.axes || [];
    pad = {
      vx: -axis(a[1]), vy: -axis(a[0]), yaw: -axis(a[2]), deadman: pressed(PAD_DEADMAN),
      name: String(found.id || "").slice(0, 200),
    };
    const mapping = found.mapping === "standard" ? "" : " (non-standard mapping: buttons may differ)";
    padEl.textContent = "gamepad: " + pad.name.slice(0, 60) + mapping + " · hold L1/LB to drive, Circle/B = STOP" +
      (pad.deadman ? " · DEADMAN HELD" : "");
  }

  function showRole(state) {
    if (state === null) {
      roleEl.textContent = "no link to the station: if this browser pilots, the robot is stopped";
      roleEl.className = "down";
    } else if (state.role === "pilot") {
      roleEl.textContent = "PILOT: keys and gamepad drive";
      roleEl.className = "pilot";
    } else {
      roleEl.textContent = "observer: keys and gamepad do not drive (STOP does)";
      roleEl.className = "observer";
    }
    if (state !== null && !state.gamepad) padEl.textContent = "gamepad: off (--no-gamepad)";
  }

  worker.onmessage = (event) => {
    const msg = event.data;
    if (msg.type === "state") {
      gamepadAllowed = Boolean(msg.gamepad);
      showRole(msg);
      beat();
    } else if (msg.type === "down") {
      showRole(null);
    } else if (msg.type === "error") {
      console.warn("station:", msg.error);
    }
  };

  listen(window);
  try {
    if (window.parent !== window) listen(window.parent); // same origin: the station page's keys
  } catch (e) {
    console.warn("input page: cannot hear the station page's keys", e);
  }
  document.addEventListener("visibilitychange", () => {
    if (!visible()) releaseAll();
    beat();
  });
  setInterval(() => {
    pollPad();
    beat();
  }, 50);
})();
