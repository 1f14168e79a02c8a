"""Bosch BMX160 over I2C: register-level driver.

Works with any object with smbus2's ``SMBus`` methods (``read_byte_data``,
``write_byte_data``, ``read_i2c_block_data``, ``write_i2c_block_data``): a
real ``smbus2.SMBus(1)`` or :class:`drivers.fake_bmx160.FakeSMBus`.

Register map used (BMX160 datasheet, shared with the BMI160's accel/gyro):
``CHIP_ID`` 0x00 (0xD8), ``ERR_REG`` 0x02, ``PMU_STATUS`` 0x03 (acc [5:4],
gyr [3:2], mag_if [1:0]), ``DATA`` 0x04-0x17 (mag 0x04-0x0B, gyro x/y/z
0x0C-0x11, accel x/y/z 0x12-0x17, int16 little-endian), ``SENSORTIME``
0x18-0x1A (uint24, 39.0625 us), ``STATUS`` 0x1B (bit7 drdy_acc, bit6
drdy_gyr, bit5 drdy_mag, bit3 foc_rdy), ``TEMPERATURE`` 0x20-0x21 (int16,
0 = 23 degC, 1/512 K), ``FIFO_LENGTH`` 0x22, ``FIFO_DATA`` 0x24, ``ACC_CONF``
0x40, ``ACC_RANGE`` 0x41, ``GYR_CONF`` 0x42, ``GYR_RANGE`` 0x43, ``FOC_CONF``
0x69, ``OFFSET`` 0x71-0x77, ``CMD`` 0x7E (0x11/0x10/0x12 accel
normal/suspend/low-power, 0x15/0x14/0x17 gyro normal/suspend/fast start-up,
0x19/0x18/0x1A mag interface normal/suspend/low-power, 0x03 start FOC,
0xB0 FIFO flush, 0xB6 soft reset).

One burst read of 16 bytes from 0x0C returns gyro, accel, SENSORTIME and
STATUS together (a consistent sample and its time).  The magnetometer (behind
the BMX160's indirect mag interface) is not used by CPE; its interface can be
powered but is not configured.  The FIFO can be used in header mode
(:meth:`BMX160.enable_fifo`, :meth:`BMX160.read_fifo`: regular frames 0x84
accel, 0x88 gyro, 0x8C both; control frames 0x40 skip, 0x44 sensortime,
0x48 input config; 0x80 = empty); the i2c:// transport uses the burst read.

Scale: accel LSB/g and gyro LSB/(deg/s) from :mod:`drivers.protocol`'s
tables.  Errors are :class:`~cpe_service.errors.DeviceError` saying which
sensor and bus and what was read.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

from cpe_service.errors import DeviceError

from .protocol import ACCEL_RANGE_LSB_PER_G, GYRO_RANGE_LSB_PER_DPS

__all__ = [
    "BMX160", "ImuReading", "FifoRead", "SMBusLike", "CHIP_ID_BMX160", "ADDRESSES",
    "accel_odr_code", "gyro_odr_code", "odr_from_code",
]

# registers
REG_CHIP_ID = 0x00
REG_ERR = 0x02
REG_PMU_STATUS = 0x03
REG_DATA_MAG = 0x04
REG_DATA_GYRO = 0x0C
REG_DATA_ACCEL = 0x12
REG_SENSORTIME = 0x18
REG_STATUS = 0x1B
REG_TEMPERATURE = 0x20
REG_FIFO_LENGTH = 0x22
REG_FIFO_DATA = 0x24
REG_FIFO_CONFIG_1 = 0x47  # bit7 gyr_en, bit6 acc_en, bit5 mag_en, bit4 header_en, bit1 time_en
REG_ACC_CONF = 0x40
REG_ACC_RANGE = 0x41
REG_GYR_CONF = 0x42
REG_GYR_RANGE = 0x43
REG_FOC_CONF = 0x69
REG_OFFSET = 0x71  # 0x71-0x73 accel x/y/z, 0x74-0x76 gyro low bits, 0x77 enables + gyro msbs
REG_OFFSET_EN = 0x77
REG_CMD = 0x7E

CMD_ACC_SUSPEND, CMD_ACC_NORMAL, CMD_ACC_LOW_POWER = 0x10, 0x11, 0x12
CMD_GYR_SUSPEND, CMD_GYR_NORMAL, CMD_GYR_FAST_STARTUP = 0x14, 0x15, 0x17
CMD_MAG_SUSPEND, CMD_MAG_NORMAL, CMD_MAG_LOW_POWER = 0x18, 0x19, 0x1A
CMD_START_FOC = 0x03
CMD_FIFO_FLUSH = 0xB0
CMD_SOFT_RESET = 0xB6

STATUS_DRDY_ACC = 0x80
STATUS_DRDY_GYR = 0x40
STATUS_DRDY_MAG = 0x20
STATUS_FOC_RDY = 0x08

CHIP_ID_BMX160 = 0xD8
CHIP_ID_BMI160 = 0xD1
ADDRESSES = (0x68, 0x69)  # SDO low, SDO high

#: PMU_STATUS field values
PMU_SUSPEND, PMU_NORMAL, PMU_LOW_POWER, PMU_FAST_STARTUP = 0, 1, 2, 3
_ACC_POWER = {"suspend": CMD_ACC_SUSPEND, "normal": CMD_ACC_NORMAL, "low_power": CMD_ACC_LOW_POWER}
_GYR_POWER = {"suspend": CMD_GYR_SUSPEND, "normal": CMD_GYR_NORMAL, "fast_startup": CMD_GYR_FAST_STARTUP}
_MAG_POWER = {"suspend": CMD_MAG_SUSPEND, "normal": CMD_MAG_NORMAL, "low_power": CMD_MAG_LOW_POWER}
_PMU_VALUE = {"suspend": PMU_SUSPEND, "normal": PMU_NORMAL, "low_power": PMU_LOW_POWER,
              "fast_startup": PMU_FAST_STARTUP}

BWP_NORMAL = 0x2  # ACC_CONF/GYR_CONF bandwidth: normal filter mode
ACCEL_OFFSET_G_PER_LSB = 0.0039  # OFFSET 0x71-0x73, int8
GYRO_OFFSET_DPS_PER_LSB = 0.061  # OFFSET 0x74-0x76 + msbs, int10
SOFT_RESET_S = 0.015
ACC_STARTUP_S = 0.0038
GYR_STARTUP_S = 0.081
FOC_TIMEOUT_S = 1.0
#: wait after every register write: in suspend mode the chip needs 450 us
#: between writes (datasheet, "register access in suspend mode")
WRITE_DELAY_S = 0.00045


class SMBusLike(Protocol):
    """The smbus2 ``SMBus`` methods this driver uses."""

    def read_byte_data(self, i2c_addr: int, register: int) -> int: ...
    def write_byte_data(self, i2c_addr: int, register: int, value: int) -> None: ...
    def read_i2c_block_data(self, i2c_addr: int, register: int, length: int) -> list[int]: ...
    def write_i2c_block_data(self, i2c_addr: int, register: int, data: list[int]) -> None: ...


def odr_from_code(code: int) -> float:
    """ACC_CONF/GYR_CONF odr field -> Hz (100 Hz * 2^(code - 8))."""
    return 100.0 * 2.0 ** (code - 8)


def _odr_code(odr_hz: float, lo: int, hi: int, what: str) -> int:
    if not odr_hz > 0:
        raise DeviceError(f"{what} output data rate must be > 0 Hz, got {odr_hz}")
    code = 8 + math.log2(odr_hz / 100.0)
    if abs(code - round(code)) > 1e-9 or not lo <= round(code) <= hi:
        rates = ", ".join(f"{odr_from_code(c):g}" for c in range(lo, hi + 1))
        raise DeviceError(f"{what} output data rate {odr_hz:g} Hz is not one of {rates}")
    return int(round(code))


def accel_odr_code(odr_hz: float) -> int:
    """Accel ODR code (normal mode: 12.5 .. 1600 Hz)."""
    return _odr_code(odr_hz, 5, 12, "accelerometer")


def gyro_odr_code(odr_hz: float) -> int:
    """Gyro ODR code (25 .. 3200 Hz)."""
    return _odr_code(odr_hz, 6, 13, "gyroscope")


def _i16(lo: int, hi: int) -> int:
    v = lo | (hi << 8)
    return v - 0x10000 if v & 0x8000 else v


@dataclass(slots=True)
class ImuReading:
    """One burst read: raw int16 LSB (sensor frame), SENSORTIME ticks, the
    STATUS data-ready bits at the time of the read."""

    accel_raw: tuple[int, int, int]
    gyro_raw: tuple[int, int, int]
    sensortime: int
    accel_ready: bool
    gyro_ready: bool


@dataclass(slots=True)
class FifoRead:
    """What one :meth:`BMX160.read_fifo` returned: the samples in order
    (``sensortime`` of each is back-computed from the sensortime frame at
    one output data period per frame, or -1 without one), the sensortime
    frame's value (or None) and the frames the chip dropped on overflow
    (from skip frames)."""

    frames: list[ImuReading]
    sensortime: int | None
    skipped_frames: int


FIFO_CAPACITY = 1024
_FIFO_CHUNK = 32  # SMBus block limit


class BMX160:
    """One BMX160 at ``address`` on ``bus`` (SMBus-like); ``bus_name`` only
    names it in messages.  ``sleep`` waits seconds (default
    :func:`time.sleep`; a fake bus's clock can be passed instead)."""

    def __init__(
        self,
        bus: Any,
        address: int = 0x68,
        bus_name: str | int = "?",
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        self.bus = bus
        self.address = address
        self.bus_name = str(bus_name)
        self._sleep = sleep
        self.chip_id: int | None = None
        self.accel_range = 0x03
        self.gyro_range = 3
        self.odr_hz = 100.0
        self._fifo_partial: list[int] = []  # bytes of a frame cut by the last FIFO read

    @property
    def name(self) -> str:
        return f"BMX160 at 0x{self.address:02x} on bus {self.bus_name}"

    # -- register access -------------------------------------------------------
    def _io_error(self, action: str, exc: OSError) -> DeviceError:
        return DeviceError(f"{self.name}: {action} failed: {exc}")

    def read_register(self, reg: int) -> int:
        try:
            return int(self.bus.read_byte_data(self.address, reg))
        except OSError as exc:
            raise self._io_error(f"read of register 0x{reg:02x}", exc) from exc

    def write_register(self, reg: int, value: int) -> None:
        try:
            self.bus.write_byte_data(self.address, reg, value & 0xFF)
        except OSError as exc:
            raise self._io_error(f"write of 0x{value:02x} to register 0x{reg:02x}", exc) from exc
        self._sleep(WRITE_DELAY_S)

    def read_block(self, reg: int, length: int) -> list[int]:
        try:
            data = list(self.bus.read_i2c_block_data(self.address, reg, length))
        except OSError as exc:
            raise self._io_error(f"read of {length} bytes at 0x{reg:02x}", exc) from exc
        if len(data) != length:
            raise DeviceError(f"{self.name}: read of {length} bytes at 0x{reg:02x} returned {len(data)}")
        return data

    def command(self, cmd: int) -> None:
        """Write ``cmd`` to CMD (0x7E)."""
        self.write_register(REG_CMD, cmd)

    # -- bring-up --------------------------------------------------------------
    def probe(self) -> int:
        """Read CHIP_ID; raises DeviceError unless it is 0xD8."""
        try:
            chip = int(self.bus.read_byte_data(self.address, REG_CHIP_ID))
        except OSError as exc:
            raise DeviceError(f"no BMX160 at 0x{self.address:02x} on bus {self.bus_name}: no answer ({exc})") from exc
        if chip != CHIP_ID_BMX160:
            hint = " (a BMI160: no magnetometer, but not a BMX160)" if chip == CHIP_ID_BMI160 else ""
            raise DeviceError(
                f"no BMX160 at 0x{self.address:02x} on bus {self.bus_name}: CHIP_ID read 0x{chip:02x}, "
                f"expected 0x{CHIP_ID_BMX160:02X}{hint}"
            )
        self.chip_id = chip
        return chip

    def soft_reset(self) -> None:
        """CMD 0xB6: all registers to their defaults, accel and gyro suspended."""
        self.command(CMD_SOFT_RESET)
        self._sleep(SOFT_RESET_S)

    def pmu_status(self) -> tuple[int, int, int]:
        """(accel, gyro, mag interface) power modes from PMU_STATUS (``PMU_*``)."""
        v = self.read_register(REG_PMU_STATUS)
        return (v >> 4) & 3, (v >> 2) & 3, v & 3

    def set_power(self, accel: str = "normal", gyro: str = "normal", mag: str | None = None,
                  timeout_s: float = 0.5) -> None:
        """Set power modes through CMD and wait until PMU_STATUS shows them
        (``accel``: normal/suspend/low_power; ``gyro``: normal/suspend/
        fast_startup; ``mag``: the mag interface, None leaves it)."""
        try:
            steps = [(_ACC_POWER[accel], 0, _PMU_VALUE[accel], ACC_STARTUP_S),
                     (_GYR_POWER[gyro], 1, _PMU_VALUE[gyro], GYR_STARTUP_S)]
            if mag is not None:
                steps.append((_MAG_POWER[mag], 2, _PMU_VALUE[mag], 0.001))
        except KeyError as exc:
            raise DeviceError(f"{self.name}: unknown power mode {exc}") from exc
        for cmd, field, want, startup in steps:
            self.command(cmd)
            self._sleep(startup)
            waited = startup
            while self.pmu_status()[field] != want:
                if waited >= timeout_s:
                    raise DeviceError(
                        f"{self.name}: PMU_STATUS 0x{self.read_register(REG_PMU_STATUS):02x} did not reach "
                        f"{('accel', 'gyro', 'mag')[field]} mode {want} within {timeout_s} s after CMD 0x{cmd:02x}"
                    )
                self._sleep(0.005)
                waited += 0.005
        err = self.read_register(REG_ERR)
        if err & 0x01:
            raise DeviceError(f"{self.name}: ERR_REG 0x{err:02x} reports a chip error after power-up")

    def configure(self, odr_hz: float = 200.0, accel_range: int = 0x03, gyro_range: int = 3) -> None:
        """ACC_CONF/GYR_CONF (normal bandwidth, ``odr_hz``) and ACC_RANGE /
        GYR_RANGE (register codes, as in the protocol's device info);
        verified by reading back."""
        if accel_range not in ACCEL_RANGE_LSB_PER_G:
            raise DeviceError(f"{self.name}: ACC_RANGE code 0x{accel_range:02x} is not one of 0x03, 0x05, 0x08, 0x0c")
        if gyro_range not in GYRO_RANGE_LSB_PER_DPS:
            raise DeviceError(f"{self.name}: GYR_RANGE code {gyro_range} is not one of 0..4")
        writes = [
            (REG_ACC_CONF, (BWP_NORMAL << 4) | accel_odr_code(odr_hz)),
            (REG_ACC_RANGE, accel_range),
            (REG_GYR_CONF, (BWP_NORMAL << 4) | gyro_odr_code(odr_hz)),
            (REG_GYR_RANGE, gyro_range),
        ]
        for reg, value in writes:
            self.write_register(reg, value)
            back = self.read_register(reg)
            if back != value:
                raise DeviceError(f"{self.name}: register 0x{reg:02x} reads 0x{back:02x} after writing 0x{value:02x}")
        if self.read_register(REG_ERR) & 0x40:
            raise DeviceError(f"{self.name}: ERR_REG drop_cmd_err after configuring {odr_hz:g} Hz")
        self.odr_hz = float(odr_hz)
        self.accel_range = accel_range
        self.gyro_range = gyro_range

    def start(self, odr_hz: float = 200.0, accel_range: int = 0x03, gyro_range: int = 3) -> None:
        """Probe, soft reset, configure, accel and gyro to normal mode."""
        self.probe()
        self.soft_reset()
        self.configure(odr_hz, accel_range, gyro_range)
        self.set_power("normal", "normal")

    # -- data ------------------------------------------------------------------
    @property
    def accel_lsb_per_g(self) -> float:
        return ACCEL_RANGE_LSB_PER_G[self.accel_range]

    @property
    def gyro_lsb_per_dps(self) -> float:
        return GYRO_RANGE_LSB_PER_DPS[self.gyro_range]

    def data_ready(self) -> tuple[bool, bool]:
        """(accel, gyro) data-ready bits of STATUS."""
        s = self.read_register(REG_STATUS)
        return bool(s & STATUS_DRDY_ACC), bool(s & STATUS_DRDY_GYR)

    def read(self) -> ImuReading:
        """Burst read 0x0C..0x1B: gyro, accel, SENSORTIME and STATUS at once."""
        b = self.read_block(REG_DATA_GYRO, 16)
        status = b[15]
        return ImuReading(
            accel_raw=(_i16(b[6], b[7]), _i16(b[8], b[9]), _i16(b[10], b[11])),
            gyro_raw=(_i16(b[0], b[1]), _i16(b[2], b[3]), _i16(b[4], b[5])),
            sensortime=b[12] | (b[13] << 8) | (b[14] << 16),
            accel_ready=bool(status & STATUS_DRDY_ACC),
            gyro_ready=bool(status & STATUS_DRDY_GYR),
        )

    def read_sensortime(self) -> int:
        b = self.read_block(REG_SENSORTIME, 3)
        return b[0] | (b[1] << 8) | (b[2] << 16)

    def read_temperature_raw(self) -> int:
        """TEMPERATURE register: int16, 0 = 23 degC, 1/512 K per LSB
        (0x8000 = invalid, e.g. gyro and accel suspended)."""
        b = self.read_block(REG_TEMPERATURE, 2)
        return _i16(b[0], b[1])

    def read_temperature_c(self) -> float:
        raw = self.read_temperature_raw()
        if raw == -0x8000:
            raise DeviceError(f"{self.name}: temperature invalid (0x8000): is the sensor powered?")
        return 23.0 + raw / 512.0

    def fast_offset_compensation(self, accel_g: tuple[int, int, int] = (0, 0, 1), gyro: bool = True,
                                 timeout_s: float = FOC_TIMEOUT_S) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """Fast offset compensation while the sensor rests with its axes at
        ``accel_g`` (each -1, 0 or +1 g) and no rotation: FOC_CONF, CMD
        start_foc, wait for STATUS foc_rdy, enable the offsets.  Returns the
        offsets the chip now adds: accel in g, gyro in deg/s."""
        codes = {0: 3, 1: 1, -1: 2}
        try:
            conf = (0x40 if gyro else 0) | (codes[accel_g[0]] << 4) | (codes[accel_g[1]] << 2) | codes[accel_g[2]]
        except KeyError as exc:
            raise DeviceError(f"{self.name}: FOC targets must be -1, 0 or +1 g, got {accel_g}") from exc
        self.write_register(REG_FOC_CONF, conf)
        self.command(CMD_START_FOC)
        waited = 0.0
        while not self.read_register(REG_STATUS) & STATUS_FOC_RDY:
            if waited >= timeout_s:
                raise DeviceError(f"{self.name}: fast offset compensation did not finish within {timeout_s} s")
            self._sleep(0.01)
            waited += 0.01
        en = self.read_register(REG_OFFSET_EN)
        self.write_register(REG_OFFSET_EN, en | 0x40 | (0x80 if gyro else 0))
        return self.offsets()

    def offsets(self) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """Offset registers: accel (g) and gyro (deg/s)."""
        b = self.read_block(REG_OFFSET, 7)
        acc = tuple((v - 256 if v & 0x80 else v) * ACCEL_OFFSET_G_PER_LSB for v in b[:3])
        gyr = []
        for k in range(3):
            raw = b[3 + k] | (((b[6] >> (2 * k)) & 3) << 8)
            gyr.append((raw - 1024 if raw & 0x200 else raw) * GYRO_OFFSET_DPS_PER_LSB)
        return acc, tuple(gyr)  # type: ignore[return-value]

    # -- FIFO (header mode) ----------------------------------------------------
    def enable_fifo(self, accel: bool = True, gyro: bool = True, sensortime: bool = True) -> None:
        """FIFO in header mode with the chosen sensors (and a sensortime frame
        when read to empty), then flush it."""
        value = (0x80 if gyro else 0) | (0x40 if accel else 0) | 0x10 | (0x02 if sensortime else 0)
        self.write_register(REG_FIFO_CONFIG_1, value)
        self.command(CMD_FIFO_FLUSH)
        self._fifo_partial = []

    def fifo_length(self) -> int:
        """Bytes in the FIFO (FIFO_LENGTH, 11 bits)."""
        b = self.read_block(REG_FIFO_LENGTH, 2)
        return b[0] | ((b[1] & 0x07) << 8)

    def read_fifo(self) -> FifoRead:
        """Read the FIFO to empty (FIFO_LENGTH bytes plus the sensortime frame,
        in SMBus blocks of 32) and parse its header-mode frames.  A frame cut
        by the end of the read is kept and completed by the next read."""
        length = self.fifo_length()
        data = list(self._fifo_partial)
        self._fifo_partial = []
        need = length + 4 if length else 0
        while need > 0:
            n = min(_FIFO_CHUNK, need)
            data += self.read_block(REG_FIFO_DATA, n)
            need -= n
        return self._parse_fifo(data)

    def _parse_fifo(self, b: list[int]) -> FifoRead:
        frames: list[ImuReading] = []
        sensortime = None
        skipped = 0
        i = 0
        n = len(b)
        while i < n:
            h = b[i]
            if h == 0x80:  # over-read: the FIFO is empty
                break
            if h & 0xC0 == 0x80:  # regular frame: <mag><gyr><acc> in bits 4..2
                mag, gyr, acc = bool(h & 0x10), bool(h & 0x08), bool(h & 0x04)
                size = 8 * mag + 6 * gyr + 6 * acc
                if i + 1 + size > n:
                    self._fifo_partial = b[i:]
                    break
                j = i + 1 + 8 * mag
                g = (_i16(b[j], b[j + 1]), _i16(b[j + 2], b[j + 3]), _i16(b[j + 4], b[j + 5])) if gyr else (0, 0, 0)
                j += 6 * gyr
                a = (_i16(b[j], b[j + 1]), _i16(b[j + 2], b[j + 3]), _i16(b[j + 4], b[j + 5])) if acc else (0, 0, 0)
                frames.append(ImuReading(a, g, -1, acc, gyr))
                i += 1 + size
            elif h in (0x40, 0x44, 0x48):  # skip (1), sensortime (3), input config (1)
                size = 3 if h == 0x44 else 1
                if i + 1 + size > n:
                    self._fifo_partial = b[i:]
                    break
                if h == 0x44:
                    sensortime = b[i + 1] | (b[i + 2] << 8) | (b[i + 3] << 16)
                elif h == 0x40:
                    skipped += b[i + 1]
                i += 1 + size
            else:
                raise DeviceError(f"{self.name}: FIFO frame header 0x{h:02x} at byte {i} is not a header-mode "
                                  "frame (is the FIFO in header mode? call enable_fifo())")
        if sensortime is not None and frames:
            # samples lie on the ODR grid of SENSORTIME: the last one at or
            # before the sensortime frame, the others one period apart
            ticks = max(1, int(round(25600.0 / self.odr_hz)))
            last_t = sensortime - sensortime % ticks
            last = len(frames) - 1
            for k, f in enumerate(frames):
                f.sensortime = (last_t - (last - k) * ticks) & 0xFFFFFF
        return FifoRead(frames, sensortime, skipped)
