#!/usr/bin/env python3
"""Container healthchecks: exit 0 when every check given holds, 1 with the reason otherwise.

    dino-healthcheck listening PORT   something accepts TCP connections on 127.0.0.1:PORT
    dino-healthcheck connected PORT   this container has an established TCP connection to PORT
    dino-healthcheck process NAME     a process named NAME runs in this container
Checks can be chained: dino-healthcheck connected 7447 process chromium
"""
import os
import socket
import sys


def listening(port: str) -> bool:
    try:
        with socket.create_connection(("127.0.0.1", int(port)), timeout=3):
            return True
    except OSError:
        return False


def connected(port: str) -> bool:
    want = f"{int(port):04X}"
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            with open(table) as f:
                rows = f.read().splitlines()[1:]
        except OSError:
            continue
        for row in rows:
            fields = row.split()
            # fields[2] is the remote address:port in hex, fields[3] the state (01: established)
            if fields[2].rsplit(":", 1)[1] == want and fields[3] == "01":
                return True
    return False


def process(name: str) -> bool:
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            with open(f"/proc/{pid}/comm") as f:
                if f.read().strip() == name:
                    return True
        except OSError:
            continue
    return False


CHECKS = {"listening": listening, "connected": connected, "process": process}


def main(argv: list[str]) -> int:
    if not argv or len(argv) % 2 or any(k not in CHECKS for k in argv[::2]):
        print(__doc__.strip(), file=sys.stderr)
        return 2
    for check, arg in zip(argv[::2], argv[1::2]):
        if not CHECKS[check](arg):
            print(f"unhealthy: {check} {arg} does not hold")
            return 1
    print("healthy")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
