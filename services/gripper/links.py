"""The byte links to the hand's two controllers: a serial device, or ``tcp:HOST:PORT``.

A serial device (an RS232 adapter, or a pseudo-terminal) goes through pyserial; TCP (a
serial-to-Ethernet bridge, the SDH's own TCP port, an emulator) through a plain socket. A
read returns what has come, waiting at most the link's timeout for the first byte (so
nothing, on a quiet line); a link that is gone (unplugged, its peer closed it) raises
:class:`LinkError`.
"""

import contextlib
import socket
from typing import Any, Protocol


class LinkError(RuntimeError):
    """The link cannot be opened, or it went away."""


class ByteLink(Protocol):
    spec: str

    def read(self, size: int = 4096) -> bytes: ...

    def write(self, data: bytes) -> None: ...

    def discard_input(self) -> None: ...

    def close(self) -> None: ...


def tcp_address(spec: str) -> tuple[str, int] | None:
    """(host, port) of ``tcp:HOST:PORT``; None for a device path."""
    if not spec.startswith("tcp:"):
        return None
    host, _, port = spec[4:].rpartition(":")
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"a TCP link is tcp:HOST:PORT, got {spec!r}")
    return host, int(port)


def open_link(spec: str, baudrate: int = 115200, timeout_s: float = 0.1) -> ByteLink:
    if not spec:
        raise ValueError("a link needs a serial device or tcp:HOST:PORT")
    address = tcp_address(spec)
    if address is not None:
        return TcpLink(spec, address, timeout_s)
    return SerialLink(spec, baudrate, timeout_s)


class SerialLink:
    def __init__(self, spec: str, baudrate: int, timeout_s: float) -> None:
        try:
            import serial
        except ImportError as error:
            raise LinkError("a serial link needs pyserial: pip install pyserial") from error
        self.spec = spec
        self._errors: tuple[type[BaseException], ...] = (serial.SerialException, OSError)
        try:
            self.port: Any = serial.Serial(
                spec, baudrate=baudrate, timeout=timeout_s, write_timeout=1.0
            )
        except self._errors as error:
            raise LinkError(f"cannot open {spec}: {error}") from error

    def read(self, size: int = 4096) -> bytes:
        try:
            first = self.port.read(1)
            if not first:
                return b""
            waiting = min(self.port.in_waiting, size - 1)
            return bytes(first) + (bytes(self.port.read(waiting)) if waiting > 0 else b"")
        except self._errors as error:
            raise LinkError(f"{self.spec}: {error}") from error

    def write(self, data: bytes) -> None:
        try:
            self.port.write(data)
            self.port.flush()
        except self._errors as error:
            raise LinkError(f"{self.spec}: {error}") from error

    def discard_input(self) -> None:
        try:
            self.port.reset_input_buffer()
        except self._errors as error:
            raise LinkError(f"{self.spec}: {error}") from error

    def close(self) -> None:
        with contextlib.suppress(*self._errors):
            self.port.close()


class TcpLink:
    def __init__(self, spec: str, address: tuple[str, int], timeout_s: float) -> None:
        self.spec = spec
        try:
            self.sock = socket.create_connection(address, timeout=max(timeout_s, 1.0))
        except OSError as error:
            raise LinkError(f"cannot connect to {spec}: {error}") from error
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.sock.settimeout(timeout_s)

    def read(self, size: int = 4096) -> bytes:
        try:
            data = self.sock.recv(size)
        except TimeoutError:
            return b""
        except OSError as error:
            raise LinkError(f"{self.spec}: {error}") from error
        if not data:
            raise LinkError(f"{self.spec}: the peer closed the connection")
        return data

    def write(self, data: bytes) -> None:
        try:
            self.sock.sendall(data)
        except OSError as error:
            raise LinkError(f"{self.spec}: {error}") from error

    def discard_input(self) -> None:
        timeout = self.sock.gettimeout()
        self.sock.settimeout(0.0)
        try:
            while self.sock.recv(65536):
                pass
            raise LinkError(f"{self.spec}: the peer closed the connection")
        except (BlockingIOError, TimeoutError):
            pass
        except OSError as error:
            raise LinkError(f"{self.spec}: {error}") from error
        finally:
            self.sock.settimeout(timeout)

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self.sock.close()
