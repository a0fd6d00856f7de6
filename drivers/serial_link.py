"""A serial port used from asyncio: non-blocking reads and writes, reopened when it disappears.

pyserial opens and configures the port (``timeout=0``, ``write_timeout=0``); the event loop's
``add_reader``/``add_writer`` wait for the descriptor, so nothing blocks and no thread runs.
The link owns the health states in :data:`drivers.common.LINK_STATES`.
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
import select
import termios

import serial

from drivers.common import LINK_STATES, DriverHealth

_READ_CHUNK = 4096
_OPEN_FAILURES = {
    errno.ENOENT: "no such port",
    errno.ENODEV: "no such port",
    errno.ENXIO: "no such port",
    errno.EACCES: "permission denied (the daemon's user needs the port's group, e.g. dialout)",
    errno.EPERM: "permission denied (the daemon's user needs the port's group, e.g. dialout)",
    errno.EBUSY: "busy (another program has it open)",
}


def open_failure(exc: BaseException) -> str:
    """Why a port did not open, in a few words (pyserial keeps the OS errno)."""
    reason = _OPEN_FAILURES.get(getattr(exc, "errno", None) or 0)
    return reason if reason is not None else str(exc)


class SerialLink:
    """A serial port read and written without blocking the event loop, reopened with backoff when it disappears."""  # noqa: E501

    def __init__(
        self,
        port: str,
        baudrate: int,
        *,
        health: DriverHealth,
        bytesize: int = 8,
        parity: str = "N",
        stopbits: float = 1,
        backoff_initial_s: float = 0.1,
        backoff_max_s: float = 5.0,
        stall_timeout_s: float | None = None,
    ) -> None:
        if backoff_initial_s <= 0 or backoff_max_s < backoff_initial_s:
            raise ValueError(
                f"backoff needs 0 < initial <= max, got {backoff_initial_s} and {backoff_max_s} s"
            )
        self.port = port
        self.health = health
        self._settings = {
            "baudrate": baudrate,
            "bytesize": bytesize,
            "parity": parity,
            "stopbits": stopbits,
        }
        self._backoff_initial_s = backoff_initial_s
        self._backoff_max_s = backoff_max_s
        self._stall_timeout_s = stall_timeout_s
        self._serial: serial.Serial | None = None
        self._backoff_s = backoff_initial_s
        self._next_attempt = 0.0
        self._closed = False
        self._waiters: set[asyncio.Future[None]] = set()

    @property
    def is_open(self) -> bool:
        """Whether the port is currently open."""
        return self._serial is not None

    async def read(self) -> bytes:
        """Return the next chunk of bytes, waiting (and reopening the port) as long as it takes.

        One reader at a time (one task owns the link's input).

        I/O errors never escape: the port is marked disconnected and reopened with exponential
        backoff. Raises ``ConnectionError`` only once :meth:`close` has been called.
        """
        while True:
            if self._closed:
                raise ConnectionError(f"{self.port}: link closed")
            ser = self._serial
            if ser is None:
                delay = self._next_attempt - asyncio.get_running_loop().time()
                if delay > 0:
                    await self._sleep_or_wake(delay)
                else:
                    self._try_open()
                continue
            try:
                data = ser.read(_READ_CHUNK)
            except (serial.SerialException, OSError) as exc:
                self._drop(exc)
                continue
            if data:
                if self.health.state in LINK_STATES:
                    self.health.state = "ok"
                return data
            if not await self._wait_io(ser, writable=False, timeout=self._stall_timeout_s):
                self.health.state = "stalled"

    async def write(self, data: bytes) -> None:
        """Write all of ``data``; raises ``ConnectionError`` if the port is currently closed.

        A closed port is reopened first when its backoff has elapsed; a write that fails marks
        the link disconnected and raises ``ConnectionError``.
        """
        if self._closed:
            raise ConnectionError(f"{self.port}: link closed")
        if self._serial is None and asyncio.get_running_loop().time() >= self._next_attempt:
            self._try_open()
        view = memoryview(data)
        while view:
            ser = self._serial
            if ser is None:
                raise ConnectionError(f"{self.port}: port is not open ({self.health.last_error})")
            try:
                # pyserial's zero-timeout write spins on EAGAIN, so only write when there is room.
                if not select.select([], [ser.fileno()], [], 0)[1]:
                    await self._wait_io(ser, writable=True, timeout=None)
                    continue
                written = ser.write(view)
            except (serial.SerialException, OSError) as exc:
                self._drop(exc)
                raise ConnectionError(f"{self.port}: write failed: {exc}") from exc
            view = view[written:]

    async def close(self) -> None:
        """Close the port for good; a pending or later :meth:`read` raises ``ConnectionError``."""
        self._closed = True
        self._close_port()
        self.health.connected = False

    def _try_open(self) -> None:
        loop = asyncio.get_running_loop()
        ser = None
        try:
            # opened at a standard rate, then set to the configured one: pyserial re-applies
            # a tty's current speed when it opens it, and a custom one left by the last
            # opener (SBUS's 100 kBd) is then refused with EINVAL, so a restarted daemon
            # could never open its RC receiver again
            ser = serial.Serial(self.port, timeout=0, write_timeout=0,
                                **{**self._settings, "baudrate": 9600})
            ser.baudrate = self._settings["baudrate"]
        except (serial.SerialException, OSError, ValueError, termios.error) as exc:
            if ser is not None:
                with contextlib.suppress(serial.SerialException, OSError, termios.error):
                    ser.close()
            self.health.connected = False
            self.health.state = "disconnected"
            self.health.last_error = f"{self.port}: {open_failure(exc)}"
            self._next_attempt = loop.time() + self._backoff_s
            self._backoff_s = min(2 * self._backoff_s, self._backoff_max_s)
            return
        self._serial = ser
        self._backoff_s = self._backoff_initial_s
        self.health.connected = True
        self.health.state = "starting"

    def _drop(self, exc: BaseException) -> None:
        """Forget a port that failed: mark health, count a reconnect, schedule the reopen."""
        self._close_port()
        self.health.connected = False
        self.health.state = "disconnected"
        self.health.reconnects += 1
        self.health.last_error = f"{self.port}: {exc}"
        self._next_attempt = asyncio.get_running_loop().time() + self._backoff_s

    def _close_port(self) -> None:
        ser, self._serial = self._serial, None
        if ser is None:
            return
        loop = asyncio.get_running_loop()
        with contextlib.suppress(serial.SerialException, OSError, ValueError):
            fd = ser.fileno()
            loop.remove_reader(fd)
            loop.remove_writer(fd)
        with contextlib.suppress(serial.SerialException, OSError):
            ser.close()
        for waiter in self._waiters:  # a read or write waiting on this port re-checks its state
            _resolve(waiter)

    async def _sleep_or_wake(self, delay: float) -> None:
        waiter = asyncio.get_running_loop().create_future()
        self._waiters.add(waiter)
        try:
            async with asyncio.timeout(delay):
                await waiter
        except TimeoutError:
            pass
        finally:
            self._waiters.discard(waiter)

    async def _wait_io(self, ser: serial.Serial, *, writable: bool, timeout: float | None) -> bool:
        """Wait until ``ser`` is readable (or writable); False if ``timeout`` elapsed first."""
        loop = asyncio.get_running_loop()
        fd = ser.fileno()
        waiter = loop.create_future()
        self._waiters.add(waiter)
        if writable:
            add, remove = loop.add_writer, loop.remove_writer
        else:
            add, remove = loop.add_reader, loop.remove_reader
        add(fd, _resolve, waiter)
        try:
            async with asyncio.timeout(timeout):
                await waiter
        except TimeoutError:
            return False
        finally:
            if self._serial is ser:
                remove(fd)
            self._waiters.discard(waiter)
        return True


def _resolve(waiter: asyncio.Future[None]) -> None:
    if not waiter.done():
        waiter.set_result(None)
