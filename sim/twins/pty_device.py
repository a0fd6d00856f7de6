"""The device end of a pseudo-terminal, found by the driver at a stable path that can be re-plugged.

The twin holds the master side and its own copy of the slave, so the pty lives until the twin
unplugs it, whoever opens or closes the slave. With a ``link_path`` the slave is published as a
symlink that :meth:`PtyDevice.plug` re-points at each new pty, like a USB adapter re-enumerating.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import tty


class PtyDevice:
    """The device end of a pseudo-terminal: write the device's bytes, read the host's commands."""

    def __init__(self, link_path: str | os.PathLike[str] | None = None) -> None:
        self._link_path = os.fspath(link_path) if link_path is not None else None
        self._master: int | None = None
        self._slave: int | None = None
        self._slave_name = ""
        self._wakeup: asyncio.Future[None] | None = None
        self._plugged = asyncio.Event()
        self.overflowed_bytes = 0

    @property
    def path(self) -> str:
        """Where the driver opens the port: the symlink if one was asked for, else the slave."""
        return self._link_path or self._slave_name

    @property
    def plugged(self) -> bool:
        """Whether a pty is currently open."""
        return self._master is not None

    def plug(self) -> str:
        """Open a fresh pty (unplugging any current one) and return :attr:`path`."""
        self.unplug()
        master, slave = os.openpty()
        tty.setraw(slave)  # no echo, no CR/LF translation before the driver sets its own mode
        os.set_blocking(master, False)
        self._master, self._slave, self._slave_name = master, slave, os.ttyname(slave)
        if self._link_path is not None:
            temporary = f"{self._link_path}.new"
            with contextlib.suppress(FileNotFoundError):
                os.unlink(temporary)
            os.symlink(self._slave_name, temporary)
            os.replace(temporary, self._link_path)
        self._plugged.set()
        return self.path

    def ensure_plugged(self) -> str:
        """Plug a pty unless one is open; return :attr:`path` (a twin's port on first use)."""
        if not self.plugged:
            self.plug()
        return self.path

    def unplug(self) -> None:
        """Close the pty: the driver's next read of the slave fails with EIO."""
        master, slave = self._master, self._slave
        self._master = self._slave = None
        self._plugged.clear()
        if self._wakeup is not None:
            asyncio.get_running_loop().remove_reader(master)
            _resolve(self._wakeup)
        for fd in (master, slave):
            if fd is not None:
                os.close(fd)

    def send(self, data: bytes) -> None:
        """Write ``data`` as the device would: never waiting, lost if nobody is listening."""
        if self._master is None:
            return
        try:
            written = os.write(self._master, data)
        except BlockingIOError:
            written = 0
        self.overflowed_bytes += len(data) - written

    async def receive(self) -> bytes:
        """Wait for and return the next bytes the host wrote (waiting out any unplugged time)."""
        loop = asyncio.get_running_loop()
        while True:
            master = self._master
            if master is None:
                await self._plugged.wait()
                continue
            try:
                data = os.read(master, 4096)
            except BlockingIOError:
                data = b""
            if data:
                return data
            self._wakeup = loop.create_future()
            loop.add_reader(master, _resolve, self._wakeup)
            try:
                await self._wakeup
            finally:
                if self._master == master:
                    loop.remove_reader(master)
                self._wakeup = None


def _resolve(waiter: asyncio.Future[None]) -> None:
    if not waiter.done():
        waiter.set_result(None)
