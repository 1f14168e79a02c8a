"""Pose flags and events in words, for the inspector's page.

Flags are short machine strings (``lifted``, ``s1_silent``, ``data_gap``); the
page shows what they mean.  :data:`FLAG_WORDS` holds the known ones; a flag not
in it (a newer daemon's) is still shown: a sensor prefix ``s<N>_<reason>``
becomes "sensor s<N> <reason>", any other has its underscores turned into
spaces.  Events get a one-line text and a level (``warning`` or ``info``).
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping
from functools import lru_cache
from typing import Any

from ..client.watch import WARNING_EVENTS

#: Known pose flags -> words.
FLAG_WORDS: dict[str, str] = {
    "lifted": "lifted off the pipe",
    "data_gap": "data gap (nothing from the sensors for a while)",
    "saturated": "accelerometer saturated",
    "no_gyro": "no gyroscope data",
    "no_accel": "no usable accelerometer",
    "heading_from_gyro": "heading carried by the gyroscope",
    "gated": "measurement rejected by the filter's gate",
    "reacquired": "re-acquired",
    "uncertain": "uncertain (sigma above the limit)",
    "incline_mismatch": "pipe incline differs from the configured one",
    "one_sensor": "one sensor only",
    "motion": "high motion",
    "no_device_info": "no device information from the probe",
    "off_model": "off the contact model (the probe is not resting on three contacts)",
    "inconsistent": "the two sensors disagree",
    "no_recent_pose": "no recent pose",
}

#: Sensor fault reasons (the part after ``s<N>_``) -> words.
SENSOR_FAULT_WORDS: dict[str, str] = {
    "silent": "silent",
    "stuck": "stuck (readings frozen)",
    "not_responding": "not responding",
}

_SENSOR_FLAG = re.compile(r"^s(\d+)_(.+)$")

#: Events shown as warnings (the terminal view's set, plus faults and integrity events).
WARNING_EVENT_NAMES = frozenset(WARNING_EVENTS | {"sensor_fault", "integrity", "integrity_warning", "daemon_stopped"})


@lru_cache(maxsize=256)
def describe_flag(flag: str) -> str:
    """One flag in words (see the module doc for unknown ones)."""
    if flag in FLAG_WORDS:
        return FLAG_WORDS[flag]
    m = _SENSOR_FLAG.match(flag)
    if m:
        reason = m.group(2)
        return f"sensor s{m.group(1)} {SENSOR_FAULT_WORDS.get(reason, reason.replace('_', ' '))}"
    return flag.replace("_", " ")


def describe_flags(flags: Iterable[str]) -> list[str]:
    """Every flag in words, in order."""
    return [describe_flag(str(f)) for f in flags]


def quality_text(quality: str | None, flags: Iterable[str]) -> str:
    """``degraded: sensor s1 silent, one sensor only`` (the quality, then why)."""
    words = describe_flags(flags)
    q = quality or "unknown"
    return f"{q}: {', '.join(words)}" if words else q


def _num(d: Mapping[str, Any], key: str, fmt: str) -> str | None:
    v = d.get(key)
    return format(v, fmt) if isinstance(v, (int, float)) and not isinstance(v, bool) else None


def describe_event(name: str, details: Mapping[str, Any]) -> str:
    """An event in one line (``gap found 3:10-3:40, axial 120-380 mm``)."""
    if isinstance(details.get("message"), str) and details["message"]:
        return str(details["message"])
    if name == "gap_found":
        clock = f"{details.get('clock_from', '?')}\u2013{details.get('clock_to', '?')}"
        a0, a1 = _num(details, "axial_min_mm", ".0f"), _num(details, "axial_max_mm", ".0f")
        return f"gap found {clock}" + (f", axial {a0}\u2013{a1} mm" if a0 and a1 else "")
    if name == "track_started":
        where = f" at {details['clock']}" if details.get("clock") else ""
        return f"track {details.get('track', '?')} started{where}"
    if name == "track_ended":
        return f"track {details.get('index', details.get('track', '?'))} ended"
    if name == "sensor_fault":
        reason = str(details.get("reason") or "fault")
        return f"sensor {details.get('sensor', '?')} {SENSOR_FAULT_WORDS.get(reason, reason.replace('_', ' '))}"
    if name == "sensor_back":
        return f"sensor {details.get('sensor', '?')} back"
    if name == "device_lost":
        return f"device lost: {details.get('reason') or details.get('url') or ''}".rstrip(": ")
    if name == "device_back":
        return f"device back: {details.get('port') or details.get('url') or ''}".rstrip(": ")
    if name == "lifted":
        return "lifted" + (f" ({details['reason']})" if details.get("reason") else "")
    if name == "placed":
        w = _num(details, "omega_deg", ".1f")
        return "placed on the pipe" + (f" at {w} deg" if w else "")
    if name == "still_capture":
        pose = details.get("pose") if isinstance(details.get("pose"), Mapping) else details
        w, a = _num(pose, "omega_deg", ".2f"), _num(pose, "alpha_deg", ".2f")
        return "still capture" + (f": omega {w} deg, alpha {a} deg" if w and a else "")
    if name == "incline_mismatch":
        e, c = _num(details, "estimated_deg", ".1f"), _num(details, "configured_deg", ".1f")
        return "pipe incline mismatch" + (f": {e} deg measured, {c} deg configured" if e and c else "")
    return name.replace("_", " ")


def event_level(name: str) -> str:
    """``warning`` or ``info``."""
    return "warning" if name in WARNING_EVENT_NAMES else "info"
