"""I2C transport: BMX160s read directly (Linux boards), re-encoded as CPE
protocol packets so that everything downstream -- decoding, recording,
replay -- is the same as for the probe's serial stream.

URL grammar
-----------
``i2c://BUS[?addr=0x68,0x69&odr=200&accel_range=4&gyro_range=250&foc=0&serial=NAME]``

- ``BUS``: the bus number (``1`` -> ``/dev/i2c-1``, opened with smbus2, which
  is imported only then) or ``fake`` (two :mod:`drivers.fake_bmx160` sensors
  at rest: a demo and test backend).
- ``addr``: sensor addresses in sensor order (S0, S1); default
  ``0x68,0x69``.  Every listed sensor must answer with CHIP_ID 0xD8.
- ``odr``: output data rate, Hz (25 .. 1600, powers of two times 100);
  default 200.
- ``accel_range``: +-g (2, 4, 8, 16); default 4.  ``gyro_range``: +-deg/s
  (125, 250, 500, 1000, 2000); default 250.
- ``foc``: ``1`` runs fast offset compensation at start (the probe must rest
  with each sensor's z axis up and not move); default 0.
- ``serial``: the serial string of the device info packet; default
  ``I2C-BUS``.

Keyword options of :func:`drivers.open_device`: ``bus`` (an SMBus-like
object to use instead of opening BUS), ``clock`` (seconds, default
:func:`time.monotonic`) and ``sleep`` (default :func:`time.sleep`) -- the
fake bus's :class:`~drivers.fake_bmx160.FakeClock` can drive both.

Stream produced: a device info packet at start, every 5 s and on request
(host command 0x90; 0x91 sets the output data rate), an IMU packet per new
sample of each sensor (``t_us`` = host time since open, flags from the
data-ready bits, saturation, and an overrun flag when SENSORTIME shows missed
samples), a status packet at start, on change and every second (a sensor
that stops answering sets its "not responding" bit; it is retried every
second).  Temperature is read once a second per sensor.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from typing import Any
from urllib.parse import parse_qs

from cpe_service.errors import DeviceError

from . import protocol as P
from .bmx160 import BMX160, ImuReading
from .device import Device

__all__ = ["I2cDevice", "parse_i2c_url"]

log = logging.getLogger(__name__)

ACCEL_G_TO_CODE = {2: 0x03, 4: 0x05, 8: 0x08, 16: 0x0C}
GYRO_DPS_TO_CODE = {2000: 0, 1000: 1, 500: 2, 250: 3, 125: 4}
DEVICE_INFO_INTERVAL_S = 5.0
STATUS_INTERVAL_S = 1.0
TEMPERATURE_INTERVAL_S = 1.0
RETRY_INTERVAL_S = 1.0
FW_VERSION = 0x0100  # "firmware" 1.0: this host-side encoder
_OPTIONS = ("addr", "odr", "accel_range", "gyro_range", "foc", "serial")


def parse_i2c_url(url: str) -> dict[str, Any]:
    """``i2c://BUS?...`` -> {bus, addr (list), odr, accel_range (code),
    gyro_range (code), foc (bool), serial}; DeviceError saying what is wrong."""
    if not url.startswith("i2c://"):
        raise DeviceError(f"{url!r}: expected i2c://BUS[?addr=0x68,0x69&odr=200&accel_range=4&gyro_range=250]")
    rest = url[len("i2c://") :]
    bus, _, query = rest.partition("?")
    if not bus or not (bus.isdigit() or bus == "fake"):
        raise DeviceError(f"{url!r}: BUS must be a bus number (1 for /dev/i2c-1) or 'fake', got {bus!r}")
    params = {k: v[-1] for k, v in parse_qs(query, keep_blank_values=True).items()}
    unknown = set(params) - set(_OPTIONS)
    if unknown:
        raise DeviceError(f"{url!r}: unknown option(s) {', '.join(sorted(unknown))}; accepted: {', '.join(_OPTIONS)}")
    try:
        addrs = [int(a, 0) for a in params.get("addr", "0x68,0x69").split(",") if a.strip()]
        odr = float(params.get("odr", "200"))
        accel_g = int(params.get("accel_range", "4"))
        gyro_dps = int(params.get("gyro_range", "250"))
    except ValueError as exc:
        raise DeviceError(f"{url!r}: {exc}") from exc
    if not 1 <= len(addrs) <= 2 or len(set(addrs)) != len(addrs) or any(not 0x03 <= a <= 0x77 for a in addrs):
        raise DeviceError(f"{url!r}: addr must list one or two distinct 7-bit addresses (e.g. 0x68,0x69)")
    if accel_g not in ACCEL_G_TO_CODE:
        raise DeviceError(f"{url!r}: accel_range must be one of 2, 4, 8, 16 (g), got {accel_g}")
    if gyro_dps not in GYRO_DPS_TO_CODE:
        raise DeviceError(f"{url!r}: gyro_range must be one of 125, 250, 500, 1000, 2000 (deg/s), got {gyro_dps}")
    foc = params.get("foc", "0").lower()
    if foc not in ("0", "1", "true", "false"):
        raise DeviceError(f"{url!r}: foc must be 0 or 1, got {foc!r}")
    serial = params.get("serial", f"I2C-{bus}")
    if len(serial.encode("ascii", "replace")) > 16:
        raise DeviceError(f"{url!r}: serial must be at most 16 ASCII characters")
    return {
        "bus": bus, "addr": addrs, "odr": odr, "accel_range": ACCEL_G_TO_CODE[accel_g],
        "gyro_range": GYRO_DPS_TO_CODE[gyro_dps], "foc": foc in ("1", "true"), "serial": serial,
    }


class _Sensor:
    """Per-sensor polling state."""

    def __init__(self, index: int, chip: BMX160) -> None:
        self.index = index
        self.chip = chip
        self.ok = True
        self.last_sensortime: int | None = None
        self.temp_raw = 0
        self.next_temp = 0.0
        self.next_retry = 0.0


class I2cDevice(Device):
    """BMX160s on an I2C bus as a CPE protocol byte stream (module docstring)."""

    def __init__(
        self,
        url: str,
        bus: Any = None,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
        baudrate: int | None = None,
    ) -> None:
        """``baudrate`` is ignored (accepted so callers can pass serial
        options to any URL)."""
        super().__init__(url)
        cfg = parse_i2c_url(url)
        self._clock = clock
        self._sleep = sleep
        self._owns_bus = bus is None
        if bus is None:
            bus = self._open_bus(cfg["bus"], clock)
        self.bus = bus
        self.odr_hz = cfg["odr"]
        self.accel_range = cfg["accel_range"]
        self.gyro_range = cfg["gyro_range"]
        self.serial = cfg["serial"]
        self._seq = 0
        self._decoder = P.Decoder()  # host commands written to us
        self.sensors = [_Sensor(i, BMX160(bus, a, cfg["bus"], sleep=sleep)) for i, a in enumerate(cfg["addr"])]
        try:
            for s in self.sensors:
                s.chip.start(self.odr_hz, self.accel_range, self.gyro_range)
                if cfg["foc"]:
                    s.chip.fast_offset_compensation((0, 0, 1), gyro=True)
        except DeviceError:
            self._close_internal()
            raise
        self._t0 = clock()
        self._error_bits = 0
        self._out = bytearray()
        self._emit_device_info()
        self._emit_status()
        now = clock()
        self._next_info = now + DEVICE_INFO_INTERVAL_S
        self._next_status = now + STATUS_INTERVAL_S

    @staticmethod
    def _open_bus(name: str, clock: Callable[[], float]) -> Any:
        if name == "fake":
            from .fake_bmx160 import demo_bus

            return demo_bus(clock)
        try:
            import smbus2
        except ImportError as exc:
            raise DeviceError("i2c:// needs smbus2: pip install 'cpe[i2c]'") from exc
        try:
            return smbus2.SMBus(int(name))
        except OSError as exc:
            raise DeviceError(f"cannot open I2C bus {name} (/dev/i2c-{name}): {exc}") from exc

    # -- packet production -----------------------------------------------------
    def _t_us(self, now: float) -> int:
        return int(round((now - self._t0) * 1e6))

    def _next_seq(self) -> int:
        seq = self._seq
        self._seq += 1
        return seq

    def _emit_device_info(self) -> None:
        chips = [s.chip.chip_id or 0 for s in self.sensors] + [0]
        self._out += P.encode_device_info(
            self._next_seq(), self._t_us(self._clock()), fw_version=FW_VERSION, serial=self.serial,
            accel_range=self.accel_range, gyro_range=self.gyro_range, odr_mhz=int(round(self.odr_hz * 1000)),
            chip_id_s0=chips[0], chip_id_s1=chips[1], encoder_ticks_per_m=0,
        )

    def _emit_status(self) -> None:
        self._out += P.encode_status(self._next_seq(), self._t_us(self._clock()), self._error_bits)

    def _set_sensor_ok(self, s: _Sensor, ok: bool, why: str = "") -> None:
        if ok == s.ok:
            return
        s.ok = ok
        bit = P.STATUS_S0_NOT_RESPONDING if s.index == 0 else P.STATUS_S1_NOT_RESPONDING
        self._error_bits = (self._error_bits & ~bit) | (0 if ok else bit)
        if ok:
            log.warning("sensor %d (%s) answers again", s.index, s.chip.name)
        else:
            log.warning("sensor %d not responding: %s", s.index, why)
        self._emit_status()

    def _sample(self, s: _Sensor, r: ImuReading, now: float) -> None:
        flags = (P.FLAG_ACCEL_VALID if r.accel_ready else 0) | (P.FLAG_GYRO_VALID if r.gyro_ready else 0)
        if any(v in (32767, -32768) for v in r.accel_raw):
            flags |= P.FLAG_ACCEL_SATURATED
        if s.last_sensortime is not None:
            step = (r.sensortime - s.last_sensortime) & 0xFFFFFF
            if step * P.SENSORTIME_US_PER_LSB > 1.5e6 / self.odr_hz:
                flags |= P.FLAG_OVERRUN  # a sample was missed between two reads
        s.last_sensortime = r.sensortime
        self._out += P.encode_imu(
            self._next_seq(), self._t_us(now), s.index, flags, r.accel_raw, r.gyro_raw, s.temp_raw, r.sensortime
        )

    def _poll(self) -> None:
        now = self._clock()
        for s in self.sensors:
            if not s.ok and now < s.next_retry:
                continue
            try:
                if not s.ok:
                    s.chip.start(self.odr_hz, self.accel_range, self.gyro_range)
                    s.last_sensortime = None
                if now >= s.next_temp:
                    s.temp_raw = s.chip.read_temperature_raw()
                    s.next_temp = now + TEMPERATURE_INTERVAL_S
                r = s.chip.read()
            except DeviceError as exc:
                s.next_retry = now + RETRY_INTERVAL_S
                self._set_sensor_ok(s, False, str(exc))
                continue
            self._set_sensor_ok(s, True)
            if r.accel_ready or r.gyro_ready:
                self._sample(s, r, now)
        if now >= self._next_status:
            self._next_status = now + STATUS_INTERVAL_S
            self._emit_status()
        if now >= self._next_info:
            self._next_info = now + DEVICE_INFO_INTERVAL_S
            self._emit_device_info()

    # -- Device seam -------------------------------------------------------------
    def _read_internal(self, timeout: float | None) -> bytes:
        start = self._clock()
        poll_s = 0.25 / self.odr_hz
        while True:
            self._poll()
            if self._out:
                data = bytes(self._out)
                self._out.clear()
                return data
            if timeout is not None and self._clock() - start >= timeout:
                return b""
            self._sleep(poll_s)

    def _write_internal(self, data: bytes) -> None:
        for rec in self._decoder.feed(data):
            if isinstance(rec, P.RequestInfo):
                self._emit_device_info()
            elif isinstance(rec, P.SetOdr):
                odr = rec.odr_mhz / 1000.0
                try:
                    for s in self.sensors:
                        s.chip.configure(odr, self.accel_range, self.gyro_range)
                except DeviceError as exc:
                    log.warning("set ODR %.3f Hz refused: %s", odr, exc)
                    for s in self.sensors:  # restore the previous rate
                        s.chip.configure(self.odr_hz, self.accel_range, self.gyro_range)
                    continue
                self.odr_hz = odr
                for s in self.sensors:
                    s.last_sensortime = None
                self._emit_device_info()

    def _close_internal(self) -> None:
        if self._owns_bus:
            try:
                self.bus.close()
            except OSError as exc:
                log.debug("closing I2C bus: %s", exc)
