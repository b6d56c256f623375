"""The status lines every panel shows (HTML) and the Status tab's tables (Markdown).

Every string the robot supplies (mode, pose source, last command and outcome, faults, servo names
and faults) and the mission file's name is escaped here (:mod:`groundstation.escaping`): it is
shown in every operator's browser, live and in review.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from groundstation.escaping import html_text, md_text
from groundstation.link import Snapshot
from groundstation.mapping.gamma_sources import SourcesEstimate
from groundstation.recording.writer import RecordingHealth

DOT = '<span style="color:{c};font-size:1.1em">&#9679;</span>'
STOP_BADGE = ('<span style="background:#e03131;color:#fff;padding:0 6px;border-radius:3px;font-weight:700">'
              "SOFTWARE STOP LATCHED</span> · ")


def _link_line(snap: Snapshot, replay: Any | None) -> str:
    if replay is not None:
        state = f"playing {replay.speed:g}x" if replay.playing else "paused"
        return (f"{DOT.format(c='#4dabf7')} <b>REVIEW</b> · {html_text(replay.path.name)} · "
                f"t {replay.t:.1f} / {replay.duration:.1f} s · {state}")
    if snap.connected:
        lat = f"{snap.latency_ms:.0f} ms" if snap.latency_ms is not None else "–"
        return f"{DOT.format(c='#2fb344')} <b>connected</b> · latency {lat}"
    if math.isfinite(snap.age_s):
        return f"{DOT.format(c='#e03131')} <b>NO LINK</b> · last message {snap.age_s:.1f} s ago"
    return f"{DOT.format(c='#e03131')} <b>NO LINK</b> · waiting for the robot"


def recording_text(h: RecordingHealth) -> str:
    """One line of a recording's health (plain text: escape it for where it goes)."""
    if h.error is not None:
        return f"STOPPED: {h.error} ({h.messages:,} messages kept, {h.lost:,} lost since)"
    return (f"{h.path.name} · {h.bytes_written / 1e6:.1f} MB · {h.rate_hz:.0f} msg/s · "
            f"flushed {h.last_flush_age_s:.1f} s ago")


LOCALIZATION_COLOURS = {"tracking": "#8ce99a", "odometry": "#ffd43b", "lost": "#ff8787"}


def pose_text(st: Any) -> str:
    """The pose source and, where the robot localizes itself, how well: the operator sees it lost."""
    if not st.localization:
        return st.pose_source or "–"
    return (f"{st.pose_source} · localization {st.localization} · match {st.match_fitness:.0%} · "
            f"±{st.pose_std_m * 100:.1f} cm ±{math.degrees(st.pose_std_rad):.1f}°")


def status_html(snap: Snapshot, drawn: dict[str, float], *, pilot: int | None, replay: Any | None = None,
                recording: RecordingHealth | None = None) -> str:
    """The panel's status lines: link, mode, legs and pilot, the last command's outcome; a
    recording that stopped, in red."""
    st = snap.status
    legs = f"φ1 {math.degrees(drawn.get('leg_1', 0.0)):.1f}°, φ2 {math.degrees(drawn.get('leg_2', 0.0)):.1f}°"
    if st is None:
        line2 = "mode – · battery –"
    else:
        stop = STOP_BADGE if st.estop else ""
        line2 = f"{stop}mode <b>{html_text(st.mode)}</b> · battery {st.battery_v:.1f} V · loop {st.loop_hz:.0f} Hz"
        colour = LOCALIZATION_COLOURS.get(st.localization, "#adb5bd")
        line2 += f'<br><span style="color:{colour}">pose {html_text(pose_text(st))}</span>'
    line3 = f"drawn legs {legs} · " + ("recorded mission: no robot to command" if replay is not None else
                                       f"pilot {'client ' + str(pilot) if pilot is not None else 'none'}")
    assist = ""
    if st is not None and st.assist:  # the robot's assistant: its step while it runs, how it ended after
        colour = "#b197fc" if st.assist_active else "#adb5bd"
        assist = (f'<br><span style="color:{colour}">{html_text(st.assist)}'
                  f"{' ▶' if st.assist_active else ''}</span> {html_text(st.assist_step)}")
    last = ""
    if st is not None and st.last_command:
        colour = "#ff8787" if st.last_outcome.startswith("refused") else "#8ce99a"
        last = (f"<br>last: <code>{html_text(st.last_command)}</code> "
                f'<span style="color:{colour}">{html_text(st.last_outcome)}</span>')
    rec = ""
    if recording is not None and recording.error is not None:
        rec = f'<br><span style="color:#ff8787">recording {html_text(recording_text(recording))}</span>'
    return (f'<div style="font-size:0.85em;line-height:1.5;padding:0 2px">'
            f"{_link_line(snap, replay)}<br>{line2}<br>{line3}{assist}{last}{rec}</div>")


def detail_markdown(snap: Snapshot, map_view: Any, chunks: Any, recording: RecordingHealth | None = None) -> str:
    """The Status tab: robot, clock, link, recording, map and gamma rows; the servo table."""
    st = snap.status
    ms = map_view.stats
    rates = snap.rates_hz
    rows = []
    if st is not None:
        rows += [
            ("mode", f"{md_text(st.mode)}{' (software stop latched)' if st.estop else ''}"),
            ("pose", md_text(pose_text(st))),
            ("port transit", "on" if st.port_transit else "off"),
            ("GSI · margin · width", f"{st.gsi:.3f} · {st.support_margin_m * 1000:.0f} mm · "
                                     f"{st.footprint_width_m * 1000:.0f} mm"),
            ("loop", f"{st.loop_hz:.1f} Hz, p99 late {st.loop_jitter_ms:.1f} ms"),
            ("faults", "; ".join(md_text(f) for f in st.faults) if st.faults else "none"),
        ]
    rows += [
        ("clock", f"odom stamp age {snap.stamp_age_ms or 0:.0f} ms" + (
            f" · robot clock offset ≈ {snap.clock_offset_ms:.0f} ms (removed from latency)"
            if snap.clock_offset_ms else "")),
        ("link", f"age {snap.age_s:.2f} s · odom {rates.get('odom', 0):.0f} Hz · "
                 f"top LiDAR {rates.get('scan_top', 0):.0f} Hz · gamma {rates.get('gamma', 0):.0f} Hz"),
        *([("recording", md_text(recording_text(recording)))] if recording is not None else []),
        ("map", f"{ms.voxels:,} voxels ({map_view.config.voxel_size * 100:.0f} cm) · "
                f"{len(chunks.nodes)} chunks drawn · {len(chunks.pending)} pending · {ms.memory_bytes / 1e6:.0f} MB"),
        ("scans", f"{ms.scans_placed:,} placed · queue {ms.queue_len} · dropped {ms.scans_dropped} · "
                  f"no pose {ms.scans_unplaced} · {ms.worker_ms:.1f} ms each"),
        ("gamma", f"{ms.gamma_readings:,} readings" + estimate_text(map_view.estimate)),
    ]
    detail = "| | |\n|---|---|\n" + "\n".join(f"| {k} | {v} |" for k, v in rows)
    if st is not None and st.servos:
        detail += "\n\n| servo | id | pos ° | °C | A | fault |\n|---|---|---|---|---|---|\n" + "\n".join(
            f"| {md_text(s.name)} | {s.id} | {math.degrees(s.position):.1f} | {s.temperature_c:.0f} | "
            f"{s.current_a:.2f} | {('⚠ ' + md_text(s.fault)) if s.fault else ('ok' if s.torque_on else 'torque off')} |"
            for s in st.servos
        )
    return detail


def estimate_text(est: SourcesEstimate | None) -> str:
    """The sources, strongest first, with their 2-sigma extent; whether rays were attenuated."""
    if est is None:
        return " · no source estimate yet"
    free = "" if est.attenuation else " · free space (no site model: shielded sources read weak)"
    if not est.sources:
        return f" · no source above background in {est.n_readings} readings{free}"
    parts = []
    for src in est.sources:
        p, std = src.position, np.asarray(src.std_xyz)
        parts.append(f"({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f}) m ± {2 * float(std.max()):.2f} m (2σ), "
                     f"{src.activity_bq / 1e6:.2f} MBq")
    noun = "source" if len(parts) == 1 else f"{len(parts)} sources"
    return f" · {noun} at " + "; ".join(parts) + f", from {est.n_readings} readings{free}"
