"""A python-can-remote server on loopback with a python-can virtual bus inside:
the embedded default bus that lets two processes share one CAN bus on a machine
with no CAN hardware and no SocketCAN.

    python -m abs_hil.remote_server [--port 0]     prints "port N" once listening
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading

from can_remote import RemoteServer

from abs_common.process import die_with_parent

HOST = "127.0.0.1"   # loopback only
CHANNEL = "abs-hil"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m abs_hil.remote_server", description=__doc__)
    parser.add_argument("--port", type=int, default=0, help="TCP port on 127.0.0.1 (0: any free one)")
    args = parser.parse_args(argv)
    logging.getLogger("can_remote").setLevel(logging.WARNING)
    server = RemoteServer(host=HOST, port=args.port, interface="virtual", channel=CHANNEL,
                          receive_own_messages=False)
    stop = threading.Event()

    def _stop(signum, frame):
        stop.set()
        threading.Thread(target=server.shutdown, daemon=True).start()

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    die_with_parent()          # a child of abs-hil run ends with it
    print(f"port {server.server_port}", flush=True)
    try:
        server.serve_forever(poll_interval=0.1)
    finally:
        server.server_close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
