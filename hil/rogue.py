"""A rogue node on the bus for `hil soak --rogue`: forged and replayed joint commands
(docs/security.md)."""

from __future__ import annotations

import numpy as np

import canlink


def rogue_main(bus_spec: str, profile: str, seed: int, stop, ready, counts) -> None:
    """A rogue node on the bus: forges joint commands, replays recorded ones.

    It knows the wire contract and the E2E scheme (both public) but not the SecOC key. After
    every ROGUE_EVERY-th SYNC it sends (1) a forged JOINT_CMD for that cycle, continuing the
    genuine E2E counter, with a valid CRC and every joint target moved by 5 degrees, and (2) a
    replay of a genuine command recorded about 50 cycles earlier, byte for byte.
    """
    from binascii import crc_hqx

    import can

    contract = canlink.load_contract(profile=profile)
    bus = canlink.open_bus(bus_spec, fd=contract.is_fd)
    sync = contract.groups["sync"][0]
    cmd = contract.groups["command"][0]  # fd: one frame; classic: the first of three
    lay, ids = cmd.layout, bytes((cmd.frame_id & 0xFF, cmd.frame_id >> 8))
    q_idx = [li for li, f, _ in cmd.arrays if f == "q"]
    rng = np.random.default_rng([seed, 0x0106E])
    shift = int(round(np.radians(5.0) * 180 * 209 / np.pi))
    recorded: list[bytes] = []
    last_cmd = None
    n_sync = 0
    ready.set()
    try:
        while not stop.is_set():
            msg = bus.recv(timeout=0.1)
            if msg is None or msg.is_error_frame:
                continue
            if msg.arbitration_id == cmd.frame_id and len(msg.data) == cmd.length:
                data = bytes(msg.data)
                if crc_hqx(ids, crc_hqx(data[2:], 0xFFFF)) == data[0] | (data[1] << 8):
                    last_cmd = data
                    recorded.append(data)
                    del recorded[:-64]
                continue
            if msg.arbitration_id != sync.frame_id or len(msg.data) != sync.length:
                continue
            n_sync += 1
            if n_sync % ROGUE_EVERY or last_cmd is None:
                continue
            k = sync.layout.unpack(bytes(msg.data))[sync.cycle_index]
            vals = list(lay.unpack(last_cmd))
            vals[cmd.cnt_index] = (vals[cmd.cnt_index] + 1) & 0xFF
            if cmd.cycle_index is not None:
                vals[cmd.cycle_index] = k
            else:
                vals[cmd.tag_index] = k % cmd.tag_modulus
            sign = int(rng.choice((-1, 1)))
            for li in q_idx:
                vals[li] = int(np.clip(vals[li] + sign * shift, lay.lo[li], lay.hi[li]))
            data = lay.pack(vals)
            crc = crc_hqx(ids, crc_hqx(bytes(data[2:]), 0xFFFF))
            data[0], data[1] = crc & 0xFF, crc >> 8
            frames = [bytes(data)]
            if len(recorded) >= 50:
                frames.append(recorded[-50])
            for i, d in enumerate(frames):
                bus.send(
                    can.Message(
                        arbitration_id=cmd.frame_id,
                        data=d,
                        is_extended_id=False,
                        is_fd=contract.is_fd,
                        bitrate_switch=contract.is_fd,
                    )
                )
                counts[i] += 1
    finally:
        bus.shutdown()


ROGUE_EVERY = 10
"""The rogue node acts after every 10th SYNC (100 forged + 100 replayed frames/s at 1 kHz)."""
