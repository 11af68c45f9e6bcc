"""HIL link endpoints: ``udp:HOST:PORT`` / ``tcp:HOST:PORT`` (as PX4's ``simulator_mavlink``)."""
from __future__ import annotations

import socket
from typing import NamedTuple

DEFAULT_SIM_ENDPOINT = "udp:127.0.0.1:4560"  # PX4 SITL's simulator port


class Endpoint(NamedTuple):
    """A HIL (or ground-station) endpoint: protocol, host name or IPv4 address, port."""

    proto: str  # "udp" or "tcp"
    host: str
    port: int

    def __str__(self) -> str:
        return f"{self.proto}:{self.host}:{self.port}"

    def sockaddr(self) -> tuple[str, int]:
        """(IPv4 address, port), resolving a host name once."""
        try:
            infos = socket.getaddrinfo(self.host, self.port, socket.AF_INET,
                                       socket.SOCK_DGRAM if self.proto == "udp" else socket.SOCK_STREAM)
        except socket.gaierror as exc:
            raise LinkError(f"{self}: cannot resolve host {self.host!r}: {exc.strerror}") from None
        return infos[0][4][0], infos[0][4][1]


class LinkError(OSError):
    """A link that cannot be opened (busy port, unresolvable host); the message says which."""


def parse_endpoint(text: str, protos: tuple[str, ...] = ("udp", "tcp")) -> Endpoint:
    """'udp:HOST:PORT' / 'tcp:HOST:PORT' -> Endpoint. Raises ValueError with a clear message."""
    parts = str(text).strip().split(":")
    if len(parts) != 3:
        raise ValueError(f"{text!r}: expected {'|'.join(protos)}:HOST:PORT")
    proto, host, port_s = parts
    proto = proto.lower()
    if proto not in protos:
        raise ValueError(f"{text!r}: protocol must be {' or '.join(protos)}")
    if not host:
        raise ValueError(f"{text!r}: missing host")
    try:
        port = int(port_s)
    except ValueError:
        raise ValueError(f"{text!r}: port must be a number") from None
    if not 1 <= port <= 65535:
        raise ValueError(f"{text!r}: port must be 1..65535")
    return Endpoint(proto, host, port)
