"""A fake microcontroller LED driver speaking the light controller's serial protocol.

    python -m tools.fake_devices.led_driver --leds 156 --banks 2 [--record FILE] [faults...]

Prints the pty path it serves on, then answers PING, SET_TIMEOUT, SET_LEVELS,
LIGHTS_OFF and ROTATE exactly as README.md specifies: one ACK per request,
sent once the LEDs have latched; a resent request (same seq) is ACKed again
but not applied twice; the watchdog turns everything off when the host is
silent for longer than SET_TIMEOUT. Faults for tests:

  --drop-ack K        do not ACK the K-th SET_LEVELS the first time it arrives
  --corrupt-reply K   flip a byte of the K-th reply (its CRC fails)
  --garbage-every K   send random bytes before every K-th reply
  --vanish-after K    disappear (close the pty) after the K-th SET_LEVELS
  --latch-ms MS       time to latch new levels before the ACK
"""

from __future__ import annotations

import argparse
import os
import struct
import time

import numpy as np

from lightstage.nodes.light_controller import protocol as P
from .pty_device import PtyDevice


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--leds", type=int, default=156)
    ap.add_argument("--banks", type=int, default=2)
    ap.add_argument("--name", default="fake-led-driver")
    ap.add_argument("--record", help="write the received requests and state changes here (JSON)")
    ap.add_argument("--drop-ack", type=int, action="append", default=[])
    ap.add_argument("--corrupt-reply", type=int, action="append", default=[])
    ap.add_argument("--garbage-every", type=int, default=0)
    ap.add_argument("--vanish-after", type=int, default=0)
    ap.add_argument("--latch-ms", type=float, default=1.0)
    args = ap.parse_args(argv)

    dev = PtyDevice(args.record)
    reader = P.FrameReader()
    levels = np.zeros((args.banks, args.leds), np.uint16)
    watchdog_ms = 0
    last_frame = time.monotonic()
    last_applied_seq = None
    set_levels_count = 0
    dropped: set[int] = set()
    replies = 0
    rng = np.random.default_rng(1)
    dev.announce()

    def reply(frame_type: int, seq: int, payload: bytes) -> None:
        nonlocal replies
        replies += 1
        data = P.encode_frame(frame_type, seq, payload)
        if args.garbage_every and replies % args.garbage_every == 0:
            dev.write(rng.integers(1, 256, 23, dtype=np.uint8).tobytes())  # no zero: it must not look like framing
        if replies in args.corrupt_reply:
            b = bytearray(data)
            b[len(b) // 2] ^= 0x5A  # line noise: the CRC (or the COBS structure) no longer checks
            data = bytes(b)
            dev.event("corrupted_reply", seq=seq)
        dev.write(data)

    while dev.running:
        data = dev.read(0.01)
        now = time.monotonic()
        if watchdog_ms and levels.any() and (now - last_frame) * 1000 > watchdog_ms:
            levels[:] = 0
            dev.event("watchdog_off")
        if not data:
            continue
        for frame in reader.feed(data):
            last_frame = time.monotonic()
            if frame.type == P.PING:
                reply(P.PONG, frame.seq, struct.pack("<BHB", P.VERSION, args.leds, args.banks) + args.name.encode())
            elif frame.type == P.SET_TIMEOUT:
                (watchdog_ms,) = struct.unpack("<H", frame.payload)
                dev.event("set_timeout", ms=watchdog_ms)
                reply(P.ACK, frame.seq, struct.pack("<HB", frame.seq, 0))
            elif frame.type == P.SET_LEVELS:
                try:
                    bank, bits, lv = P.parse_set_levels(frame.payload)
                except P.ProtocolError as exc:
                    reply(P.ERROR, frame.seq, struct.pack("<HB", frame.seq, 4) + str(exc).encode())
                    continue
                if len(lv) != args.leds or bank >= args.banks:
                    reply(P.ERROR, frame.seq, struct.pack("<HB", frame.seq, 5) +
                          f"{len(lv)} levels for bank {bank}; driver has {args.leds} x {args.banks}".encode())
                    continue
                duplicate = frame.seq == last_applied_seq
                if not duplicate:
                    set_levels_count += 1
                    levels[bank] = lv
                    last_applied_seq = frame.seq
                    dev.event("levels", seq=frame.seq, bank=bank, bits=bits, levels=lv.tolist())
                    time.sleep(args.latch_ms / 1000)
                else:
                    dev.event("duplicate", seq=frame.seq)
                if set_levels_count in args.drop_ack and set_levels_count not in dropped and not duplicate:
                    dropped.add(set_levels_count)
                    dev.event("dropped_ack", seq=frame.seq)
                    continue
                reply(P.ACK, frame.seq, struct.pack("<HB", frame.seq, 0))
                if args.vanish_after and set_levels_count >= args.vanish_after:
                    dev.vanish()
            elif frame.type == P.LIGHTS_OFF:
                levels[:] = 0
                dev.event("off", seq=frame.seq)
                reply(P.ACK, frame.seq, struct.pack("<HB", frame.seq, 0))
            elif frame.type == P.ROTATE:
                (centideg,) = struct.unpack("<h", frame.payload)
                dev.event("rotate", deg=centideg / 100)
                reply(P.ACK, frame.seq, struct.pack("<HB", frame.seq, 0))
            else:
                reply(P.ERROR, frame.seq, struct.pack("<HB", frame.seq, 3) + b"unknown type")
    dev.event("exit", bad_frames=reader.bad_frames, discarded_bytes=reader.discarded_bytes)
    os._exit(0)


if __name__ == "__main__":
    main()
