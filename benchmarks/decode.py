"""Decoder throughput: decoded CPE protocol packets per second on one core.

Run: ``python benchmarks/decode.py [--packets N]``.  Prints a table; the goal is
>= 200,000 packets/s (the device's maximum is 2 x 1600 IMU packets/s).
"""

from __future__ import annotations

import argparse
import gc
import time

import numpy as np

from drivers.protocol import Decoder, encode_device_info, encode_encoder, encode_imu_batch


def _stream(n: int, seed: int = 0) -> bytes:
    """A realistic stream: device info, then n IMU packets (two sensors,
    noisy gravity at +-4 g, small gyro), an encoder packet every 20."""
    rng = np.random.default_rng(seed)
    accel = np.array([0, 0, 8192]) + rng.normal(0, 20, (n, 3))
    gyro = rng.normal(0, 5, (n, 3))
    seq = np.arange(1, n + 1)
    imu = encode_imu_batch(seq, seq * 2500, seq % 2, 3, accel.round(), gyro.round(), 4096, seq * 64)
    head = encode_device_info(0, 0, serial="BENCH", accel_range=0x05)
    return head + imu + b"".join(encode_encoder(0, i, 0, i) for i in range(n // 20))


def _measure(data: bytes, chunk: int, repeat: int) -> tuple[float, int]:
    best = float("inf")
    count = 0
    for _ in range(repeat):
        dec = Decoder()
        t0 = time.perf_counter()
        if chunk >= len(data):
            count = len(dec.feed(data))
        else:
            count = 0
            for i in range(0, len(data), chunk):
                count += len(dec.feed(data[i : i + chunk]))
        best = min(best, time.perf_counter() - t0)
    return best, count


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--packets", type=int, default=100_000)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    data = _stream(args.packets)
    print(f"stream: {len(data)} bytes; best of {args.repeat}")
    print(f"{'chunk size':>12} {'packets':>9} {'seconds':>9} {'packets/s':>12} {'MB/s':>7}")
    rows = [(64, False), (4096, False), (65536, False), (len(data), False), (len(data), True)]
    for chunk, no_gc in rows:
        if no_gc:
            gc.disable()  # shows what the cyclic GC costs when 100k records stay alive
        try:
            secs, n = _measure(data, chunk, args.repeat)
        finally:
            gc.enable()
        label = ("all, no gc" if no_gc else "all") if chunk == len(data) else str(chunk)
        print(f"{label:>12} {n:>9} {secs:>9.3f} {n / secs:>12,.0f} {len(data) / secs / 1e6:>7.1f}")
    print("(one core; 'chunk size' bytes per Decoder.feed call, records dropped after each call;")
    print(" 'all' keeps every record of the 3.7 MB stream alive, which makes the cyclic GC work)")


if __name__ == "__main__":
    main()
