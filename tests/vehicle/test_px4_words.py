"""The vehicle boundary's part of issue 15, over real MAVSDK against a scripted MAVLink peer:
PX4's status texts are kept, chunked ones put together (its arming refusal explains a refused arm), and our STATUSTEXT goes
out from our component through MAVSDK's server_utility, cut to STATUSTEXT's 50 characters."""

from __future__ import annotations

import asyncio
import time

from pymavlink.dialects.v20 import common as m

from daemon.service.app import arm_refusal_reason
from daemon.vehicle.link import CommandError, LinkConfig, Vehicle
from tests.vehicle.fakepx4 import POSCTL, FakePx4, free_udp_port

DENIED = "Arming denied: Resolve system health failures first"


class TalkingPx4(FakePx4):
    """Says why it refuses an arm (a STATUSTEXT just before the ack, as PX4 sends its texts) and
    records the STATUSTEXTs it receives."""

    def __post_init__(self) -> None:
        super().__post_init__()
        self.texts_in: list[tuple[int, int, int, str]] = []

    def _handle(self, msg: m.MAVLink_message) -> None:
        if msg.get_type() == "STATUSTEXT":
            text = msg.text if isinstance(msg.text, str) else msg.text.decode()
            self.texts_in.append((msg.get_srcSystem(), msg.get_srcComponent(), msg.severity, text))
            return
        if msg.get_type() == "COMMAND_LONG" and msg.command == 400 and 400 in self.refuse:
            # 51 characters: two chunks with one id, as PX4 sends it ("...firs" + "t")
            for seq in range(2):
                self.send(m.MAVLink_statustext_message(m.MAV_SEVERITY_CRITICAL, DENIED[50 * seq:50 * seq + 50].encode(), 7, seq))
        super()._handle(msg)


async def _until(pred, timeout_s: float = 10.0) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return True
        await asyncio.sleep(0.02)
    return pred()


def test_px4_texts_explain_a_refused_arm_and_our_texts_go_out_from_component_195():
    port = free_udp_port()

    async def main():
        with TalkingPx4(port, custom_mode=POSCTL, refuse={400}) as px4:
            v = Vehicle(LinkConfig(url=f"udpin://127.0.0.1:{port}", rate_hz=50.0, system_timeout_s=2.0, command_timeout_s=1.0))
            await v.start()
            try:
                assert await _until(lambda: v.connected and v.heartbeat.get()[0] is not None)
                t0 = time.monotonic()
                try:
                    await v.arm()
                    raise AssertionError("arm accepted")
                except CommandError as e:
                    assert e.result == "COMMAND_DENIED"
                assert await _until(lambda: v.px4_texts_since(t0))
                assert v.px4_texts_since(t0) == [DENIED]
                assert v.arm_problems() == (DENIED,)  # the newest arming text stands for PX4's reason
                assert arm_refusal_reason("COMMAND_DENIED", v.px4_texts_since(t0)) == f"{DENIED} (COMMAND_DENIED)"
                assert arm_refusal_reason("TIMEOUT", []) == "TIMEOUT"

                assert v.send_status_text("critical", "offboardd: position stale -> Hold")
                long = "offboardd: " + "x" * 80
                assert v.send_status_text("info", long)
                assert await _until(lambda: len(px4.texts_in) >= 2)
                assert px4.texts_in[0] == (1, 195, m.MAV_SEVERITY_CRITICAL, "offboardd: position stale -> Hold")
                assert px4.texts_in[1][2:] == (m.MAV_SEVERITY_INFO, long[:50])
            finally:
                await v.close()

    asyncio.run(main())
