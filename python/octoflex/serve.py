"""Where the viewer serves: the address checked before the server starts, and the warning
printed when it is reachable beyond this machine."""

from __future__ import annotations

import ipaddress
import socket

from .errors import InputError


def is_loopback(host: str) -> bool:
    """True when ``host`` is reachable only from this machine (127.0.0.0/8, ::1, localhost)."""
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        try:
            infos = socket.getaddrinfo(host, None)
        except OSError:
            return False
        return bool(infos) and all(ipaddress.ip_address(i[4][0].split("%")[0]).is_loopback for i in infos)


def exposure_warning(host: str, port: int) -> str | None:
    """The line printed when serving beyond loopback (None on loopback): the viewer has no
    authentication, and every browser that connects can drag the body and change the
    material, the solver and the time step."""
    if is_loopback(host):
        return None
    return (f"octoflex: warning: serving on {host}:{port}, beyond this machine: anyone who can reach this port controls the "
            "simulation (drags the body, changes the material, the solver and the time step, resets it); the viewer has no "
            "password. Serve on the default --host 127.0.0.1 and reach it through an SSH tunnel (ssh -L) unless every machine "
            "that can reach the port is trusted")


def check_address(host: str, port: int) -> None:
    """Refuses, before the server starts, an address this machine cannot serve on (viser
    would otherwise try 1000 ports and leave a viewer that serves nothing). A port in use
    is not refused: the viewer takes the next free one."""
    if not 0 <= int(port) <= 65535:
        raise InputError(f"--port must be 0..65535, got {port}")
    try:
        infos = socket.getaddrinfo(host, 0, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
    except OSError as e:
        raise InputError(f"--host {host!r} is not an address of this machine ({e.strerror or e}): use 127.0.0.1 (this machine only) "
                         "or 0.0.0.0 (every interface)") from None
    last = None
    for family, kind, proto, _, addr in infos:
        with socket.socket(family, kind, proto) as s:
            try:
                s.bind((addr[0], 0) + tuple(addr[2:]))
                return
            except OSError as e:
                last = e
    raise InputError(f"--host {host!r}: cannot serve on it ({last.strerror if last else 'no address'}): give an address of this "
                     "machine, 127.0.0.1 (this machine only) or 0.0.0.0 (every interface)")
