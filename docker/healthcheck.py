"""HEALTHCHECK of the emulator image: the lab channel answers `status` with `ok: true`.

Exit 0 when it does, 1 otherwise (refused, timed out, `ok: false`, closed).
"""

import os
import socket
import sys

import msgpack

request = {"op": "status", "id": 1}
if os.environ.get("INERVE_LAB_TOKEN"):
    request["token"] = os.environ["INERVE_LAB_TOKEN"]
try:
    with socket.create_connection(("127.0.0.1", int(os.environ.get("LAB_PORT") or 50010)), 2) as s:
        s.settimeout(2)
        s.sendall(msgpack.packb(request, use_bin_type=True))
        unpacker = msgpack.Unpacker(raw=False, strict_map_key=False)
        while chunk := s.recv(65536):
            unpacker.feed(chunk)
            for reply in unpacker:
                if isinstance(reply, dict) and reply.get("id") == 1:
                    ok = reply.get("ok") is True
                    print("ok" if ok else f"lab: {reply.get('error')}")
                    sys.exit(0 if ok else 1)
except OSError as exc:
    print(f"lab: {exc}")
sys.exit(1)
