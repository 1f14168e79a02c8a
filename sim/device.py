"""The simulated probe as a device: a scenario streamed in real time.

URL grammar: ``sim:SCENARIO[?seed=N&loop=1&speed=S&duration=D&PARAM=VALUE...]``

- ``seed``: the scenario's seed (default 0).
- ``loop``: ``1`` (default) carries the probe back to its start at the end of
  the scenario and repeats forever (``eof`` never becomes True); ``0`` plays
  the scenario once (``duration`` seconds, default the scenario's own) and ends.
- ``speed``: a factor of real time (default 1) or ``max`` (as fast as read).
- any other key is a scenario parameter (``sim.scenarios.COMMON`` and the
  scenario's own), its value parsed as TOML when it can be
  (``?od_mm=323.9&ideal=true``).

The stream is generated one block (1 s of device time) at a time as the
reader asks for it, so it can run indefinitely.  A request-info command
(0x90) written to the device is answered with a device info packet in the
next generated block; other commands are ignored, as the firmware does.
"""

from __future__ import annotations

import collections
import time
import tomllib
from typing import Any
from urllib.parse import parse_qsl

from cpe_service.errors import ConfigurationError, DeviceError, ProtocolError
from drivers import protocol as proto
from drivers.device import Device

from . import generator
from .scenarios import build

_TRUE = ("1", "true", "yes", "on")
_FALSE = ("0", "false", "no", "off")


def _value(text: str) -> Any:
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def parse_sim_url(url: str) -> tuple[str, dict[str, Any]]:
    """``sim:NAME?k=v&...`` -> (NAME, options dict with parsed values)."""
    if not url.startswith("sim:"):
        raise DeviceError(f"{url!r} is not a sim: URL (sim:SCENARIO[?seed=N&loop=1&speed=1])")
    name, _, query = url[4:].partition("?")
    if not name:
        raise DeviceError(f"{url!r}: missing SCENARIO in sim:SCENARIO (try `cpe sim --list`)")
    return name, {k: _value(v) for k, v in parse_qsl(query, keep_blank_values=True)}


class SimDevice(Device):
    """A scenario served as a :class:`drivers.device.Device` at ``speed`` x real time.

    Keyword options override the URL's query (``seed``, ``loop``, ``speed``,
    ``duration``, scenario parameters).
    """

    def __init__(self, url: str, **options: Any) -> None:
        super().__init__(url)
        name, opts = parse_sim_url(url)
        opts.update(options)
        seed = int(opts.pop("seed", 0))
        loop = opts.pop("loop", True)
        if isinstance(loop, str):
            if loop.lower() not in _TRUE + _FALSE:
                raise DeviceError(f"{url}: loop must be 0 or 1, got {loop!r}")
            loop = loop.lower() in _TRUE
        speed = opts.pop("speed", 1.0)
        if isinstance(speed, str) and speed.lower() == "max":
            speed = None
        elif speed is not None:
            try:
                speed = float(speed)
            except (TypeError, ValueError) as exc:
                raise DeviceError(f"{url}: speed must be a number > 0 or 'max', got {speed!r}") from exc
            if not speed > 0:
                raise DeviceError(f"{url}: speed must be > 0, got {speed}")
        duration = opts.pop("duration", None)
        try:
            self.scenario = build(name, seed=seed, duration_s=None if duration is None else float(duration),
                                  loop=bool(loop), **opts)
        except ConfigurationError as exc:
            raise DeviceError(f"{url}: {exc}") from exc
        self.speed: float | None = speed
        self.loop = bool(loop)
        self._gen = generator(self.scenario, seed)
        self._end_s = None if self.loop else self.scenario.duration_s
        self._queue: collections.deque[tuple[float, bytes]] = collections.deque()
        self._generated_s = 0.0
        self._start: float | None = None
        self._eof = False

    @property
    def eof(self) -> bool:
        return self._eof

    @property
    def config(self) -> dict[str, Any]:
        """The configuration tree that describes the simulated probe."""
        return self.scenario.config

    def _fill(self) -> bool:
        """Generate one more block; False when a finite scenario is done."""
        if self._end_s is not None and self._generated_s >= self._end_s - 1e-9:
            return False
        blk = self._gen.next_block(self._end_s)
        self._queue.extend(zip(blk.t_s.tolist(), blk.frames))
        self._generated_s = self._gen.generated_s
        return True

    def _read_internal(self, timeout: float | None) -> bytes:
        if self._eof:
            return b""
        now = time.monotonic()
        if self._start is None:
            self._start = now
        deadline = None if timeout is None else now + timeout
        out = bytearray()
        while True:
            if not self._queue and not self._fill():
                if not self._queue:
                    if not out:
                        self._eof = True
                    break
            if not self._queue:
                continue
            t_s, frame = self._queue[0]
            if self.speed is None:
                out += frame
                self._queue.popleft()
                if len(out) >= 65536:
                    break
                continue
            due = self._start + t_s / self.speed
            now = time.monotonic()
            if due <= now:
                out += frame
                self._queue.popleft()
                continue
            if out:
                break
            wait = due - now if deadline is None else min(due - now, deadline - now)
            if wait <= 0:
                break
            time.sleep(wait)
            if deadline is not None and time.monotonic() < due and time.monotonic() >= deadline:
                break
        return bytes(out)

    def _write_internal(self, data: bytes) -> None:
        """Host commands: request-info is answered, others ignored."""
        for frame in bytes(data).split(b"\x00"):
            if not frame:
                continue
            try:
                type_, _, _, _ = proto.decode_packet(frame)
            except ProtocolError:
                continue  # a damaged command is ignored, as by the firmware
            if type_ == proto.TYPE_REQUEST_INFO:
                self._gen.request_info()
