"""The operator's stop: a deadman (hold to run) that the control loop checks every cycle.

:class:`Deadman` is what the backend asks, once a cycle, :meth:`Deadman.check`: None while the
operator holds the button and the device is alive, else the reason to stop (the backend then
latches an operator stop: damping, zero torque, exit motor mode). It stops the run when

* the button is released (hold-to-run),
* the device is gone (unplugged: the read fails with ENODEV; a closed terminal),
* its reader shows no sign of life for ``heartbeat_timeout_s`` (a stalled or dead thread, a
  device that stopped answering): every pass of the reader's loop is a heartbeat.

The devices (:class:`EvdevDeadman`, :class:`KeyboardDeadman`) run one reader thread each and
only report to the :class:`Deadman`; :meth:`EvdevDeadman.poll_once` is one pass of that loop,
so a test can drive it deterministically.

Once the motors are enabled the control loop reads the device itself: the backend calls
:meth:`Deadman.poll_in_loop`, the reader thread stops, and every :meth:`Deadman.check` first
makes one non-blocking pass (``poll_once(0)``, one ``select`` call). A release then stops the
motors at the next cycle whatever the threads do. In a thread, the reader can be starved: coming
back from ``select`` it must take the GIL, and a loop that gives the GIL up and takes it back
every few microseconds (bus queue calls) can keep it for seconds (CPython's convoy effect;
measured: an unpaced loop held it 5 s); only the heartbeat limit would stop the motors then.
The thread is kept for the wait before enabling (:meth:`Deadman.wait_armed` sleeps).

``EvdevDeadman`` reads a Linux input device (a gamepad: ``/dev/input/by-id/...-event-joystick``)
through python-evdev: key events ``EV_KEY`` (type 1) of the configured button, value 1 =
pressed, 2 = auto-repeat (held), 0 = released (``linux/input-event-codes.h``). Any object with
``fileno()``, ``read()`` (an iterable of events with ``type``, ``code``, ``value``; raising
``BlockingIOError`` when none is pending), ``active_keys()`` and ``close()`` can stand in for
the device: :class:`SimulatedInputDevice` injects events through exactly that interface (no
``/dev/uinput`` needed).

``KeyboardDeadman`` is the bench fallback on the controlling terminal (cbreak mode): ``g``
arms (the motors may run), any other key stops, the terminal going away stops. A terminal sends
no "key up", so this is an arm/stop switch, not hold-to-run: use it on the bench only.
"""
from __future__ import annotations

import errno
import os
import re
import select
import threading
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from ..errors import ScitdogError
from .can.timing import MONOTONIC, Clock

__all__ = ["Deadman", "EvdevDeadman", "KeyboardDeadman", "SimulatedInputDevice", "InputEvent", "EV_KEY",
           "EV_SYN", "button_code", "open_deadman"]

EV_SYN, EV_KEY = 0x00, 0x01          # linux/input-event-codes.h
#: buttons by name (linux/input-event-codes.h), for machines without python-evdev
_BUTTONS = {"BTN_SOUTH": 0x130, "BTN_A": 0x130, "BTN_EAST": 0x131, "BTN_B": 0x131, "BTN_NORTH": 0x133,
            "BTN_X": 0x133, "BTN_WEST": 0x134, "BTN_Y": 0x134, "BTN_TL": 0x136, "BTN_TR": 0x137,
            "BTN_TL2": 0x138, "BTN_TR2": 0x139, "BTN_SELECT": 0x13A, "BTN_START": 0x13B, "BTN_TRIGGER": 0x120,
            "BTN_THUMB": 0x121, "KEY_SPACE": 57, "KEY_ENTER": 28}
EVDEV_HINT = "python-evdev is needed for --deadman evdev: pip install 'scitdog[hw]' (Linux only)"


def button_code(name: str | int) -> int:
    """The key code of a button name (``BTN_TR`` = 0x137) or a number."""
    if isinstance(name, int):
        return name
    if name.isdigit():
        return int(name)
    if name in _BUTTONS:
        return _BUTTONS[name]
    try:
        from evdev import ecodes
    except ImportError:
        raise ScitdogError(f"unknown button {name!r} (known without evdev: {', '.join(_BUTTONS)}; {EVDEV_HINT})") \
            from None
    code = ecodes.ecodes.get(name)
    if not isinstance(code, int):
        raise ScitdogError(f"unknown button {name!r} (a linux/input-event-codes.h name such as BTN_TR)")
    return code


class Deadman:
    """The state the control loop checks (module docstring). Thread-safe: devices call
    :meth:`held`, :meth:`heartbeat`, :meth:`gone` from their reader threads."""

    def __init__(self, heartbeat_timeout_s: float = 0.1, *, clock: Clock = MONOTONIC, name: str = "deadman"):
        if not heartbeat_timeout_s > 0:
            raise ValueError("heartbeat_timeout_s must be > 0")
        self.name = name
        self.clock = clock
        self.timeout_ns = int(round(heartbeat_timeout_s * 1e9))
        self._lock = threading.Lock()
        self._held = False
        self._gone: str | None = None
        self._last_beat_ns: int | None = None
        self.released_at_ns: int | None = None     # when the device reported the release
        self.stopped_at_ns: int | None = None      # when check() first returned a reason
        self.device: Any = None
        #: one non-blocking pass of the device, made by check() once the loop reads it
        #: (:meth:`poll_in_loop`); None while a reader thread (or a test) feeds this deadman
        self.poller: Callable[[float], bool] | None = None

    # ---- device side
    def held(self, is_held: bool, t_ns: int | None = None) -> None:
        t = self.clock.now_ns() if t_ns is None else t_ns
        with self._lock:
            if self._held and not is_held:
                self.released_at_ns = t
            self._held = bool(is_held)
            self._last_beat_ns = t

    def heartbeat(self, t_ns: int | None = None) -> None:
        t = self.clock.now_ns() if t_ns is None else t_ns
        with self._lock:
            self._last_beat_ns = t

    def gone(self, reason: str) -> None:
        with self._lock:
            if self._gone is None:
                self._gone = reason
                self.released_at_ns = self.clock.now_ns()

    # ---- control side
    def poll_in_loop(self) -> bool:
        """From now on :meth:`check` reads the device (one non-blocking pass) instead of its
        reader thread, which is stopped (module docstring). False, and nothing changes, when
        there is no running reader thread (a test driving passes by hand) or it did not stop."""
        dev = self.device
        return dev is not None and dev.hand_over()

    def check(self, now_ns: int | None = None) -> str | None:
        """None: the motors may run. Else why they must stop (latched by the caller)."""
        poll = self.poller
        if poll is not None:
            poll(0.0)
        now = self.clock.now_ns() if now_ns is None else now_ns
        with self._lock:
            if self._gone is not None:
                reason = f"{self.name}: {self._gone}"
            elif not self._held:
                reason = f"{self.name} released"
            elif self._last_beat_ns is None or now - self._last_beat_ns > self.timeout_ns:
                age = "never" if self._last_beat_ns is None else f"{(now - self._last_beat_ns) / 1e6:.0f} ms ago"
                reason = f"{self.name}: no heartbeat from its reader (last {age}, limit {self.timeout_ns / 1e6:.0f} ms)"
            else:
                return None
        if self.stopped_at_ns is None:
            self.stopped_at_ns = now
        return reason

    def wait_armed(self, timeout_s: float, *, sleep: Callable[[float], None] | None = None,
                   on_wait: Callable[[], None] | None = None) -> str | None:
        """Wait until :meth:`check` passes (the operator holds the button) or ``timeout_s``;
        None when armed, else the last reason. ``on_wait`` is called once when waiting starts."""
        t_end = self.clock.now_ns() + int(timeout_s * 1e9)
        nap = sleep or self.clock.sleep
        reason = self.check()
        if reason is not None and on_wait is not None:
            on_wait()
        while reason is not None:
            if self.clock.now_ns() >= t_end:
                return reason
            nap(0.005)
            reason = self.check()
        self.stopped_at_ns = None
        return None

    def close(self) -> None:
        dev = self.device
        if dev is not None:
            dev.stop()


@dataclass(frozen=True)
class InputEvent:
    """An input event as python-evdev gives it (the fields read here)."""

    type: int
    code: int
    value: int


class SimulatedInputDevice:
    """An evdev device for tests and dry runs: events injected through the interface the reader
    uses on a real one (a pipe makes ``select`` wake; :meth:`unplug` makes the next read fail
    with ENODEV, as the kernel does)."""

    def __init__(self, held_keys: tuple[int, ...] = ()):
        self._r, self._w = os.pipe()
        os.set_blocking(self._r, False)
        self._events: deque[InputEvent] = deque()
        self._keys = set(held_keys)
        self._unplugged = False
        self._lock = threading.Lock()
        self.closed = False

    def inject(self, type: int, code: int, value: int) -> None:
        with self._lock:
            self._events.append(InputEvent(type, code, value))
            if type == EV_KEY:
                (self._keys.add if value else self._keys.discard)(code)
        os.write(self._w, b"x")

    def press(self, code: int) -> None:
        self.inject(EV_KEY, code, 1)
        self.inject(EV_SYN, 0, 0)

    def release(self, code: int) -> None:
        self.inject(EV_KEY, code, 0)
        self.inject(EV_SYN, 0, 0)

    def unplug(self) -> None:
        self._unplugged = True
        os.write(self._w, b"x")

    def fileno(self) -> int:
        return self._r

    def read(self):
        try:
            os.read(self._r, 4096)
        except BlockingIOError:
            pass
        if self._unplugged:
            raise OSError(errno.ENODEV, "No such device")
        with self._lock:
            if not self._events:
                raise BlockingIOError(errno.EAGAIN, "Resource temporarily unavailable")
            out = list(self._events)
            self._events.clear()
        return out

    def active_keys(self) -> list[int]:
        if self._unplugged:
            raise OSError(errno.ENODEV, "No such device")
        with self._lock:
            return sorted(self._keys)

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            os.close(self._r)
            os.close(self._w)


class _Reader:
    """One reader thread calling ``poll_once`` until stopped."""

    def __init__(self, deadman: Deadman, period_s: float):
        self.deadman = deadman
        self.period_s = period_s
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        deadman.device = self

    def poll_once(self, timeout_s: float) -> bool:  # pragma: no cover - overridden
        raise NotImplementedError

    def start(self) -> None:
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name=f"{self.deadman.name}-reader", daemon=True)
            self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            if not self.poll_once(self.period_s):
                return

    def hand_over(self) -> bool:
        """Stop the thread and let :meth:`Deadman.check` make the passes (module docstring).
        False when no thread runs or it did not stop within 1 s (then it keeps reading: two
        readers of one device could apply its events out of order)."""
        t = self._thread
        if t is None or self.deadman.poller is not None:
            return False
        self._stop.set()
        t.join(1.0)
        if t.is_alive():
            self._stop.clear()
            return False
        self._thread = None
        self.deadman.poller = self.poll_once
        return True

    def stop(self) -> None:
        self._stop.set()
        if self.deadman.poller == self.poll_once:
            self.deadman.poller = None
        if self._thread is not None:
            self._thread.join(1.0)
            self._thread = None


class EvdevDeadman(_Reader):
    """Hold-to-run on an evdev device (module docstring). ``device``: a python-evdev
    ``InputDevice`` or anything with the same interface; ``button``: the key code held."""

    def __init__(self, deadman: Deadman, device, button: int, *, period_s: float = 0.01):
        super().__init__(deadman, period_s)
        self.device = device
        self.button = int(button)
        try:
            deadman.held(self.button in device.active_keys())
        except OSError as e:
            deadman.gone(f"device unreadable ({e})")

    def poll_once(self, timeout_s: float) -> bool:
        """One pass: wait up to ``timeout_s`` for events, apply them, heartbeat. False once
        the device is gone (the reader stops)."""
        try:
            ready, _, _ = select.select([self.device], [], [], timeout_s)
            if ready:
                for ev in self.device.read():
                    if ev.type == EV_KEY and ev.code == self.button:
                        self.deadman.held(ev.value != 0)
            self.deadman.heartbeat()
            return True
        except BlockingIOError:
            self.deadman.heartbeat()
            return True
        except OSError as e:
            why = "unplugged" if e.errno == errno.ENODEV else f"read failed ({e})"
            self.deadman.gone(f"device {why}")
            return False

    def stop(self) -> None:
        super().stop()
        try:
            self.device.close()
        except Exception:
            pass


class KeyboardDeadman(_Reader):
    """Bench fallback on a terminal (module docstring): ``g`` arms, any other key stops.
    ``fd``: the terminal (default: ``/dev/tty``); put in cbreak mode while it runs."""

    def __init__(self, deadman: Deadman, fd: int | None = None, *, period_s: float = 0.01):
        super().__init__(deadman, period_s)
        self._own = fd is None
        if fd is None:
            try:
                fd = os.open("/dev/tty", os.O_RDWR | os.O_NOCTTY)
            except OSError as e:
                raise ScitdogError(f"--deadman keyboard needs a terminal ({e})") from None
        self.fd = fd
        self._saved = None
        try:
            import termios
            import tty

            self._saved = termios.tcgetattr(fd)
            tty.setcbreak(fd)
        except Exception:
            self._saved = None
        deadman.held(False)

    def poll_once(self, timeout_s: float) -> bool:
        try:
            ready, _, _ = select.select([self.fd], [], [], timeout_s)
            if ready:
                data = os.read(self.fd, 64)
                if not data:
                    self.deadman.gone("terminal closed")
                    return False
                for ch in data:
                    self.deadman.held(ch in (ord("g"), ord("G")))
            self.deadman.heartbeat()
            return True
        except OSError as e:
            self.deadman.gone(f"terminal gone ({e})")
            return False

    def stop(self) -> None:
        super().stop()
        if self._saved is not None:
            try:
                import termios

                termios.tcsetattr(self.fd, termios.TCSADRAIN, self._saved)
            except Exception:
                pass
        if self._own:
            try:
                os.close(self.fd)
            except OSError:
                pass


def open_deadman(spec: str, *, heartbeat_timeout_s: float, button: str | int = "BTN_TR",
                 clock: Clock = MONOTONIC) -> Deadman:
    """A started deadman from a command-line spec: ``evdev:/dev/input/eventN[:BUTTON]`` or
    ``keyboard``. One-line ScitdogError when it cannot be opened (and how to install evdev)."""
    dm = Deadman(heartbeat_timeout_s, clock=clock)
    if spec == "keyboard":
        dev: _Reader = KeyboardDeadman(dm)
    elif spec.startswith("evdev:"):
        rest = spec[len("evdev:"):]
        path, _, btn = rest.rpartition(":")
        if not re.match(r"^(BTN_|KEY_)[A-Z0-9_]+$|^\d+$", btn):      # by-path names hold colons too
            path, btn = rest, ""
        if not path:
            raise ScitdogError("--deadman evdev:DEVICE[:BUTTON], e.g. evdev:/dev/input/event5:BTN_TR")
        try:
            import evdev
        except ImportError:
            raise ScitdogError(EVDEV_HINT) from None
        try:
            device = evdev.InputDevice(path)
        except OSError as e:
            raise ScitdogError(f"--deadman {spec}: cannot open {path} ({e}; the user needs read access, "
                               "e.g. the input group)") from None
        dev = EvdevDeadman(dm, device, button_code(btn or button))
    else:
        raise ScitdogError(f"--deadman {spec}: expected evdev:DEVICE[:BUTTON] or keyboard")
    dev.start()                      # the reader registered itself as dm.device
    return dm
