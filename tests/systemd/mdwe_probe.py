"""Run mavsdk 4.1 + numpy with W^X enforced by the kernel (PR_SET_MDWE), as MemoryDenyWriteExecute=
does for the unit. Exit 0: everything worked; 3: the kernel has no PR_SET_MDWE; other: failure."""

import asyncio
import ctypes
import mmap
import socket
import sys
import threading

PR_SET_MDWE, PR_MDWE_REFUSE_EXEC_GAIN = 65, 1
libc = ctypes.CDLL(None, use_errno=True)
if libc.prctl(PR_SET_MDWE, PR_MDWE_REFUSE_EXEC_GAIN, 0, 0, 0) != 0:
    sys.exit(3)

# 1. W^X really is enforced now: a writable+executable mapping is refused.
try:
    mmap.mmap(-1, 4096, prot=mmap.PROT_READ | mmap.PROT_WRITE | mmap.PROT_EXEC)
    print("W+X mapping was allowed: MDWE not in force")
    sys.exit(4)
except PermissionError:
    pass

# 2. ctypes callbacks (what mavsdk's binding uses for every subscription).
CMP = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.POINTER(ctypes.c_int), ctypes.POINTER(ctypes.c_int))
arr = (ctypes.c_int * 4)(3, 1, 4, 2)
libc.qsort(arr, 4, ctypes.sizeof(ctypes.c_int), CMP(lambda a, b: a[0] - b[0]))
assert list(arr) == [1, 2, 3, 4]

# 3. numpy, including BLAS.
import numpy as np

a = np.arange(400.0).reshape(20, 20)
assert np.isfinite(np.linalg.norm(a @ a.T))

# 4. mavsdk discovers an autopilot (native thread -> ctypes callback -> Python).
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from pymavlink.dialects.v20 import common as mavlink2

with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]

stop = threading.Event()


def heartbeats() -> None:
    out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    while not stop.wait(0.1):
        msg = mav.heartbeat_encode(mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4, 0, 0, mavlink2.MAV_STATE_STANDBY)
        out.sendto(msg.pack(mav), ("127.0.0.1", port))
    out.close()


async def main() -> bool:
    cfg = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
    async with Mavsdk(cfg) as m:
        await m.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await m.first_autopilot(10.0)
        if system is None:
            return False
        # a subscription is delivered by a ctypes callback from MAVSDK's own thread
        telemetry = TelemetryAsync(system)
        gen = telemetry.subscribe_armed()
        armed = await asyncio.wait_for(gen.__anext__(), 10.0)
        await gen.aclose()
        print("armed via subscription:", armed)
        return armed is False


t = threading.Thread(target=heartbeats, daemon=True)
t.start()
try:
    found = asyncio.run(main())
finally:
    stop.set()
    t.join(2)
print("autopilot found" if found else "no autopilot")
sys.exit(0 if found else 5)
