"""An attacker on the chair's bus, as a process of its own (``python -m tests.vcan.attacker``).

It knows the DBC and the E2E scheme (CRC and alive counter are no secret) but not the
keys of the authenticated profile. For ``--seconds`` wall seconds it listens, and every
few milliseconds it sends, per message it forges, a frame that continues the counter it
last saw on the bus (the right counter): e-stop *released* states, e-stop resets and
velocity commands (``--v`` m/s, drive enable, manual mode). With ``--replay`` it also
re-sends the newest authenticated frame of each kind it captured (a replay). Prints one
JSON line: what it sent.
"""

from __future__ import annotations

import argparse
import json
import threading
import time
from collections import Counter

import can

from paretochair.drivers.codec import Codec
from paretochair.drivers.messages import EStopReset, EStopState, EStopSwitch, Mode, VelocityCommand

#: The plain E2E messages it forges, and the authenticated ones it replays.
FORGED = ("EStopState", "EStopReset", "VelocityCommand")
REPLAYED = ("EStopStateAuth", "EStopResetAuth", "VelocityCommandAuth")
#: The E2E alive counter's range (0..14).
COUNTER_MODULO = 15


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--channel", required=True)
    parser.add_argument("--seconds", type=float, required=True, help="wall seconds to attack")
    parser.add_argument("--v", type=float, default=0.3, help="forged forward speed, m/s")
    parser.add_argument("--period", type=float, default=0.005, help="wall s between bursts")
    parser.add_argument("--replay", action="store_true", help="also replay captured frames")
    args = parser.parse_args()
    codec = Codec()
    ids = {m: codec.protocol.message(m).frame_id for m in (*FORGED, *REPLAYED)}
    names = {ident: name for name, ident in ids.items()}
    counters: dict[str, int] = {}
    captured: dict[str, can.Message] = {}
    lock = threading.Lock()
    sent: Counter[str] = Counter()
    values: dict[str, EStopState | EStopReset | VelocityCommand] = {
        "EStopState": EStopState(EStopSwitch.RELEASED),
        "EStopReset": EStopReset(),
        "VelocityCommand": VelocityCommand(args.v, 0.0, Mode.MANUAL, True),
    }
    with can.Bus(interface="socketcan", channel=args.channel) as bus:
        stop = threading.Event()

        def listen() -> None:
            while not stop.is_set():
                msg = bus.recv(0.1)
                if msg is None or msg.is_error_frame:
                    continue
                name = names.get(msg.arbitration_id)
                if name is None:
                    continue
                with lock:
                    if name in FORGED and len(msg.data) > 1:
                        counters[name] = msg.data[1] & 0x0F
                    else:
                        captured[name] = msg

        reader = threading.Thread(target=listen, daemon=True)
        reader.start()
        end = time.monotonic() + args.seconds
        while time.monotonic() < end:
            frames: list[tuple[str, can.Message]] = []
            with lock:
                for name, value in values.items():
                    counter = (counters.get(name, 0) + 1) % COUNTER_MODULO
                    counters[name] = counter
                    _, data = codec.encode(value, counter=counter)
                    frame = can.Message(arbitration_id=ids[name], data=data, is_extended_id=False)
                    frames.append((name, frame))
                if args.replay:
                    frames += [(f"{n} replayed", m) for n, m in captured.items()]
            for what, frame in frames:
                try:
                    bus.send(frame, timeout=0.01)
                    sent[what] += 1
                except can.CanError:
                    sent[f"{what} failed"] += 1
            time.sleep(args.period)
        stop.set()
        reader.join(2)
    print(json.dumps({"sent": dict(sent)}), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
